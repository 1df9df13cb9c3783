"""``ftcekf report`` on a ``ftcekf run`` folder, and the report's figures and text
(issue 32, items 4 and 15).

* 4: ``ftcekf report DIR`` on a run folder drew nothing and failed with "None: no such
  file" (exit 2); it now draws that flight's figures and report.md, from results.csv or
  from the results.partial.csv of a killed run; a folder with no results is one line
  naming it.
* 15: fig 13's zoom panel ("t >= 3 s") plotted from 0; the "Final position" paragraph
  argued about the paper's 200 s final position for a 60 s flight.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from cli_helpers import assert_one_line_error, ftcekf_outside

import cosim.studies.reproduce as rep

pytestmark = pytest.mark.fmu


@pytest.fixture(scope="module")
def flight(fmu_dir, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("flight") / "r"
    p = ftcekf_outside(d.parent, "run", "paper-s2", "--stop-time", "31", "--out", d, "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    return d


FIGURES = {"phi.png", "theta.png", "psi.png", "attitude_error.png", "detector.png", "rates.png", "trajectory.png"}


def test_report_of_a_run_folder_draws_that_flight(flight, tmp_path):
    d = tmp_path / "r"
    shutil.copytree(flight, d)
    p = ftcekf_outside(tmp_path, "report", d)
    assert p.returncode == 0, p.stderr
    assert {f.name for f in (d / "figures").iterdir()} == FIGURES
    text = (d / "report.md").read_text()
    assert "# Flight paper-s2" in text and "| [3,30] | 0.351 | 0.111 | 0.609 |" in text
    assert "gyro at 30.04 s (stuck)" in text and "completed at t = 31.00 s" in text


def test_report_of_a_killed_run_uses_its_partial_rows(flight, tmp_path):
    d = tmp_path / "k"
    d.mkdir()
    shutil.copy(flight / "results.csv", d / "results.partial.csv")     # as a SIGKILL leaves it
    p = ftcekf_outside(tmp_path, "report", d)
    assert p.returncode == 0, p.stderr
    text = (d / "report.md").read_text()
    assert "from `results.partial.csv`" in text and "ended early" in text and "did not finish" in text
    assert {f.name for f in (d / "figures").iterdir()} == FIGURES


def test_report_of_a_folder_without_results_is_one_line(tmp_path):
    (tmp_path / "e").mkdir()
    p = ftcekf_outside(tmp_path, "report", tmp_path / "e")
    assert_one_line_error(p, f"{tmp_path / 'e'}: no results to report")
    assert "None" not in p.stderr


def test_fig13_zoom_panel_shows_t_from_3_s(flight, monkeypatch):
    tab, s = rep.load_run(flight)
    got = {}
    monkeypatch.setattr(rep, "save_figure", lambda fig, path: got.setdefault("fig", fig))
    rep._error_fig(rep.pyplot(), tab, s, "FTCEKF", Path("unused.png"))
    zoom = got["fig"].axes[1]
    assert "t >= 3 s" in zoom.get_title()
    assert zoom.get_xlim()[0] >= 3.0
    data_lines = [ln for ln in zoom.get_lines() if len(ln.get_xdata()) > 2]
    assert data_lines and all(min(ln.get_xdata()) >= 3.0 for ln in data_lines)


def test_final_position_paragraph_follows_the_flight_length():
    short = "".join(rep._final_position_paragraph(
        {"paper-s2": {"end_time_s": 60.0, "final_position_m": [0.0, 2.0, 60.0]}}))
    assert "end at t = 60 s" in short and "not comparable" in short and "200 m" not in short
    full = "".join(rep._final_position_paragraph(
        {"paper-s2": {"end_time_s": 200.0, "final_position_m": [0.0, 2.0, 200.0]}}))
    assert "(-0.6, -1.9, 60) m" in full and "reaches 200 m at t = 200 s" in full
    assert rep._final_position_paragraph({}) == []

"""What ``ftcekf run`` and ``ftcekf estimate`` do with their --out (issue 32, items 9, 11, 13),
through the installed command, outside the checkout.

* 9: a folder that holds the results of a finished or interrupted run is refused (exit 2,
  one line) unless --force; with --force it is replaced.
* 11: an error found when the FMUs start (a bad parameter) leaves no --out folder behind
  that the command made; a folder that was there is kept.
* 13: ``ftcekf estimate`` shows a progress bar (stderr) as ``run`` does; --quiet hides it.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_helpers import assert_one_line_error, ftcekf_outside

pytestmark = pytest.mark.fmu
REPO = Path(__file__).resolve().parents[1]
BAD_Q = 'base = "nominal"\nstop_time_s = 0.2\n[parameters.FTCEKF]\nQ1 = -1.0\n'


def _run(tmp_path, fmu_dir, out, *extra):
    return ftcekf_outside(tmp_path, "run", "nominal", "--stop-time", "0.2", "--out", out,
                          "--fmu-dir", fmu_dir, *extra)


def test_a_finished_run_is_not_overwritten_without_force(tmp_path, fmu_dir):
    out = tmp_path / "r"
    assert _run(tmp_path, fmu_dir, out).returncode == 0
    before = (out / "summary.json").read_bytes()
    p = _run(tmp_path, fmu_dir, out)
    assert_one_line_error(p, f"--out {out}: holds results.csv and summary.json of an earlier run "
                             "(nominal, finished at t = 0.2 s); use --force")
    assert (out / "summary.json").read_bytes() == before
    p = _run(tmp_path, fmu_dir, out, "--force")
    assert p.returncode == 0, p.stderr
    assert json.loads((out / "summary.json").read_text())["completed"]


def test_an_interrupted_run_is_not_overwritten_without_force(tmp_path, fmu_dir):
    out = tmp_path / "r"
    out.mkdir()
    (out / "results.csv").write_text("time\n0\n")
    (out / "summary.json").write_text(json.dumps({"scenario": "x", "interrupted": True, "completed": False,
                                                  "end_time_s": 3.0}))
    assert_one_line_error(_run(tmp_path, fmu_dir, out), "(x, interrupted at t = 3.0 s); use --force")
    assert (out / "results.csv").read_text() == "time\n0\n"


def test_an_error_at_fmu_start_leaves_no_new_folder(tmp_path, fmu_dir):
    scn = tmp_path / "bad.toml"
    scn.write_text(BAD_Q)
    out = tmp_path / "new" / "sub"
    p = ftcekf_outside(tmp_path, "run", scn, "--out", out, "--fmu-dir", fmu_dir)
    assert_one_line_error(p, "Q1 = -1.0")
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    p = ftcekf_outside(tmp_path, "run", scn, "--out", kept, "--fmu-dir", fmu_dir)
    assert p.returncode == 2 and kept.is_dir()


def test_an_ssp_that_fails_leaves_no_new_folder(tmp_path, fmu_dir):
    bad = tmp_path / "bad.ssp"
    bad.write_text("not a zip")
    p = ftcekf_outside(tmp_path, "run", bad, "--out", tmp_path / "o")
    assert_one_line_error(p, "not a zip")
    assert not (tmp_path / "o").exists()


def test_estimate_errors_leave_no_new_folder(tmp_path, fmu_dir):
    p = ftcekf_outside(tmp_path, "estimate", REPO / "examples" / "sensor_log.csv", "--out",
                       tmp_path / "e" / "x.csv", "--fmu-dir", fmu_dir, "--set", "Q1=-1")
    assert p.returncode == 2, p.stderr
    assert not (tmp_path / "e").exists()


def test_estimate_shows_a_progress_bar(tmp_path, fmu_dir):
    log = REPO / "examples" / "sensor_log.csv"
    p = ftcekf_outside(tmp_path, "estimate", log, "--out", tmp_path / "e.csv", "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    n = sum(1 for _ in log.open()) - 1
    assert f"{n}/{n}" in p.stderr and "sample" in p.stderr, p.stderr
    q = ftcekf_outside(tmp_path, "estimate", log, "--out", tmp_path / "q.csv", "--fmu-dir", fmu_dir, "--quiet")
    assert q.returncode == 0 and "sample/s" not in q.stderr, q.stderr


def test_calibrate_errors_leave_no_new_folder(tmp_path):
    """The example log is not static: calibrate refuses it, after making --out's folder."""
    p = ftcekf_outside(tmp_path, "calibrate", REPO / "examples" / "sensor_log.csv", "--out",
                       tmp_path / "new" / "c.toml")
    assert_one_line_error(p, "is the segment static?")
    assert not (tmp_path / "new").exists()

"""The campaign report's tables and figures render as meant (issue 32, item 15).

* The ROC table's header had a stray '|' ("P(detect <= 1 s | no FA)"): 7 cells for 6
  columns, which Markdown does not render; also in the reports under docs/campaign-results.
  Every table there and the one the code writes now has as many cells per row as columns.
* rmse.png drew bars on a log axis (a bar's length means nothing there) with the legend over
  them: now points and ticks, one legend above the panels.
"""
from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import matplotlib.figure
import matplotlib.patches
import pytest

import cosim.studies.campaign.report as R

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _cells(line: str) -> int:
    body = line.strip()
    assert body.startswith("|") and body.endswith("|"), line
    return len(re.split(r"(?<!\\)\|", body[1:-1]))


def table_errors(text: str, where: str) -> list[str]:
    """Rows of each Markdown table whose cell count differs from its separator row's."""
    bad, lines = [], text.splitlines()
    for i, ln in enumerate(lines[1:], 1):
        if re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", ln.strip()) and lines[i - 1].strip().startswith("|"):
            n = _cells(ln)
            j = i - 1
            rows = [j]
            k = i + 1
            while k < len(lines) and lines[k].strip().startswith("|"):
                rows.append(k)
                k += 1
            bad += [f"{where}:{r + 1}: {_cells(lines[r])} cells for {n} columns" for r in rows if _cells(lines[r]) != n]
    return bad


def test_the_check_sees_a_stray_pipe():
    assert table_errors("| a | b |\n|---|---|\n| 1 | 2 |\n", "x") == []
    assert table_errors("| a | P(x | y) |\n|---|---|\n| 1 | 2 |\n", "x") == ["x:1: 3 cells for 2 columns"]


def test_the_roc_table_the_code_writes_has_one_cell_per_column():
    summary = {"roc_by_case": [{"label": "case", "roc": {"nis": {
        "runs": 3, "threshold": "pfa", "horizon_s": 1.0,
        "points": [{"pfa": 0.01, "p_fa": 0.1, "false_alarms": 1, "false_alarms_per_h": 2.0, "p_d": 0.9,
                    "delay_s": {"median": 0.04}}]}}}]}
    text = "\n".join(R._roc_tables(summary))
    assert "given no FA" in text
    assert table_errors(text, "generated") == []


def test_the_shipped_campaign_reports_render():
    files = sorted(DOCS.glob("campaign-results/**/report.md"))
    assert files
    bad = [e for f in files for e in table_errors(f.read_text(), str(f.relative_to(DOCS)))]
    assert not bad, bad[:10]


def test_rmse_figure_has_no_bars_and_its_legend_is_off_the_data(monkeypatch, tmp_path):
    wins = list(R.WINDOWS)
    stat = {"mag": {"mean": 1.0, "p95": 2.0}}
    cell = {"label": "c", "rmse": {e: {w: stat for w in wins} for e in R.ESTIMATORS}}
    got = {}
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: got.setdefault("fig", self))
    assert R._fig_rmse({"cells": [cell, cell]}, tmp_path / "rmse.png")
    fig = got["fig"]
    for ax in fig.axes:
        assert not [p for p in ax.patches if isinstance(p, matplotlib.patches.Rectangle)], "bars drawn"
        assert ax.get_legend() is None                # no legend inside a panel
    assert len(fig.legends) == 1

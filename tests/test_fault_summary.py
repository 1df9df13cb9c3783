"""summary.json's ``faults_declared`` / ``faults_cleared`` (issue 13, item 8): the 0->1 and
1->0 transitions of the ``FTCEKF.fault_<sensor>`` columns, named by the test that declared
them, from hand-made tables (known answers), in the streaming summary for any chunking
(equal to ``summarize`` of the whole table), and through the four FMUs on a flight whose
GPS position drops out and comes back."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cosim.flight.results import (FAULT_SENSORS, SummaryStream, Table, fault_transitions, read_csv,
                                  summarize)
from estimator_fmu.monitor import FAULT_TESTS, TEST_CODE

H = 0.01


def _table(n: int, flags: dict[str, list[tuple[float, float, str]]], seed: int = 0):
    """A results-like table of n rows at H s: every fault_<sensor> column 1 over each
    [on, off) interval of ``flags[sensor]`` with fault_test_<sensor> = that test's code
    (0 elsewhere, as the FMU does after a re-admission)."""
    rng = np.random.default_rng(seed)
    cols = ["time", "Quadrotor.phi", "Quadrotor.theta", "Quadrotor.psi", "Quadrotor.x", "Quadrotor.y",
            "Quadrotor.z", "FTCEKF.phi_hat", "FTCEKF.theta_hat", "FTCEKF.psi_hat", "FTCEKF.x_hat",
            "FTCEKF.y_hat", "FTCEKF.z_hat", "SMC.x_d", "SMC.y_d", "SMC.z_d", "FTCEKF.fault_flag",
            "FTCEKF.active_mode"]
    for s in FAULT_SENSORS:
        cols += [f"FTCEKF.fault_{s}", f"FTCEKF.fault_test_{s}"]
    d = rng.standard_normal((n, len(cols))) * 0.01
    d[:, 0] = np.arange(n) * H
    d[:, 16] = 0.0
    d[:, 17] = 1.0
    idx = {c: i for i, c in enumerate(cols)}
    for c in cols[18:]:
        d[:, idx[c]] = 0.0
    t = d[:, 0]
    for s, spans in flags.items():
        for on, off, test in spans:
            m = (t >= on - 1e-9) & (t < off - 1e-9)
            d[m, idx[f"FTCEKF.fault_{s}"]] = 1.0
            d[m, idx[f"FTCEKF.fault_test_{s}"]] = TEST_CODE[test]
    return cols, d


FLAGS = {
    "gps_pos": [(9.21, 13.92, "nis_upper"), (20.0, 20.01, "stuck"), (25.5, 99.0, "nonfinite")],
    "mag": [(0.0, 0.5, "undefined")],                  # high on the first row: a declaration at t = 0
    "gyro": [(13.92, 99.0, "stuck")],                  # the same row as gps_pos's clearing
    "gps_vel": [],
}


def test_transitions_of_a_hand_made_table():
    cols, d = _table(3000, FLAGS)           # 0 .. 29.99 s: the last gps_pos and gyro faults stay open
    got = fault_transitions(Table(cols, d))
    assert got["faults_declared"] == [
        {"sensor": "mag", "time_s": 0.0, "test": "undefined"},
        {"sensor": "gps_pos", "time_s": 9.21, "test": "nis_upper"},
        {"sensor": "gyro", "time_s": 13.92, "test": "stuck"},
        {"sensor": "gps_pos", "time_s": 20.0, "test": "stuck"},       # one row long
        {"sensor": "gps_pos", "time_s": 25.5, "test": "nonfinite"},
    ]
    # a clearing names the test that cleared it (the re-admission) and the declaration's (issue 32)
    assert got["faults_cleared"] == [
        {"sensor": "mag", "time_s": 0.5, "test": "readmission", "declared_by": "undefined"},
        {"sensor": "gps_pos", "time_s": 13.92, "test": "readmission", "declared_by": "nis_upper"},
        {"sensor": "gps_pos", "time_s": 20.01, "test": "readmission", "declared_by": "stuck"},
    ]
    # detection_time_s keeps its meaning: the gyro detector's fault_flag, here never set
    s = summarize(Table(cols, d), 30.0)
    assert s["detection_time_s"] is None and s["faults_declared"] == got["faults_declared"]


def test_no_fault_and_no_fault_columns():
    cols, d = _table(500, {})
    assert fault_transitions(Table(cols, d)) == {"faults_declared": [], "faults_cleared": []}
    keep = [i for i, c in enumerate(cols) if "fault_" not in c or c.endswith("fault_flag")]
    old = Table([cols[i] for i in keep], d[:, keep])
    assert "faults_declared" not in summarize(old, None)         # a table from before the layer
    ss = SummaryStream(old.columns, None)
    ss.add(old.data)
    assert "faults_declared" not in ss.result()


def test_test_name_is_the_code_at_the_rise_not_later():
    cols, d = _table(1000, {"mag": [(2.0, 99.0, "nis_upper")]})
    j = cols.index("FTCEKF.fault_test_mag")
    d[d[:, 0] > 2.005, j] = TEST_CODE["stuck"]          # the code changes after the declaring row
    got = fault_transitions(Table(cols, d))
    assert got["faults_declared"] == [{"sensor": "mag", "time_s": 2.0, "test": "nis_upper"}]
    assert FAULT_TESTS[TEST_CODE["nis_upper"]] == "nis_upper"


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 100, 921, 1392, 100_000])
def test_streaming_summary_equals_summarize_for_any_chunking(chunk):
    # chunk 921 / 1392 put a transition on the first row of a block, 1 on every row
    cols, d = _table(3000, FLAGS, seed=chunk)
    ss = SummaryStream(cols, 30.0)
    for i in range(0, len(d), chunk):
        ss.add(d[i:i + chunk])
    a, b = ss.result(), summarize(Table(cols, d), 30.0)
    assert a == b
    assert len(a["faults_declared"]) == 5 and len(a["faults_cleared"]) == 3


# ------------------------------------------------------------------ through the FMUs
GPS_DROPOUTS = """
base = "paper-s2"
name = "gps-dropouts"
stop_time_s = 20.0
[[fault]]
sensor = "gps_pos"
mode = "intermittent"
probability = 0.003
time_s = 5.0
"""


@pytest.mark.fmu
def test_gps_dropouts_declared_and_cleared_through_the_fmus(fmu_dir, tmp_path):
    from cosim.cli import main
    spec = tmp_path / "drop.toml"
    spec.write_text(GPS_DROPOUTS)
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["run", str(spec), "--out", str(out), "--fmu-dir", str(fmu_dir)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    cols, d = read_csv(out / "results.csv")
    # the master writes every FMU output: the per-sensor flags and test codes are there
    for sn in FAULT_SENSORS:
        assert f"FTCEKF.fault_{sn}" in cols and f"FTCEKF.fault_test_{sn}" in cols
    tab = Table(cols, d)
    # the streamed summary is the whole table's
    assert {k: s[k] for k in ("faults_declared", "faults_cleared")} == fault_transitions(tab)
    dec, clr = s["faults_declared"], s["faults_cleared"]
    assert dec and clr and {e["sensor"] for e in dec + clr} == {"gps_pos"}
    assert all(e["time_s"] >= 5.0 for e in dec)
    assert dec[0]["time_s"] < clr[0]["time_s"]          # declared, then re-admitted
    assert dec[0]["test"] in FAULT_TESTS[1:]
    assert s["detection_time_s"] is None                # the gyro detector's flag: never set
    f = tab["FTCEKF.fault_gps_pos"]
    i = int(np.argmax(tab.t >= dec[0]["time_s"] - 1e-9))
    assert f[i] == 1 and f[i - 1] == 0
    for e in dec:
        assert f"gps_pos declared faulty at t = {e['time_s']:.2f} s (test: {e['test']})" in r.output
    for e in clr:
        assert (f"gps_pos cleared (re-admitted) at t = {e['time_s']:.2f} s (test: readmission; "
                f"declared by {e['declared_by']})") in r.output


def test_the_gyro_declaration_is_printed_once(fmu_dir, tmp_path):
    """``ftcekf run`` printed the gyro detector's declaration and then the gyro's event: twice
    (issue 32, item 14)."""
    from click.testing import CliRunner
    from cosim.cli import main
    r = CliRunner().invoke(main, ["run", "paper-s2", "--stop-time", "31", "--out", str(tmp_path / "o"),
                                  "--fmu-dir", str(fmu_dir)])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if "declared" in ln]
    assert lines == ["  gyro declared faulty at t = 30.04 s (test: stuck)"], r.output

"""summary.json's per-sensor false alarms and the RMSE window after each fault (issue 32,
item 7): ``false_alarm`` covered the gyro detector only and the RMSE windows were the
paper's 30 s ones whatever the faults.  Known answers on hand-made tables, the streamed
summary equal to the whole table's for any chunking, and through the FMUs on a two-fault
flight."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_fault_summary import FLAGS, _table

from cosim.flight.results import SummaryStream, Table, summarize, wrap

FAULTS = [["gyro", "zero", 13.0]]


def test_false_alarms_per_sensor():
    cols, d = _table(3000, FLAGS)
    s = summarize(Table(cols, d), 13.0, faults=FAULTS)
    fa = s["false_alarms"]
    assert fa["gyro"] == {"count": 0, "first_time_s": None, "test": None}          # declared after its onset
    assert fa["mag"] == {"count": 1, "first_time_s": 0.0, "test": "undefined"}      # never failed
    assert fa["gps_pos"] == {"count": 3, "first_time_s": 9.21, "test": "nis_upper"}
    assert fa["gps_vel"]["count"] == 0 and s["false_alarm_any"]
    assert s["false_alarm"] is False                                               # the gyro detector's, as before
    # the whole receiver failing at 9 s covers both GPS channels
    g = summarize(Table(cols, d), 13.0, faults=FAULTS + [["gps", "zero", 9.0]])["false_alarms"]
    assert g["gps_pos"]["count"] == 0 and g["gps_vel"]["count"] == 0


def test_rmse_after_each_fault_is_over_its_own_window():
    cols, d = _table(5000, {})                                     # 0 .. 49.99 s
    faults = [["gyro", "zero", 13.0], ["mag", "stuck", 30.0]]
    s = summarize(Table(cols, d), 13.0, faults=faults)
    a, b = s["rmse_after_faults_deg"]
    assert a["window"] == "]13,43]" and b["window"] == "]30,60]"
    assert "partial_to_s" not in a and b["partial_to_s"] == pytest.approx(49.99)
    t = d[:, 0]
    idx = {c: i for i, c in enumerate(cols)}
    m = (t > 13.0 + 1e-9) & (t <= 43.0 + 1e-9)
    e = wrap(d[m, idx["FTCEKF.psi_hat"]] - d[m, idx["Quadrotor.psi"]])
    assert a["yaw"] == pytest.approx(math.degrees(math.sqrt(np.mean(e ** 2))), rel=1e-12)
    assert summarize(Table(cols, d), 13.0).keys().isdisjoint({"false_alarms", "rmse_after_faults_deg"})


@pytest.mark.parametrize("chunk", [1, 7, 499, 5000])
def test_the_stream_gives_the_table_numbers_for_any_chunking(chunk):
    cols, d = _table(5000, FLAGS)
    faults = [["gyro", "zero", 13.0], ["gps", "stuck", 20.005]]
    ss = SummaryStream(cols, 13.0, faults=faults)
    for i in range(0, len(d), chunk):
        ss.add(d[i:i + chunk])
    got, want = ss.result(), summarize(Table(cols, d), 13.0, faults=faults)
    for key in ("false_alarms", "false_alarm_any", "rmse_after_faults_deg"):
        assert got[key] == want[key], key


@pytest.mark.fmu
def test_a_two_fault_flight_reports_both(fmu_dir, tmp_path):
    from click.testing import CliRunner
    from cosim.cli import main
    spec = tmp_path / "two.toml"
    spec.write_text('base = "paper-s2"\nstop_time_s = 42.0\n[[fault]]\nsensor = "gyro"\nmode = "zero"\n'
                    'time_s = 30.0\n[[fault]]\nsensor = "gps"\nmode = "stuck"\ntime_s = 40.0\n')
    r = CliRunner().invoke(main, ["run", str(spec), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir)])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert [a["window"] for a in s["rmse_after_faults_deg"]] == ["]30,60]", "]40,70]"]
    assert s["false_alarm_any"] is False and set(s["false_alarms"]) == {"mag", "gyro", "gps_pos", "gps_vel"}
    assert "RMSE ]40,70] after gps stuck (to t = 42 s)" in r.output

"""What a user gets who sets nothing but the sensors and the vehicle: whole flights through the
four FMUs with the installed ``ftcekf`` command, run outside the checkout.

* On realistic sensors and the recommended airframe, with nothing else set (estimator_preset
  auto -> robust), a magnetometer stuck at 20 s and GPS position zero at 40 s: both faults are
  named, nothing else is declared, and the RMSE after each fault (to the next fault or 30 s) is at
  most 2 deg per axis.  The same flight with the paper preset forced declares the GPS before any
  GPS fault (what the defaults gave before presets existed): the preset is what makes it hold.
* The paper's Scenario 2 still names the paper preset and declares the gyro at 30.04 s.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.fmu

TWO_FAULTS = """name = "two-faults"
stop_time_s = 70.0
noise_profile = "realistic"
airframe = "recommended"
{extra}
[[fault]]
sensor = "mag"
mode = "stuck"
time_s = 20.0
[[fault]]
sensor = "gps_pos"
mode = "zero"
time_s = 40.0
"""


def ftcekf_command() -> list[str]:
    exe = shutil.which("ftcekf", path=str(Path(sys.executable).parent)) or shutil.which("ftcekf")
    assert exe, "the ftcekf console script is not installed (pip install .)"
    return [exe]


def fly(tmp_path: Path, fmu_dir: Path, scenario_text: str, name: str) -> tuple[dict, np.ndarray, list]:
    scn = tmp_path / f"{name}.toml"
    scn.write_text(scenario_text)
    out = tmp_path / name
    p = subprocess.run(ftcekf_command() + ["run", str(scn), "--out", str(out), "--fmu-dir", str(fmu_dir)],
                       capture_output=True, text=True, cwd=tmp_path, env={**os.environ, "PYTHONPATH": ""})
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    header = (out / "results.csv").read_text().split("\n", 1)[0].split(",")
    data = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    return summary, data, header


def rmse_after(data, header, t0_s, t1_s) -> list[float]:
    t = data[:, header.index("time")]
    sel = (t > t0_s) & (t <= t1_s)
    out = []
    for a in ("phi", "theta", "psi"):
        e = data[sel, header.index(f"FTCEKF.{a}_hat")] - data[sel, header.index(f"Quadrotor.{a}")]
        e = (e + np.pi) % (2 * np.pi) - np.pi
        out.append(float(np.degrees(np.sqrt(np.mean(e ** 2)))))
    return out


def test_realistic_two_fault_flight_with_nothing_set_names_both(tmp_path, fmu_dir):
    summary, data, header = fly(tmp_path, fmu_dir, TWO_FAULTS.format(extra=""), "auto")
    assert summary["completed"] and summary["estimator_preset"] == "robust"
    assert summary["estimator_preset_overrides"] == {}
    declared = [(e["sensor"], e["time_s"]) for e in summary["faults_declared"]]
    assert [s for s, _ in declared] == ["mag", "gps_pos"], declared
    assert 20.0 <= declared[0][1] <= 21.0 and 40.0 <= declared[1][1] <= 41.0, declared
    assert summary["faults_cleared"] == []
    for t0, t1 in ((20.0, 40.0), (40.0, 70.0)):
        r = rmse_after(data, header, t0, t1)
        assert max(r) <= 2.0, (t0, t1, r)


def test_the_same_flight_on_the_paper_preset_declares_falsely(tmp_path, fmu_dir):
    # the guard above fails without the preset: forced to paper, the healthy GPS is declared
    # before its fault (the behaviour of the defaults before presets)
    summary, _data, _header = fly(tmp_path, fmu_dir, TWO_FAULTS.format(extra='estimator_preset = "paper"'),
                                  "paper")
    assert summary["estimator_preset"] == "paper"
    early = [e for e in summary["faults_declared"] if e["sensor"].startswith("gps") and e["time_s"] < 40.0]
    assert early, summary["faults_declared"]

"""The real-sensor workflow of docs/sensors.md with the installed ``ftcekf`` command and its
defaults, run outside the checkout: ``static-log`` -> ``estimate``; ``static-log`` ->
``calibrate`` -> ``estimate --params`` and ``run nominal --params``.

Before the presets, ``estimate`` on a realistic static log declared the gyro at 5.02 s (the
paper profile's R2 made the gyro's NIS collapse) and ended 153 deg off in yaw.  Now: nothing is
declared, and roll and pitch end within 2 deg of the truth (level).  The heading is not held to
2 deg here: at rest, a magnetometer's hard-iron offset and the heading are not separable, and
the robust preset's magnetometer bias states let the heading wander by several degrees (8.6 deg
after 120 s on this log, 14.8 deg with the calibrated R): a known limit, stated in
docs/estimator-fmu.md.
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


def ftcekf(*args, cwd):
    exe = shutil.which("ftcekf", path=str(Path(sys.executable).parent)) or shutil.which("ftcekf")
    assert exe, "the ftcekf console script is not installed (pip install .)"
    p = subprocess.run([exe, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                       env={**os.environ, "PYTHONPATH": ""})
    assert p.returncode == 0, (args, p.stdout[-1500:], p.stderr[-1500:])
    return p


def end_attitude_deg(path: Path):
    d = np.genfromtxt(path, delimiter=",", names=True)
    return d, [float(np.degrees(d[n][-1])) for n in ("phi_hat", "theta_hat", "psi_hat")]


@pytest.fixture(scope="module")
def static_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("static")
    ftcekf("static-log", "--out", d / "static.csv", "--duration", 300, cwd=d)
    return d


def test_estimate_on_a_static_log_with_defaults_declares_nothing(static_log, fmu_dir):
    p = ftcekf("estimate", static_log / "static.csv", "--out", static_log / "est.csv", "--fmu-dir", fmu_dir,
               cwd=static_log)
    assert "gyro fault declared" not in p.stdout and "estimator preset robust" in p.stdout, p.stdout
    d, (phi, theta, _psi) = end_attitude_deg(static_log / "est.csv")
    assert d["fault_flag"].max() == 0 and d["active_mode"].max() == 1
    assert abs(phi) <= 2.0 and abs(theta) <= 2.0, (phi, theta)


def test_calibrated_workflow_declares_nothing(static_log, fmu_dir):
    ftcekf("calibrate", static_log / "static.csv", "--out", static_log / "cal.toml", cwd=static_log)
    text = (static_log / "cal.toml").read_text()
    assert 'estimator_preset = "robust"' in text and "noise_std_gyro_rad_s" in text
    p = ftcekf("estimate", static_log / "static.csv", "--out", static_log / "est_cal.csv", "--fmu-dir", fmu_dir,
               "--params", static_log / "cal.toml", cwd=static_log)
    assert "gyro fault declared" not in p.stdout, p.stdout
    d, (phi, theta, _psi) = end_attitude_deg(static_log / "est_cal.csv")
    assert d["fault_flag"].max() == 0 and d["active_mode"].max() == 1
    assert abs(phi) <= 2.0 and abs(theta) <= 2.0, (phi, theta)
    # the calibrated sensors flown: the scenario's auto preset is robust (a custom profile)
    ftcekf("run", "nominal", "--out", static_log / "flight", "--fmu-dir", fmu_dir, "--stop-time", 60,
           "--params", static_log / "cal.toml", cwd=static_log)
    s = json.loads((static_log / "flight" / "summary.json").read_text())
    assert s["completed"] and s["estimator_preset"] == "robust"
    assert s["faults_declared"] == [], s["faults_declared"]

"""`ftcekf calibrate`: Allan-deviation noise figures from a static log, the TOML it writes
and `--params` on `ftcekf run` / `ftcekf estimate`."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from cli_helpers import assert_one_line_error
from cosim.flight.params_file import apply_params, estimator_params, fmu_parameters, read_params_file
from cosim.flight.scenarios import ScenarioError, load_scenario
from cosim.studies.calibrate import (CalibrationError, allan_deviation, calibrate, fit_allan,
                                     quantization_step, static_log, write_calibration, write_static_log)
from cosim.studies.estimate import SensorLog, read_sensor_log
from sensors_fmu.models import REALISTIC_PROFILE as REAL
from sensors_fmu.slave import Sensors

DT = 0.01
N_GIVEN = REAL.sigma_gyro_rad_s * math.sqrt(DT)          # 0.005 deg/s/sqrt(Hz) in rad/s/sqrt(Hz)
B_GIVEN = REAL.gyro_bias_instability_rad_s                # 0.003 deg/s in rad/s


def as_log(columns, data, source="mem") -> SensorLog:
    return SensorLog(data[:, 0], {c: data[:, j] for j, c in enumerate(columns) if j}, DT, source)


@pytest.fixture(scope="module")
def short_cal():
    """A 600 s static log of the realistic profile (the 30-minute check is in docs/sensors.md)."""
    return calibrate(as_log(*static_log(600.0, seed=1)))


def test_recovers_noise_density_and_bias_instability_short_log(short_cal):
    """600 s: N per axis within 3 %, B (the 3-axis mean, as mapped onto the FMU) within 15 %;
    with 30 minutes the same is within 1 % and 10 % (docs/sensors.md)."""
    for f in short_cal.gyro:
        assert f.noise_density == pytest.approx(N_GIVEN, rel=0.03)
        assert math.isfinite(f.bias_instability)
    b = np.mean([f.bias_instability for f in short_cal.gyro])
    assert b == pytest.approx(B_GIVEN, rel=0.15)
    assert short_cal.sensors_parameters()["gyro_bias_instability_rad_s"] == pytest.approx(b)
    for f in short_cal.mag:
        assert f.noise_density == pytest.approx(REAL.sigma_mag_uT * math.sqrt(DT), rel=0.03)


def test_bias_offset_and_lsb(short_cal):
    # the mean bias includes the slowly varying part (flicker + walk): a few 1e-5 rad/s
    np.testing.assert_allclose(short_cal.gyro_bias_rad_s, REAL.gyro_bias_rad_s, atol=1e-4)
    np.testing.assert_allclose(short_cal.mag_offset_uT, REAL.mag_offset_uT, atol=0.02)
    assert short_cal.gyro_lsb_rad_s == pytest.approx(REAL.gyro_lsb_rad_s, rel=1e-9)
    assert short_cal.mag_lsb_uT == pytest.approx(REAL.mag_lsb_uT, rel=1e-9)
    g = short_cal.gps
    assert g["rate_hz"] == REAL.gps_rate_hz
    np.testing.assert_allclose(g["vel_std_m_s"], REAL.sigma_gps_vel_m_s, rtol=0.1)


def test_white_noise_only_gives_no_bias_instability():
    rng = np.random.default_rng(0)
    x = 0.01 * rng.standard_normal(60000)
    taus, ad = allan_deviation(x, DT)
    f = fit_allan(taus, ad, len(x))
    assert f.noise_density == pytest.approx(0.01 * math.sqrt(DT), rel=0.02)
    assert f.rate_random_walk == 0.0
    # white noise: nothing left once N^2 / tau is taken out, so no flat region is read
    assert not math.isfinite(f.bias_instability) or f.bias_instability < 0.2 * 0.01 * math.sqrt(DT)


def test_rate_random_walk_is_read_from_the_plus_half_slope():
    rng = np.random.default_rng(1)
    n, k = 200000, 1e-3
    x = 1e-3 * rng.standard_normal(n) + np.cumsum(k * math.sqrt(DT) * rng.standard_normal(n))
    taus, ad = allan_deviation(x, DT)
    f = fit_allan(taus, ad, n)
    assert f.rate_random_walk == pytest.approx(k, rel=0.3)
    assert f.noise_density == pytest.approx(1e-3 * math.sqrt(DT), rel=0.03)


def test_quantization_step():
    rng = np.random.default_rng(2)
    x = 0.25 * np.round(rng.standard_normal(5000) / 0.25 * 3)
    assert quantization_step(x) == pytest.approx(0.25)
    assert quantization_step(rng.standard_normal(5000)) == 0.0


def test_static_log_is_sensors_fmu_output(tmp_path):
    """The static log's readings are those Sensors.fmu (its slave, stepped directly) gives."""
    cols, data = static_log(3.0, seed=7)
    s = Sensors(instance_name="t")
    s.noise_profile, s.seed, s.fault_mode = "realistic", 7, "none"
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    names = cols[1:13]
    for k in range(len(data)):
        if k:
            assert s.do_step((k - 1) * DT, DT)
        assert [getattr(s, n) for n in names] == data[k, 1:13].tolist(), k
        assert float(s.gps_new) == data[k, 13]


def test_toml_maps_onto_the_fmu_parameters(tmp_path, short_cal):
    toml_path, png = write_calibration(short_cal, tmp_path / "cal.toml", "paper")
    assert png.exists() and png.stat().st_size > 10000
    tables = read_params_file(toml_path)
    assert set(tables) == {"Sensors", "FTCEKF"}
    assert set(tables["FTCEKF"]) == {"r_preset", "R1", "R2", "R3", "R4", "lsb_gyro_rad_s", "noise_std_gyro_rad_s",
                                     "lsb_mag_uT", "noise_std_mag_uT"}
    assert tables["FTCEKF"]["r_preset"] == "custom"          # R1..R4 are flown, never ignored
    sp = tables["Sensors"]
    # the stuck checks get the calibrated quantization and white noise
    assert tables["FTCEKF"]["lsb_gyro_rad_s"] == sp["gyro_lsb_rad_s"]
    assert tables["FTCEKF"]["noise_std_mag_uT"] == sp["sigma_mag_uT"]
    # for the robust preset (the default), R leaves out the biases its bias states estimate
    robust = read_params_file(write_calibration(short_cal, tmp_path / "robust.toml")[0])["FTCEKF"]
    assert robust["R2"] == pytest.approx(sp["sigma_gyro_rad_s"] ** 2 + sp["gyro_lsb_rad_s"] ** 2 / 12.0, rel=1e-12)
    assert robust["R1"] == pytest.approx(sp["sigma_mag_uT"] ** 2 + sp["mag_lsb_uT"] ** 2 / 12.0, rel=1e-12)
    assert 'estimator_preset = "robust"' in (tmp_path / "robust.toml").read_text()
    assert sp["sigma_gyro_rad_s"] ** 2 == pytest.approx(N_GIVEN ** 2 / DT, rel=0.06)
    # R2 = white + quantization + the biases the 12-state filter sees as noise (matched_r's rule,
    # written out here again)
    bias_ms = sum(sp[f"gyro_bias_{a}_rad_s"] ** 2 for a in "xyz") / 3.0
    assert tables["FTCEKF"]["R2"] == pytest.approx(sp["sigma_gyro_rad_s"] ** 2 + sp["gyro_lsb_rad_s"] ** 2 / 12.0
                                                   + bias_ms + sp["gyro_bias_instability_rad_s"] ** 2, rel=1e-12)
    off_ms = sum(sp[f"mag_offset_{a}_uT"] ** 2 for a in "xyz") / 3.0
    assert tables["FTCEKF"]["R1"] == pytest.approx(sp["sigma_mag_uT"] ** 2 + sp["mag_lsb_uT"] ** 2 / 12.0 + off_ms,
                                                   rel=1e-12)
    # the Sensors table builds Sensors.fmu's core with the calibrated effects
    s = Sensors(instance_name="t")
    for k, v in tables["Sensors"].items():
        setattr(s, k, v)
    s.fault_mode = "none"
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    p = s.core.profile
    assert p.gyro_bias_rad_s == pytest.approx(short_cal.gyro_bias_rad_s)
    assert p.gyro_bias_instability_rad_s == pytest.approx(B_GIVEN, rel=0.15)
    assert s.core.gps_rate_hz == REAL.gps_rate_hz
    scn = apply_params(load_scenario("paper-s2"), toml_path)
    assert scn.fmu_parameters()["Sensors"]["noise_profile"] == "custom"
    assert scn.fmu_parameters()["FTCEKF"]["R2"] == tables["FTCEKF"]["R2"]
    assert estimator_params(toml_path) == tables["FTCEKF"]
    assert set(tables["FTCEKF"]) <= set(fmu_parameters("FTCEKF"))


@pytest.mark.parametrize("text, needle", [
    ("[parameters.Sensors]\nsigma_gyro = 1.0\n", "[parameters.Sensors] sigma_gyro"),
    ("[parameters.FTCEKF]\nR2 = \"x\"\n", "[parameters.FTCEKF] R2"),
    ("[parameters.SMC]\nk_phi = 1.0\n", "[parameters.SMC]"),
    ("noise = 1\n", "unknown top-level key(s) noise"),
    ("[meta]\nsource = \"x\"\n", "no [parameters.<Instance>] table"),
    ("[parameters.Sensors\n", "malformed TOML"),
])
def test_params_file_errors_name_the_key(tmp_path, text, needle):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        read_params_file(f)
    assert needle in str(exc.value) and str(f) in str(exc.value)


def test_calibrate_refuses_a_short_or_moving_segment():
    cols, data = static_log(20.0, seed=1)
    log = as_log(cols, data)
    with pytest.raises(CalibrationError, match="segment"):
        calibrate(log, 5.0, 5.5)
    with pytest.raises(CalibrationError, match="start must be before end"):
        calibrate(log, 8.0, 3.0)


def ftcekf(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_cli_static_log_calibrate_and_errors(tmp_path):
    p = ftcekf("static-log", "--out", "s.csv", "--duration", "120", "--seed", "3", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    log = read_sensor_log(tmp_path / "s.csv")
    assert len(log) == 12001 and log.step_s == DT
    p = ftcekf("calibrate", "s.csv", "--out", "c.toml", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "c.toml").exists() and (tmp_path / "c.png").exists()
    assert "gyro x: N = " in p.stdout
    assert read_params_file(tmp_path / "c.toml")["Sensors"]["noise_profile"] == "custom"
    assert_one_line_error(ftcekf("calibrate", "s.csv", "--out", "d.toml", "--start", "100", "--end", "100.5",
                                 cwd=tmp_path), "segment")
    assert_one_line_error(ftcekf("calibrate", "nope.csv", "--out", "d.toml", cwd=tmp_path), "nope.csv")
    assert_one_line_error(ftcekf("calibrate", "s.csv", "--out", "d.toml", "--attitude", "1,2", cwd=tmp_path),
                          "--attitude")
    (tmp_path / "bad.toml").write_text("[parameters.FTCEKF]\nR9 = 1.0\n")
    assert_one_line_error(ftcekf("estimate", "s.csv", "--out", "e.csv", "--params", "bad.toml", cwd=tmp_path),
                          "R9")
    assert_one_line_error(ftcekf("run", "paper-s2", "--out", "r", "--params", "bad.toml", cwd=tmp_path), "R9")
    assert not (tmp_path / "d.toml").exists()


@pytest.mark.slow
def test_thirty_minute_log_recovers_within_ten_percent():
    """The issue's check: 30 minutes, N and B within 10 % (figures in docs/sensors.md)."""
    cal = calibrate(as_log(*static_log(1800.0, seed=1)))
    for f in cal.gyro:
        assert f.noise_density == pytest.approx(N_GIVEN, rel=0.10)
    assert np.mean([f.bias_instability for f in cal.gyro]) == pytest.approx(B_GIVEN, rel=0.10)

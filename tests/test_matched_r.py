"""Measurement noise R matched to the sensor profile (issue 14, item 3): estimator_fmu.config
matched_r / resolve_r, FTCEKF.fmu's r_preset and noise_profile, the scenario and the core loop."""
from __future__ import annotations

import math

import pytest

from cosim.flight.coreloop import scenario_loop_config
from cosim.flight.scenarios import Scenario
from estimator_fmu.config import TABLE5_R, ConfigError, matched_r, resolve_r
from fmi_support.slave_base import SlaveError
from sensors_fmu.models import NOISE_PROFILES
from test_estimator_slave import make_slave

DEG = math.pi / 180.0


def test_paper_profile_matches_table5():
    # the "paper" profile's true noise is Table 5's R: matching gives it back
    assert matched_r(NOISE_PROFILES["paper"]) == pytest.approx(TABLE5_R, rel=1e-15)


def test_realistic_figures_by_hand():
    """docs/sensors.md's figures, written out: HMC5883L 0.2 uT, 1/1090 G LSB, offset (2, -1.5, 1) uT;
    MPU-6000 0.05 deg/s per sample, 1/131 deg/s LSB, bias (0.2, -0.15, 0.1) deg/s, B = 0.003 deg/s,
    scale (1, -1.5, 2) % at 0.5 rad/s; u-blox 2.5 m CEP (x1.5 vertical), 0.05 m/s, 0.1 s latency."""
    r1, r2, r3, r4 = matched_r(NOISE_PROFILES["realistic"])
    assert r1 == pytest.approx(0.2 ** 2 + (0.1 / 1.09) ** 2 / 12 + (4 + 2.25 + 1) / 3, rel=1e-12)
    gyro = ((0.05 * DEG) ** 2 + (DEG / 131) ** 2 / 12 + (0.04 + 0.0225 + 0.01) / 3 * DEG ** 2
            + (0.003 * DEG) ** 2 + (1e-4 + 2.25e-4 + 4e-4) / 3 * 0.25)
    assert r2 == pytest.approx(gyro, rel=1e-9)
    s_xy = 2.5 / math.sqrt(2 * math.log(2))
    # + the motion over the 0.1 s GPS latency at 1.25 m/s and 1.1 m/s^2
    assert r3 == pytest.approx((2 * s_xy ** 2 + (1.5 * s_xy) ** 2) / 3 + (1.25 * 0.1) ** 2, rel=1e-12)
    assert r4 == pytest.approx(0.05 ** 2 + (1.1 * 0.1) ** 2, rel=1e-12)


def test_resolve_auto_table5_matched_custom():
    assert resolve_r("auto", "paper", {}) == (TABLE5_R, "table5")
    assert resolve_r("auto", "mems", {}) == (matched_r(NOISE_PROFILES["mems"]), "matched")
    assert resolve_r("table5", "realistic", {}) == (TABLE5_R, "table5")
    r, how = resolve_r("auto", "realistic", {"R2": 1e-4})
    assert how == "custom" and r == (TABLE5_R[0], 1e-4, TABLE5_R[2], TABLE5_R[3])
    # Table 5's own value cannot be told from an untouched FMU parameter: not "given"
    assert resolve_r("auto", "realistic", {"R2": TABLE5_R[1]})[1] == "matched"


@pytest.mark.parametrize("preset", ["table5", "matched"])
def test_r_beside_a_preset_is_refused(preset):
    with pytest.raises(ConfigError, match=r"^r_preset: R3 = 2\.0 given, but R1\.\.R4 are used only with r_preset"):
        resolve_r(preset, "realistic", {"R3": 2.0})


def test_matched_needs_a_named_profile():
    with pytest.raises(ConfigError, match="^noise_profile: r_preset = matched needs a named sensor profile"):
        resolve_r("matched", "custom", {})
    with pytest.raises(ConfigError, match="^r_preset: must be one of"):
        resolve_r("tabel5", "paper", {})


def test_slave_flies_the_resolved_r():
    r = make_slave(noise_profile="realistic").core.cekf1.stack.r_diag[::3].tolist()
    assert r == pytest.approx(list(matched_r(NOISE_PROFILES["realistic"])), rel=1e-15)
    assert make_slave().core.cekf1.stack.r_diag[::3].tolist() == list(TABLE5_R)
    assert make_slave(noise_profile="realistic", R2=1e-4).core.cekf1.stack.r_diag[3] == 1e-4


def test_slave_refuses_r_beside_a_preset():
    with pytest.raises(SlaveError, match=r"^r_preset: R2 = 0\.0001 given, but R1\.\.R4 are used only with"):
        make_slave(noise_profile="realistic", r_preset="matched", R2=1e-4)
    with pytest.raises(SlaveError, match="^noise_profile: r_preset = matched needs"):
        make_slave(noise_profile="nonesuch", r_preset="matched")


def test_scenario_and_core_loop_resolve_alike():
    scn = Scenario(name="t", noise_profile="realistic").validate()
    ftc = scn.fmu_parameters()["FTCEKF"]
    assert ftc["noise_profile"] == "realistic" and ftc["r_preset"] == "auto"
    t = scenario_loop_config(scn).tuning
    assert (t.R1, t.R2, t.R3, t.R4) == matched_r(NOISE_PROFILES["realistic"])
    t = scenario_loop_config(Scenario(name="t", noise_profile="realistic", r_preset="table5").validate()).tuning
    assert (t.R1, t.R2, t.R3, t.R4) == TABLE5_R

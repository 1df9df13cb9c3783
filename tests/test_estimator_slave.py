"""Tests of the FTCEKF estimator FMU adapter (estimator_fmu.slave), instantiated directly."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from controller_fmu.smc import SMCController
from fmi_support.slave_base import SlaveError
from plant_fmu.params import STATE_NAMES, STATE_UNITS
from plant_fmu.plant import PlantCore
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FaultSpec

from estimator_fmu.config import X0_PAPER, DetectorConfig, FilterTuning
from estimator_fmu.ftcekf import FTCEKF as FTCEKFCore
from estimator_fmu.slave import FTCEKF

TS = 0.01
INPUTS = ("mag_x", "mag_y", "mag_z", "gyro_x", "gyro_y", "gyro_z", "gps_x", "gps_y", "gps_z",
          "gps_vx", "gps_vy", "gps_vz")


@functools.lru_cache(maxsize=None)
def flight_inputs(duration_s, faults=None, seed=3):
    """A helix flight (truth-fed SMC) in the co-simulation order plant -> sensors -> estimator
    -> controller: z[k], g[k] are the readings at t_k, u[k] the command held over
    [t_{k-1}, t_k] (what the estimator's doStep(t_{k-1}, TS) receives, k >= 1), x[k] the truth."""
    plant, ctl = PlantCore(), SMCController()
    sens = SensorSuite("paper", faults=faults, seed=seed)
    z, g, u, x = [], [], [], []
    uk = (0.0, 0.0, 0.0, 0.0)
    for k in range(int(round(duration_s / TS))):
        if k > 0:
            plant.step(uk, TS)
        xt = plant.x
        sens.measure(xt, k)
        z.append(sens.outputs.copy())
        g.append(bool(sens.gps_new))
        u.append(uk)
        x.append(xt)
        uk = tuple(float(v) for v in ctl.step(xt, k * TS)[0])
    return np.array(z), tuple(g), tuple(u), np.array(x)


def make_slave(start_time=0.0, **params) -> FTCEKF:
    """The slave with ``params`` over the paper preset's start values (the presets have their own
    tests, tests/test_options.py)."""
    params.setdefault("preset", "paper")
    s = FTCEKF(instance_name="est")
    for k, v in params.items():
        setattr(s, k, v)
    s.setup_experiment(start_time=start_time)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def set_inputs(s: FTCEKF, z, gps_new, u) -> None:
    for name, v in zip(INPUTS, z):
        setattr(s, name, float(v))
    s.gps_new = gps_new
    s.u1, s.u2, s.u3, s.u4 = u


def outputs(s: FTCEKF) -> tuple:
    return (tuple(getattr(s, n + "_hat") for n in STATE_NAMES)
            + tuple(getattr(s, "sigma_" + n) for n in STATE_NAMES)
            + (s.fault_flag, s.detector_statistic, s.active_mode, s.detection_time_s))


# ------------------------------------------------------------------------------- declaration
def test_variables_units_and_causality():
    s = FTCEKF(instance_name="est")
    meta = s._meta
    for name, unit in zip(INPUTS, ("uT",) * 3 + ("rad/s",) * 3 + ("m",) * 3 + ("m/s",) * 3):
        assert meta[name] == {"unit": unit, "min": None, "max": None, "causality": "input"}
    for name, unit in (("u1", "N"), ("u2", "N"), ("u3", "N"), ("u4", "N.m")):
        assert meta[name]["unit"] == unit and meta[name]["causality"] == "input"
    assert meta["gps_new"]["causality"] == "input"
    for name, unit in zip(STATE_NAMES, STATE_UNITS):
        assert meta[name + "_hat"]["unit"] == unit and meta[name + "_hat"]["causality"] == "output"
        assert meta["sigma_" + name]["unit"] == unit and meta["sigma_" + name]["min"] == 0.0
        assert meta[name + "0_hat"]["causality"] == "parameter"
    for name in ("fault_flag", "detector_statistic", "active_mode", "detection_time_s"):
        assert meta[name]["causality"] == "output"
    assert meta["detection_time_s"]["unit"] == "s"
    for name in ("mode", "q_preset", "Q1", "Q2", "Q3", "Q4", "R1", "R2", "R3", "R4", "P0", "gyro_model",
                 "detector_mode", "pfa_upper", "pfa_lower", "window", "persistence", "arming_delay_s",
                 "stuck_count", "rho", "mu", "paper_w_source", "step_size_s", "m", "Ix", "Iy", "Iz", "drag"):
        assert meta[name]["causality"] == "parameter", name
    assert (meta["R1"]["unit"], meta["R2"]["unit"], meta["Q2"]["unit"]) == ("uT2", "rad2/s2", "rad2/s2")
    # units reach the model description
    root = s.to_xml()
    sv = {v.get("name"): v for v in root.iter("ScalarVariable")}
    assert sv["psi_hat"].find("Real").get("unit") == "rad"
    assert sv["sigma_x_dot"].find("Real").get("unit") == "m/s"
    assert sv["theta0_hat"].find("Real").get("max") == repr(0.5 * math.pi)
    assert {u.get("name") for u in root.find("UnitDefinitions")} >= {"uT", "rad/s", "uT2"}


def test_initialization_outputs_x0():
    s = make_slave()
    for name, v in zip(STATE_NAMES, X0_PAPER):
        assert getattr(s, name + "_hat") == v
    for name in STATE_NAMES:
        assert getattr(s, "sigma_" + name) == pytest.approx(math.sqrt(0.1), rel=1e-15)
    assert s.psi_hat == -math.pi / 3
    assert (s.fault_flag, s.active_mode, s.detection_time_s) == (False, 1, -1.0)


def test_parameters_reach_the_core():
    s = make_slave(q_preset="optimized", R2=0.07, P0=0.2, psi0_hat=0.5, m=0.5, Iz=8e-3, drag=1.1,
                   detector_mode="paper", rho=0.02, mode="cekf1", gyro_model="euler", window=20)
    c = s.core
    assert (c.tuning.Q1, c.tuning.Q4) == (9.39e-7, 8.36e-5)
    assert (c.tuning.R2, c.tuning.P0, c.tuning.X0[2], c.tuning.gyro_model) == (0.07, 0.2, 0.5, "euler")
    assert c.params.m == 0.5 and c.params.Iz == 8e-3 and c.params.Kfdx == pytest.approx(5.5670e-4 * 1.1)
    assert c.detector.config.mode == "paper" and c.detector.config.rho == 0.02 and c.detector.config.window == 20
    assert c.scenario == "cekf1" and c.cekf2 is None
    s = make_slave(q_preset="custom", Q1=1e-9, Q2=2e-9, Q3=3e-9, Q4=4e-9)
    assert (s.core.tuning.Q1, s.core.tuning.Q2, s.core.tuning.Q3, s.core.tuning.Q4) == (1e-9, 2e-9, 3e-9, 4e-9)


@pytest.mark.parametrize("name, value", [
    ("P0", -1.0), ("R2", 0.0), ("R1", float("nan")), ("theta0_hat", 2.0), ("psi0_hat", float("inf")),
    ("mode", "cekf3"), ("detector_mode", "glrt"), ("q_preset", "gwo"), ("gyro_model", "quat"),
    ("paper_w_source", "truth"), ("window", 0), ("stuck_count", 1), ("persistence", 0),
    ("pfa_upper", 0.9), ("pfa_lower", -0.1), ("arming_delay_s", -1.0), ("rho", 0.0), ("mu", -1.0),
    ("step_size_s", 0.0), ("m", 0.0), ("Ix", -1.0), ("drag", -0.5),
])
def test_invalid_parameter_names_variable(name, value):
    s = FTCEKF(instance_name="est")
    setattr(s, name, value)
    if name.startswith("Q"):
        s.q_preset = "custom"
    s.enter_initialization_mode()
    with pytest.raises(SlaveError) as ei:
        s.exit_initialization_mode()
    assert str(ei.value).startswith(name), str(ei.value)
    assert any(name in m.msg for m in s.log_queue)        # logged through the FMI logger


def test_invalid_custom_q():
    s = FTCEKF(instance_name="est")
    s.q_preset, s.Q3 = "custom", -1e-9
    with pytest.raises(SlaveError, match="^Q3"):
        s.exit_initialization_mode()


@pytest.mark.parametrize("preset", ["not_optimized", "optimized"])
def test_a_q_set_beside_a_preset_is_refused_not_ignored(preset):
    """Issue 14: Q4 set with a Table 5 preset used to be ignored without a word."""
    s = FTCEKF(instance_name="est")
    s.q_preset, s.Q4 = preset, 1e-3
    s.enter_initialization_mode()
    with pytest.raises(SlaveError, match=r"^Q4 = 0\.001: Q1\.\.Q4 are used only with q_preset = custom"):
        s.exit_initialization_mode()
    ok = FTCEKF(instance_name="est")           # the same value with custom flies it
    ok.q_preset, ok.Q4 = "custom", 1e-3
    ok.enter_initialization_mode()
    ok.exit_initialization_mode()
    assert ok.core.tuning.Q4 == 1e-3


# ------------------------------------------------------------------------------- stepping
def test_slave_equals_core_bit_for_bit():
    z, g, u, _ = flight_inputs(8.0)
    s = make_slave()
    core = FTCEKFCore(FilterTuning(), DetectorConfig(), "ftcekf")
    for k in range(1, len(u)):
        set_inputs(s, z[k], g[k], u[k])
        assert s.do_step((k - 1) * TS, TS)
        core.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], g[k], u[k], TS)
        assert tuple(getattr(s, n + "_hat") for n in STATE_NAMES) == tuple(core.x_hat.tolist())
        assert tuple(getattr(s, "sigma_" + n) for n in STATE_NAMES) == tuple(core.sigma.tolist())
    assert s.detector_statistic == core.statistic and math.isfinite(s.detector_statistic)


def test_fault_detection_outputs_with_start_offset():
    # the experiment starts at t0 = 100 s; the gyro dies 6 s in (after the 5 s arming delay)
    z, g, u, x = flight_inputs(7.0, faults=FaultSpec("gyro", "zero", t_fault_s=6.0))
    t0 = 100.0
    s = make_slave(start_time=t0)
    modes = []
    modes = {}
    for k in range(1, len(u)):
        set_inputs(s, z[k], g[k], u[k])
        assert s.do_step(t0 + (k - 1) * TS, TS)
        modes[k] = s.active_mode                 # output at t0 + k TS
    assert s.fault_flag and s.active_mode == 2
    assert t0 + 6.0 <= s.detection_time_s < t0 + 6.5
    k_det = round((s.detection_time_s - t0) / TS)
    assert modes[k_det - 1] == 1 and modes[k_det] == 2
    assert s.psi_hat == s.core.cekf2.x[2]
    e = [getattr(s, n + "_hat") - v for n, v in zip(STATE_NAMES[:3], x[-1][:3])]
    assert max(abs(v) for v in e) < math.radians(3.0)


def test_nonfinite_input_skipped_logged_once():
    z, g, u, _ = flight_inputs(3.0)
    s = make_slave()
    for k in range(1, len(u)):
        zk = z[k].copy()
        if k >= 100:
            zk[4] = float("nan")          # gyro_y dead (NaN) from 1 s
        if 150 <= k < 160:
            zk[0] = float("inf")          # a burst of inf on mag_x
        set_inputs(s, zk, g[k], u[k])
        assert s.do_step((k - 1) * TS, TS)
        assert all(math.isfinite(v) for v in outputs(s)[:24])
    msgs = [m.msg for m in s.log_queue]
    assert sum("gyro_y" in m for m in msgs) == 1 and sum("mag_x" in m for m in msgs) == 1
    assert len(msgs) == 2
    assert not s.fault_flag               # NaN gyro counts as failing, but the detector arms at 5 s


def test_fmu_state_roundtrip_reproduces_continuation():
    z, g, u, _ = flight_inputs(7.0, faults=FaultSpec("gyro", "garbage", t_fault_s=5.5, magnitude=1.0))
    k_save = 540
    a = make_slave()
    for k in range(1, k_save):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    blob = a._fmu_state_to_bytes(a._get_fmu_state())
    b = FTCEKF(instance_name="est2")
    b._set_fmu_state(FTCEKF._fmu_state_from_bytes(blob))
    assert outputs(b) == outputs(a)
    for k in range(k_save, len(u)):
        for s in (a, b):
            set_inputs(s, z[k], g[k], u[k])
            assert s.do_step((k - 1) * TS, TS)
        assert outputs(a) == outputs(b)
    assert a.fault_flag and a.active_mode == 2


def test_communication_step_multiple_of_filter_step():
    z, g, u, _ = flight_inputs(1.0)
    s = make_slave()
    core = FTCEKFCore()
    for j, k in enumerate(range(2, 60, 2)):
        set_inputs(s, z[k], g[k], u[k])
        assert s.do_step(2 * j * TS, 2 * TS)
        core.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], g[k], u[k], TS, n_predict=2)
        assert s.phi_hat == core.x_hat[0] and s.z_dot_hat == core.x_hat[11]
    t = s.expected_time_s()
    assert not s.do_step(t, 0.015)        # not a multiple of step_size_s: fmi2Discard
    assert any("integer multiple" in m.msg for m in s.log_queue)


def test_nonfinite_command_discards():
    s = make_slave()
    s.mag_x, s.mag_z = 22.0, -42.0
    s.u1 = float("nan")
    assert not s.do_step(0.0, TS)
    assert any("u:" in m.msg for m in s.log_queue)
    assert s.psi_hat == X0_PAPER[2]       # outputs unchanged


@pytest.mark.parametrize("latency", [0, 4])
def test_a_state_that_cannot_be_read_is_refused_and_changes_nothing(latency):
    """fmi2SetFMUstate with a damaged state: a SlaveError naming what failed, and the slave keeps
    the state it had (no half-restored filters), with and without the delayed-fusion wrapper."""
    import copy
    z, g, u, _ = flight_inputs(1.0)
    a = make_slave(latency_gps_steps=latency)
    b = make_slave(latency_gps_steps=latency)
    for k in range(1, 60):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
        if k < 20:
            set_inputs(b, z[k], g[k], u[k])
            assert b.do_step((k - 1) * TS, TS)
    good = a.get_internal_state()
    bad = copy.deepcopy(good)
    core = bad["core"]["core"] if latency else bad["core"]
    core["detector"] = {"nonsense": 1}           # the filters' parts readable, the detector's not
    before = copy.deepcopy(b.get_internal_state())
    with pytest.raises(SlaveError, match="FMU state: .*keeps its state"):
        b.set_internal_state(bad)
    assert b.get_internal_state() == before
    b.set_internal_state(good)
    assert b.get_internal_state() == good

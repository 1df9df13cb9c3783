"""SMC slave (controller_fmu.slave) instantiated directly, no FMU build."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pythonfmu.enums import Fmi2Causality, Fmi2Status

from controller_fmu.reference import HoverReference
from controller_fmu.slave import SMC
from controller_fmu.smc import SMCController
from fmi_support.slave_base import SlaveError
from plant_fmu.params import STATE_NAMES, TABLE4
from plant_fmu.plant import PlantCore

DT = 0.01


def _make(**params) -> SMC:
    s = SMC(instance_name="smc")
    for k, v in params.items():
        setattr(s, k, v)
    return s


def _init(s: SMC, x=None) -> SMC:
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    if x is not None:
        _set_inputs(s, x)
    s.exit_initialization_mode()
    return s


def _set_inputs(s: SMC, x) -> None:
    for n, v in zip(STATE_NAMES, x):
        setattr(s, n, float(v))


def _u(s: SMC):
    return (s.u1, s.u2, s.u3, s.u4)


def test_variables_and_units():
    s = SMC(instance_name="smc")
    by_name = {v.name: v for v in s.vars.values()}
    outs = {n for n, v in by_name.items() if v.causality == Fmi2Causality.output}
    assert outs == {"u1", "u2", "u3", "u4", "x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d", "hold_flag"}
    ins = [n for n, v in by_name.items() if v.causality == Fmi2Causality.input]
    assert ins == list(STATE_NAMES)
    for n in ("lambda_phi", "k_z", "sigma_x", "switching", "trajectory", "helix_radius", "psi_d_rad",
              "filter_omega", "step_size_s", "m", "Ix", "Iy", "Iz", "Kfdx", "Kfaz"):
        assert by_name[n].causality == Fmi2Causality.parameter, n
    xml = s.to_xml()
    units = {sv.get("name"): (sv[0].get("unit") if len(sv) else None) for sv in xml.find("ModelVariables")}
    assert units["u1"] == "N" and units["u4"] == "N.m" and units["x_d"] == "m" and units["phi_d"] == "rad"
    assert units["lambda_phi"] == "1/s" and units["sigma_x"] == "m/s" and units["Ix"] == "kg.m2"
    # every Real carries a unit attribute or its unit in the description
    for sv in xml.find("ModelVariables"):
        if sv[0].tag == "Real" and sv[0].get("unit") is None:
            assert "[" in sv.get("description"), sv.get("name")


def test_initial_outputs_match_core():
    x0 = np.zeros(12)
    x0[6] = 0.3
    s = _init(_make(), x0)
    u_core, _ = SMCController().step(x0, 0.0)
    assert _u(s) == tuple(u_core)
    assert (s.x_d, s.y_d, s.z_d) == (0.0, 2.0, 0.0)
    assert s.psi_d == 0.1 and s.hold_flag is False
    assert math.isfinite(s.phi_d) and abs(s.theta_d) <= 0.5


def test_closed_loop_with_slave_equals_core_and_tracks():
    """Gauss-Seidel: plant steps, its state at t+h feeds do_step(t, h) -> U(t+h)."""
    n = 1500
    s = _init(_make())
    plant = PlantCore()
    core = SMCController()
    plant_ref = PlantCore()
    u_core, _ = core.step_tuple(plant_ref.state, 0.0)
    assert _u(s) == u_core
    for i in range(n):
        plant.step(_u(s), DT)
        _set_inputs(s, plant.state)
        assert s.do_step(i * DT, DT) is True
        plant_ref.step(u_core, DT)
        u_core, _ = core.step_tuple(plant_ref.state, (i + 1) * DT)
        assert _u(s) == u_core
    t = n * DT
    ref = np.array([2 * math.sin(0.3 * math.pi * t), 2 * math.cos(0.3 * math.pi * t), t])
    assert np.linalg.norm(np.array(plant.state[6:9]) - ref) < 0.01
    np.testing.assert_allclose((s.x_d, s.y_d, s.z_d), ref, atol=1e-12)


def test_hover_trajectory_parameters():
    s = _init(_make(trajectory="hover", hover_x=1.0, hover_y=-2.0, hover_z=3.0, psi_d_rad=0.2))
    assert (s.x_d, s.y_d, s.z_d, s.psi_d) == (1.0, -2.0, 3.0, 0.2)
    assert isinstance(s.core.reference, HoverReference)


@pytest.mark.parametrize("name,value,match", [
    ("k_phi", -1.0, "k_phi"),
    ("sigma_z", 0.0, "sigma_z"),
    ("lambda_x", float("nan"), "lambda_x"),
    ("switching", "tanh", "switching"),
    ("trajectory", "circle", "trajectory"),
    ("helix_radius", -2.0, "radius"),
    ("m", 0.0, "m = 0.0: must be > 0"),
    ("filter_omega", 0.0, "filter_omega"),
    ("max_tilt", 2.0, "max_tilt"),
    ("motor_lag", -0.01, "motor_lag = -0.01: must be a finite number >= 0 s"),
])
def test_bad_parameters_raise_slave_error(name, value, match):
    s = _make(**{name: value})
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    with pytest.raises(SlaveError, match=match):
        s.exit_initialization_mode()


def test_step_size_mismatch_and_time_check():
    s = _init(_make())
    with pytest.raises(SlaveError, match="step_size_s"):
        s.do_step(0.0, 0.02)
    s = _init(_make(step_size_s=0.02))
    assert s.do_step(0.0, 0.02) is True
    with pytest.raises(SlaveError, match="expected"):
        s.do_step(0.0, 0.02)          # base class: must start at t0 + n*h = 0.02


def test_non_finite_input_holds_command_and_flags():
    s = _init(_make())
    plant = PlantCore()
    for i in range(20):
        plant.step(_u(s), DT)
        _set_inputs(s, plant.state)
        s.do_step(i * DT, DT)
    u_before = _u(s)
    s.phi = float("nan")
    assert s.do_step(20 * DT, DT) is True
    assert s.hold_flag is True and _u(s) == u_before
    warnings = [m for m in s.log_queue if m.status == Fmi2Status.warning]
    assert len(warnings) == 1 and "phi" in warnings[0].msg
    s.do_step(21 * DT, DT)            # still invalid: no second warning
    assert len([m for m in s.log_queue if m.status == Fmi2Status.warning]) == 1
    _set_inputs(s, plant.state)
    s.do_step(22 * DT, DT)
    assert s.hold_flag is False and _u(s) != u_before


def test_internal_state_roundtrip_reproduces_continuation():
    s = _init(_make())
    plant = PlantCore()
    for i in range(100):
        plant.step(_u(s), DT)
        _set_inputs(s, plant.state)
        s.do_step(i * DT, DT)
    fmu_state = s._fmu_state_from_bytes(s._fmu_state_to_bytes(s._get_fmu_state()))
    internal = json.loads(json.dumps(s.get_internal_state()))
    x_saved = plant.state

    def cont(slave, start):
        p = PlantCore()
        p.state = x_saved
        out = []
        for i in range(start, start + 100):
            p.step(_u(slave), DT)
            _set_inputs(slave, p.state)
            slave.do_step(i * DT, DT)
            out.append(_u(slave))
        return out

    a = cont(s, 100)
    # FMU-level state (variables + internal) into a fresh instance
    s2 = SMC(instance_name="smc2")
    s2._set_fmu_state(fmu_state)
    assert cont(s2, 100) == a
    # internal state only, into an initialized instance
    s3 = _init(_make())
    for i in range(100):
        s3.do_step(i * DT, DT)        # advance its base counter to the same point
    s3.set_internal_state(internal)
    _set_inputs(s3, x_saved)
    assert cont(s3, 100) == a


def test_model_parameters_reach_the_law():
    x0 = np.zeros(12)
    s_nom = _init(_make(), x0)
    s_heavy = _init(_make(m=2.0 * TABLE4.m), x0)
    assert s_heavy.u1 == pytest.approx(2.0 * s_nom.u1, rel=1e-12)
    s_iner = _init(_make(Ix=2.0 * TABLE4.Ix), x0)
    assert s_iner.u2 == pytest.approx(2.0 * s_nom.u2, rel=1e-6)

"""Tier 2: the Quadrotor slave class, instantiated directly (no build)."""
import json

import numpy as np
import pytest

from fmi_support.slave_base import SlaveError
from plant_fmu.plant import PlantCore
from plant_fmu.slave import Quadrotor


def make(**params):
    s = Quadrotor(instance_name="q")
    for k, v in params.items():
        setattr(s, k, v)
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def test_slave_equals_core():
    s = make(phi_0=0.1, z_0=3.0)
    core = PlantCore(x0=[0.1, 0, 0, 0, 0, 0, 0, 0, 3.0, 0, 0, 0])
    u = (5.0, 0.001, -0.002, 0.0003)
    s.u1, s.u2, s.u3, s.u4 = u
    for k in range(50):
        assert s.do_step(k * 0.01, 0.01)
        core.step(u, 0.01)
    assert [s.phi, s.theta, s.psi, s.z] == [core.state[0], core.state[1], core.state[2], core.state[8]]


def test_bad_parameter_names_variable():
    s = Quadrotor(instance_name="q")
    s.m = -1.0
    s.enter_initialization_mode()
    with pytest.raises(SlaveError, match=r"^m = -1.0: must be > 0$"):
        s.exit_initialization_mode()
    assert any("m = -1.0: must be > 0" in m.msg for m in s.log_queue)


def test_wrong_start_time_and_step_rejected():
    with pytest.raises(SlaveError, match="expected 0.0"):
        make().do_step(0.5, 0.01)
    with pytest.raises(SlaveError, match="must be > 0"):
        make().do_step(0.0, 0.0)
    s = make()
    assert s.do_step(0.0, 0.01)
    with pytest.raises(SlaveError, match="expected 0.01"):
        s.do_step(0.0, 0.01)
    # after an error the instance refuses to go on
    with pytest.raises(SlaveError, match="without a successful initialization"):
        s.do_step(0.01, 0.01)


def test_in_fmu_mode_errors_are_logged_not_raised():
    s = Quadrotor(instance_name="q", logger=0)  # as pythonfmu's C layer constructs it
    s.m = -1.0
    s.enter_initialization_mode()
    s.exit_initialization_mode()  # must not raise through pythonfmu
    assert any(m.status.name == "error" and "m = -1.0: must be > 0" in m.msg for m in s.log_queue)
    assert s.do_step(0.0, 0.01) is False


def test_discard_on_envelope_with_reason():
    s = make(phi_0=1.5, phi_dot_0=10.0)
    assert s.do_step(0.0, 0.01) is False
    assert any("roll angle" in m.msg for m in s.log_queue)


def test_fmu_state_roundtrip_bit_for_bit():
    s = make()
    s.u1, s.u2 = 5.0, 0.002
    for k in range(20):
        s.do_step(k * 0.01, 0.01)
    st = Quadrotor._fmu_state_from_bytes(Quadrotor._fmu_state_to_bytes(s._get_fmu_state()))
    json.dumps(st)
    ref = []
    for k in range(20, 60):
        s.do_step(k * 0.01, 0.01)
        ref.append((s.phi, s.x, s.z))
    s2 = Quadrotor(instance_name="q2")
    s2._set_fmu_state(st)
    out = []
    for k in range(20, 60):
        assert s2.do_step(k * 0.01, 0.01)
        out.append((s2.phi, s2.x, s2.z))
    assert out == ref


def test_model_description_has_units_and_structure():
    s = Quadrotor(instance_name="q")
    xml = s.to_xml()
    units = {u.get("name") for u in xml.find("UnitDefinitions")}
    assert {"rad", "rad/s", "m", "m/s", "N", "N.m", "kg"} <= units
    reals = {sv.get("name"): sv[0] for sv in xml.find("ModelVariables")}
    assert reals["phi"].get("unit") == "rad" and reals["u4"].get("unit") == "N.m"
    ms = xml.find("ModelStructure")
    assert ms.find("Outputs") is not None and ms.find("InitialUnknowns") is not None
    assert len(list(ms.find("Outputs"))) == 12
    assert xml.find("CoSimulation").get("needsExecutionTool") == "false"
    assert xml.find("CoSimulation").get("canGetAndSetFMUstate") == "true"

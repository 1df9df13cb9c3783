"""Tests of the Sensors FMU slave, instantiated directly (no FMU build)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmi_support.slave_base import SlaveError
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FaultSpec
from sensors_fmu.models import PAPER_PROFILE, gyroscope, magnetometer
from sensors_fmu.slave import INPUTS, OUTPUTS, Sensors

H = 0.01
IN_NAMES = [n for n, _, _ in INPUTS]
OUT_NAMES = [n for n, _, _ in OUTPUTS]


def state(k: int) -> np.ndarray:
    t = k * H
    return np.array([0.1 * math.sin(t), 0.05, 0.2 * t, 0.1 * math.cos(t), 0.0, 0.2,
                     math.cos(t), math.sin(t), t, -math.sin(t), math.cos(t), 1.0])


def make(**params) -> Sensors:
    s = Sensors(instance_name="t")
    for k, v in params.items():
        setattr(s, k, v)
    return s


def set_inputs(s: Sensors, x) -> None:
    for n, v in zip(IN_NAMES, x):
        setattr(s, n, float(v))


def start(s: Sensors, x0=None) -> None:
    set_inputs(s, state(0) if x0 is None else x0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()


def outputs(s: Sensors) -> np.ndarray:
    return np.array([getattr(s, n) for n in OUT_NAMES])


def advance(s: Sensors, n: int, k0: int = 0, t0: float = 0.0):
    """n do_steps from step k0; inputs state(k+1) are set before step k -> k+1."""
    out, new = [], []
    for k in range(k0, k0 + n):
        set_inputs(s, state(k + 1))
        assert s.do_step(t0 + k * H, H)
        out.append(outputs(s))
        new.append(s.gps_new)
    return np.array(out), np.array(new)


def test_variables_units_and_causality():
    s = Sensors(instance_name="t")
    units = dict(phi="rad", theta="rad", psi="rad", phi_dot="rad/s", theta_dot="rad/s", psi_dot="rad/s",
                 x="m", y="m", z="m", x_dot="m/s", y_dot="m/s", z_dot="m/s",
                 mag_x="uT", mag_y="uT", mag_z="uT", gyro_x="rad/s", gyro_y="rad/s", gyro_z="rad/s",
                 gps_x="m", gps_y="m", gps_z="m", gps_vx="m/s", gps_vy="m/s", gps_vz="m/s",
                 sigma_mag_uT="uT", sigma_gyro_rad_s="rad/s", sigma_gps_pos_xy_m="m",
                 sigma_gps_pos_z_m="m", sigma_gps_vel_m_s="m/s", gps_pos_tau_s="s",
                 gps_rate_hz="Hz", fault_time_s="s", step_size_s="s")
    for name, unit in units.items():
        assert s._meta[name]["unit"] == unit, name
    caus = {v.name: v.causality.name for v in s.vars.values()}
    assert [n for n, c in caus.items() if c == "input"] == IN_NAMES
    assert [n for n, c in caus.items() if c == "output"] == OUT_NAMES + ["gps_new"]
    for p in ("noise_profile", "gyro_model", "gps_rate_hz", "seed", "fault_sensor", "fault_mode",
              "fault_axes", "fault_time_s", "fault_magnitude", "fault_probability", "step_size_s"):
        assert caus[p] == "parameter", p
    # start values: the paper profile and the paper's fault
    assert s.noise_profile == "paper" and s.gyro_model == "body"
    assert s.sigma_gyro_rad_s == PAPER_PROFILE.sigma_gyro_rad_s
    assert (s.fault_sensor, s.fault_mode, s.fault_axes, s.fault_time_s) == ("gyro", "zero", "xyz", 30.0)
    assert s.step_size_s == 0.01
    assert all(v.description for v in s.vars.values())


def test_model_description_carries_units():
    xml = Sensors(instance_name="t").to_xml()
    by_name = {sv.get("name"): sv for sv in xml.find("ModelVariables")}
    assert by_name["mag_x"][0].get("unit") == "uT"
    assert by_name["gyro_z"][0].get("unit") == "rad/s"
    assert by_name["gps_new"][0].tag == "Boolean"


def test_slave_matches_core_bit_for_bit():
    s = make(seed=17, noise_profile="mems", fault_mode="bias", fault_sensor="mag", fault_time_s=0.5,
             fault_magnitude=2.0)
    start(s)
    core = SensorSuite("mems", seed=17, dt_s=H, faults=[FaultSpec("mag", "bias", "xyz", 0.5, 2.0)])
    core.measure(state(0), 0)
    assert np.array_equal(outputs(s), core.outputs)
    assert s.gps_new is True
    out, new = advance(s, 120)
    for k in range(120):
        core.measure(state(k + 1), k + 1)
        assert np.array_equal(out[k], core.outputs)
        assert new[k] == core.gps_new


def test_noise_free_custom_profile_gives_truth():
    zeros = {n: 0.0 for n in ("sigma_mag_uT", "sigma_gyro_rad_s", "sigma_gps_pos_xy_m",
                              "sigma_gps_pos_z_m", "sigma_gps_vel_m_s")}
    s = make(noise_profile="custom", fault_mode="none", **zeros)
    start(s)
    out, _ = advance(s, 20)
    x = state(20)
    np.testing.assert_allclose(out[-1, 0:3], magnetometer(*x[0:3]), atol=1e-12)
    np.testing.assert_allclose(out[-1, 3:6], gyroscope(x[0], x[1], *x[3:6]), atol=1e-12)
    np.testing.assert_allclose(out[-1, 6:12], x[6:12], atol=1e-12)
    # sigma parameters are ignored by the named profiles
    p = make(noise_profile="paper", fault_mode="none", **zeros)
    start(p)
    out_p, _ = advance(p, 20)
    assert np.all(np.abs(out_p[-1, 6:12] - x[6:12]) > 0.0)


def test_euler_gyro_model():
    s = make(gyro_model="euler", noise_profile="custom", sigma_gyro_rad_s=0.0, fault_mode="none")
    start(s)
    out, _ = advance(s, 5)
    np.testing.assert_allclose(out[-1, 3:6], state(5)[3:6], atol=1e-15)


@pytest.mark.parametrize("profile, rate, period", [("paper", 0.0, 1), ("mems", 0.0, 10),
                                                   ("mems", 5.0, 20), ("paper", 10.0, 10)])
def test_gps_rate_and_flag(profile, rate, period):
    s = make(noise_profile=profile, gps_rate_hz=rate)
    start(s)
    out, new = advance(s, 60)
    steps = np.arange(1, 61)
    np.testing.assert_array_equal(new, steps % period == 0)
    held = out[:, 6:12]
    for i in range(60):
        if not new[i] and i > 0:
            assert np.array_equal(held[i], held[i - 1])


def test_default_fault_zero_gyro_from_30s():
    s = make()
    start(s)
    out, _ = advance(s, 3010)
    gyro = out[:, 3:6]             # row i is step i+1
    assert np.all(gyro[:2999] != 0.0)
    assert np.all(gyro[2999:] == 0.0)
    assert np.all(out[2999:, 0:3] != 0.0)   # magnetometer still alive


def test_fault_time_is_simulation_time():
    s = make(fault_time_s=10.5, fault_sensor="mag", fault_axes="y")
    s.setup_experiment(start_time=10.0)
    start(s)
    out, _ = advance(s, 80, t0=10.0)
    assert np.all(out[:49, 1] != 0.0)
    assert np.all(out[49:, 1] == 0.0)          # step 50 = t 10.5 s
    assert np.all(out[:, [0, 2]] != 0.0)


def test_seed_changes_noise_and_same_seed_repeats():
    runs = []
    for seed in (3, 3, 4):
        s = make(seed=seed)
        start(s)
        runs.append(advance(s, 50)[0])
    assert np.array_equal(runs[0], runs[1])
    assert np.mean(runs[0] == runs[2]) < 0.05


@pytest.mark.parametrize("param, value", [
    ("noise_profile", "noisy"), ("gyro_model", "rates"), ("fault_mode", "explode"),
    ("fault_sensor", "baro"), ("fault_axes", "w"), ("fault_axes", ""), ("fault_time_s", -1.0),
    ("fault_probability", 2.0), ("gps_rate_hz", 30.0), ("gps_rate_hz", -5.0), ("seed", -1),
    ("step_size_s", 0.0), ("sigma_gyro_rad_s", -1.0),
])
def test_bad_parameters_raise_slave_error(param, value):
    s = make(**{param: value})
    if param.startswith("sigma"):
        s.noise_profile = "custom"
    with pytest.raises(SlaveError, match=param):
        start(s)


def test_step_size_must_match_and_nonfinite_input_discards():
    s = make()
    start(s)
    with pytest.raises(SlaveError, match="step_size_s"):
        s.do_step(0.0, 0.02)
    s2 = make()
    start(s2)
    s2.phi = float("nan")
    assert s2.do_step(0.0, H) is False
    set_inputs(s2, state(1))
    assert s2.do_step(0.0, H) is True      # the discarded step did not advance anything
    ref = make()
    start(ref)
    set_inputs(ref, state(1))
    ref.do_step(0.0, H)
    assert np.array_equal(outputs(s2), outputs(ref))


def test_fmu_state_round_trip_reproduces_outputs():
    params = dict(seed=8, noise_profile="mems", fault_mode="stuck", fault_sensor="gyro",
                  fault_axes="xz", fault_time_s=0.4)
    s = make(**params)
    start(s)
    advance(s, 73)
    blob = Sensors._fmu_state_to_bytes(s._get_fmu_state())
    tail, tail_new = advance(s, 100, k0=73)

    other = make(seed=99)                     # parameters come back with the state
    other._set_fmu_state(Sensors._fmu_state_from_bytes(blob))
    tail2, tail2_new = advance(other, 100, k0=73)
    assert np.array_equal(tail, tail2)
    assert np.array_equal(tail_new, tail2_new)
    # the stuck axes really are held
    assert np.all(tail[:, 3] == tail[0, 3]) and np.all(tail[:, 5] == tail[0, 5])


def test_internal_state_rewind_on_same_instance():
    s = make(seed=2, noise_profile="mems", fault_mode="intermittent", fault_probability=0.3,
             fault_time_s=0.0)
    start(s)
    advance(s, 40)
    snap = s.get_internal_state()
    a, _ = advance(s, 30, k0=40)
    s.set_internal_state(snap)
    s._n_steps = 40                          # the base's counter is restored with the FMU state
    b, _ = advance(s, 30, k0=40)
    assert np.array_equal(a, b)

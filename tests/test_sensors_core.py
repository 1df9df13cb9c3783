"""Tests of the sensor models, noise profiles, fault injection and SensorSuite core."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plant_fmu.dynamics import euler_rates_to_body_rates, rotation_body_to_earth
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FAULT_MODES, FaultSpec, parse_faults
from sensors_fmu.models import (MAG_FIELD_EARTH_UT, MEMS_PROFILE, PAPER_PROFILE, NoiseProfile,
                                gps_position, gps_steps_per_sample, gps_velocity, gyroscope,
                                gyroscope_floats, magnetometer, magnetometer_floats, noise_profile)

DT = 0.01
M_E = np.array([22.0, 0.0, -42.0])
SILENT = NoiseProfile(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0)


def random_states(n: int, seed: int = 0) -> np.ndarray:
    """n random states (12,) with |phi|, |theta| < 1.4 rad."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-3.0, 3.0, size=(n, 12))
    x[:, 0:2] = rng.uniform(-1.4, 1.4, size=(n, 2))
    x[:, 2] = rng.uniform(-math.pi, math.pi, size=n)
    return x


def helix_state(k: int) -> np.ndarray:
    """A smooth, time-varying true state at step k (non-zero rates)."""
    t = k * DT
    return np.array([0.1 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.3 * t,
                     0.1 * math.cos(t), -0.056 * math.sin(0.7 * t), 0.3,
                     math.cos(0.5 * t), math.sin(0.5 * t), t,
                     -0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t), 1.0])


def run(suite: SensorSuite, n: int, start: int = 0, state=helix_state):
    """Run n steps; return dict of (n, 3) arrays and the gps_new flags."""
    out = {k: np.empty((n, 3)) for k in ("mag", "gyro", "gps_pos", "gps_vel")}
    new = np.empty(n, dtype=bool)
    for i in range(n):
        suite.measure(state(start + i), start + i)
        out["mag"][i] = suite.mag
        out["gyro"][i] = suite.gyro
        out["gps_pos"][i] = suite.gps_pos
        out["gps_vel"][i] = suite.gps_vel
        new[i] = suite.gps_new
    out["new"] = new
    return out


def truth(n: int, start: int = 0, state=helix_state, gyro_model="body"):
    mag = np.array([magnetometer(*state(k)[0:3]) for k in range(start, start + n)])
    gyro = np.array([gyroscope(*state(k)[[0, 1, 3, 4, 5]], model=gyro_model) for k in range(start, start + n)])
    pos = np.array([state(k)[6:9] for k in range(start, start + n)])
    vel = np.array([state(k)[9:12] for k in range(start, start + n)])
    return {"mag": mag, "gyro": gyro, "gps_pos": pos, "gps_vel": vel}


# =============================================================== measurement models
def test_mag_field_constant():
    np.testing.assert_array_equal(MAG_FIELD_EARTH_UT, M_E)


def test_magnetometer_is_RT_mE_with_field_norm():
    for x in random_states(300):
        phi, theta, psi = x[0:3]
        R = rotation_body_to_earth(phi, theta, psi)
        m_b = magnetometer(phi, theta, psi)
        np.testing.assert_allclose(m_b, R.T @ M_E, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(magnetometer_floats(phi, theta, psi, *M_E)), m_b,
                                   rtol=0, atol=1e-12)
        assert abs(np.linalg.norm(m_b) - np.linalg.norm(M_E)) < 1e-12
        # rotating the measurement back gives the earth field
        np.testing.assert_allclose(R @ m_b, M_E, atol=1e-12)


def test_magnetometer_general_field():
    """A field with all three components (m_E has m_y = 0, which hides column errors)."""
    fields = np.random.default_rng(3).normal(0.0, 30.0, size=(300, 3))
    for x, m in zip(random_states(300, seed=4), fields):
        R = rotation_body_to_earth(*x[0:3])
        np.testing.assert_allclose(magnetometer(*x[0:3], m_earth_uT=m), R.T @ m, atol=1e-12)
        np.testing.assert_allclose(np.array(magnetometer_floats(*x[0:3], *m)), R.T @ m, atol=1e-12)
    s = SensorSuite(SILENT, mag_field_earth_uT=fields[0])
    x = random_states(1, seed=5)[0]
    s.measure(x, 0)
    np.testing.assert_allclose(s.mag, rotation_body_to_earth(*x[0:3]).T @ fields[0], atol=1e-12)


def test_magnetometer_known_attitudes():
    np.testing.assert_allclose(magnetometer(0.0, 0.0, 0.0), M_E, atol=1e-14)
    # yaw +90 deg: body x points along earth y, body y along earth -x
    np.testing.assert_allclose(magnetometer(0.0, 0.0, math.pi / 2), [0.0, -22.0, -42.0], atol=1e-12)
    # roll +90 deg: body y along earth z (up), body z along earth -y
    np.testing.assert_allclose(magnetometer(math.pi / 2, 0.0, 0.0), [22.0, -42.0, 0.0], atol=1e-12)
    # pitch +90 deg: body x along earth -z, body z along earth x
    np.testing.assert_allclose(magnetometer(0.0, math.pi / 2, 0.0), [42.0, 0.0, 22.0], atol=1e-12)


def test_body_rate_gyro_equals_W_eta_dot():
    for x in random_states(300, seed=1):
        phi, theta = x[0], x[1]
        eta_dot = x[3:6]
        expected = euler_rates_to_body_rates(phi, theta) @ eta_dot
        np.testing.assert_allclose(gyroscope(phi, theta, *eta_dot), expected, atol=1e-12)
        np.testing.assert_allclose(np.array(gyroscope_floats(phi, theta, *eta_dot)), expected, atol=1e-12)
        np.testing.assert_array_equal(gyroscope(phi, theta, *eta_dot, model="euler"), eta_dot)
        assert gyroscope_floats(phi, theta, *eta_dot, body=False) == tuple(eta_dot)


def test_body_rates_are_the_angular_velocity_of_R():
    """Independent check: skew(omega_B) = R^T dR/dt (central differences)."""
    h = 1e-6
    for x in random_states(50, seed=2):
        eta, eta_dot = x[0:3], x[3:6]
        r_p = rotation_body_to_earth(*(eta + h * eta_dot))
        r_m = rotation_body_to_earth(*(eta - h * eta_dot))
        omega_skew = rotation_body_to_earth(*eta).T @ ((r_p - r_m) / (2 * h))
        omega = np.array([omega_skew[2, 1], omega_skew[0, 2], omega_skew[1, 0]])
        np.testing.assert_allclose(gyroscope(eta[0], eta[1], *eta_dot), omega, atol=1e-6)


def test_gps_models_pick_position_and_velocity():
    x = np.arange(12.0)
    np.testing.assert_array_equal(gps_position(x), [6.0, 7.0, 8.0])
    np.testing.assert_array_equal(gps_velocity(x), [9.0, 10.0, 11.0])


def test_noiseless_suite_reproduces_models_exactly():
    for model in ("body", "euler"):
        s = SensorSuite(SILENT, gyro_model=model, seed=5)
        out = run(s, 200)
        ref = truth(200, gyro_model=model)
        for key in ("mag", "gyro", "gps_pos", "gps_vel"):
            np.testing.assert_allclose(out[key], ref[key], rtol=0, atol=1e-12)
    # the two gyro models differ on a tilted, yawing trajectory
    assert not np.allclose(truth(50, gyro_model="body")["gyro"], truth(50, gyro_model="euler")["gyro"])


# =============================================================== noise profiles
def test_noise_profile_values():
    p = noise_profile("paper")
    assert p is PAPER_PROFILE
    assert p.sigma_mag_uT ** 2 == pytest.approx(0.3)
    assert p.sigma_gyro_rad_s ** 2 == pytest.approx(0.05)
    assert p.sigma_gps_pos_xy_m ** 2 == pytest.approx(0.1)
    assert p.sigma_gps_pos_z_m ** 2 == pytest.approx(0.1)
    assert p.sigma_gps_vel_m_s ** 2 == pytest.approx(0.1)
    assert p.gps_rate_hz == 100.0 and p.gps_pos_tau_s == 0.0
    m = noise_profile("mems")
    assert m is MEMS_PROFILE
    assert m.sigma_gyro_rad_s == pytest.approx(math.radians(0.05))
    assert m.sigma_mag_uT == pytest.approx(0.005 * np.linalg.norm(M_E))
    assert (m.sigma_gps_pos_xy_m, m.sigma_gps_pos_z_m, m.sigma_gps_vel_m_s) == (2.0, 3.0, 0.1)
    assert m.gps_pos_tau_s > 0.0 and m.gps_rate_hz == 10.0
    with pytest.raises(ValueError, match="noise_profile"):
        noise_profile("tactical")
    with pytest.raises(Exception):
        p.sigma_mag_uT = 1.0  # frozen


@pytest.mark.parametrize("name", ["paper", "mems"])
def test_white_noise_std_matches_profile(name):
    prof = noise_profile(name)
    n = 20000
    s = SensorSuite(name, gps_rate_hz=100.0, seed=11)
    out = run(s, n, state=lambda k: helix_state(0))
    ref = truth(1, state=lambda k: helix_state(0))
    expected = {"mag": prof.sigma_mag_uT, "gyro": prof.sigma_gyro_rad_s, "gps_vel": prof.sigma_gps_vel_m_s}
    for key, sigma in expected.items():
        err = out[key] - ref[key][0]
        np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.05)
        assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / math.sqrt(n))
        # axes are independent
        c = np.corrcoef(err.T)
        assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 0.05)
    if name == "paper":
        err = out["gps_pos"] - ref["gps_pos"][0]
        np.testing.assert_allclose(err.std(axis=0), prof.sigma_gps_pos_xy_m, rtol=0.05)
        # white: no correlation between successive samples
        assert abs(np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]) < 0.05


def test_gauss_markov_gps_position_std_and_correlation():
    tau = 0.05
    prof = NoiseProfile(0.0, 0.0, 2.0, 3.0, 0.0, gps_pos_tau_s=tau, gps_rate_hz=100.0)
    n = 20000
    s = SensorSuite(prof, seed=12)
    out = run(s, n, state=lambda k: np.zeros(12))
    err = out["gps_pos"]
    np.testing.assert_allclose(err.std(axis=0), [2.0, 2.0, 3.0], rtol=0.05)
    a = math.exp(-DT / tau)
    for i in range(3):
        rho = np.corrcoef(err[1:, i], err[:-1, i])[0, 1]
        assert abs(rho - a) < 0.02


def test_mems_gps_position_error_is_correlated_at_10hz():
    s = SensorSuite("mems", seed=13)
    out = run(s, 3000, state=lambda k: np.zeros(12))
    samples = out["gps_pos"][out["new"]]
    assert len(samples) == 300
    steps = np.diff(samples[:, 0])
    # a 60 s Gauss-Markov process moves ~2 m * sqrt(2 * 0.1 / 60) per 0.1 s sample
    assert np.std(steps) < 0.3 * 2.0
    assert np.std(steps) > 0.0


# =============================================================== GPS rate and hold
@pytest.mark.parametrize("rate, n_steps", [(100.0, 1), (10.0, 10), (5.0, 20), (20.0, 5)])
def test_gps_rate_new_flag_and_hold(rate, n_steps):
    assert gps_steps_per_sample(rate, DT) == n_steps
    s = SensorSuite("paper", gps_rate_hz=rate, seed=3)
    out = run(s, 200)
    k = np.arange(200)
    np.testing.assert_array_equal(out["new"], k % n_steps == 0)
    last = k - k % n_steps
    for key in ("gps_pos", "gps_vel"):
        np.testing.assert_array_equal(out[key], out[key][last])
        # new samples differ from the held ones (noise and motion)
        samples = out[key][out["new"]]
        assert np.all(np.any(np.diff(samples, axis=0) != 0.0, axis=1))
    # held GPS sample is the measurement taken at the sample step
    ref = truth(200)
    err = out["gps_pos"][out["new"]] - ref["gps_pos"][out["new"]]
    assert np.all(np.abs(err) < 6 * PAPER_PROFILE.sigma_gps_pos_xy_m)


@pytest.mark.parametrize("rate", [30.0, 7.0, 150.0, 0.0, -1.0, float("nan")])
def test_bad_gps_rate_rejected(rate):
    with pytest.raises(ValueError, match="gps_rate_hz"):
        SensorSuite("paper", gps_rate_hz=rate)


def test_gps_rate_default_comes_from_profile():
    assert SensorSuite("paper").gps_steps == 1
    assert SensorSuite("mems").gps_steps == 10
    assert SensorSuite("mems", gps_rate_hz=5.0).gps_steps == 20


# =============================================================== determinism
def test_same_seed_bit_identical_and_different_seed_differs():
    faults = [FaultSpec("mag", "garbage", "xy", 0.3, 5.0), FaultSpec("gyro", "intermittent", "z", 0.2)]
    a = run(SensorSuite("mems", seed=42, faults=faults), 700)
    b = run(SensorSuite("mems", seed=42, faults=faults), 700)
    c = run(SensorSuite("mems", seed=43, faults=faults), 700)
    for key in ("mag", "gyro", "gps_pos", "gps_vel"):
        assert np.array_equal(a[key], b[key])
        assert np.mean(a[key] == c[key]) < 0.05, key
    np.testing.assert_array_equal(a["new"], b["new"])


def test_noise_stream_independent_of_faults_and_gps_rate():
    base = run(SensorSuite("paper", seed=7), 300)
    faulty = run(SensorSuite("paper", seed=7, gps_rate_hz=10.0,
                             faults=[FaultSpec("gyro", "garbage", "xyz", 0.0, 3.0),
                                     FaultSpec("gps_vel", "intermittent", "xyz", 0.0, 1.0, 0.5)]), 300)
    np.testing.assert_array_equal(base["mag"], faulty["mag"])
    # GPS position samples coincide on the common sample steps
    np.testing.assert_array_equal(base["gps_pos"][::10], faulty["gps_pos"][::10])


def test_measure_requires_consecutive_steps():
    s = SensorSuite("paper")
    with pytest.raises(ValueError, match="step_index"):
        s.measure(np.zeros(12), 1)
    s.measure(np.zeros(12), 0)
    with pytest.raises(ValueError, match="step_index"):
        s.measure(np.zeros(12), 0)
    with pytest.raises(ValueError, match="x_true"):
        s.measure(np.zeros(11), 1)


def test_outputs_are_read_only_and_getters_do_not_advance():
    a = SensorSuite("mems", seed=9, faults=[FaultSpec("gyro", "stuck", t_fault_s=0.5)])
    b = SensorSuite("mems", seed=9, faults=[FaultSpec("gyro", "stuck", t_fault_s=0.5)])
    with pytest.raises(ValueError):
        a.mag[0] = 1.0
    for k in range(120):
        a.measure(helix_state(k), k)
        b.measure(helix_state(k), k)
        for _ in range(3):   # repeated reads on one suite only
            a.get_state(), a.mag.copy(), a.gps_pos.copy(), a.gps_new, a.outputs.sum()
        assert np.array_equal(a.outputs, b.outputs)


# =============================================================== faults
T_F = 0.5
K_F = 50   # onset step of T_F at dt = 0.01


def faulty_and_healthy(spec: FaultSpec, n: int = 200, noise="paper", seed=21, **kw):
    f = run(SensorSuite(noise, seed=seed, faults=[spec], **kw), n)
    h = run(SensorSuite(noise, seed=seed, **kw), n)
    return f, h


def assert_untouched(f, h, except_sensor):
    for key in ("mag", "gyro", "gps_pos", "gps_vel"):
        if key != except_sensor:
            assert np.array_equal(f[key], h[key]), key


@pytest.mark.parametrize("sensor", ["gyro", "mag", "gps_pos", "gps_vel"])
def test_zero_fault_exact_zero_after_onset(sensor):
    f, h = faulty_and_healthy(FaultSpec(sensor, "zero", "xyz", T_F))
    assert np.array_equal(f[sensor][:K_F], h[sensor][:K_F])
    assert np.all(f[sensor][:K_F] != 0.0)
    assert np.all(f[sensor][K_F:] == 0.0)
    assert_untouched(f, h, sensor)


def test_default_spec_is_total_gyro_failure_at_30s():
    spec = FaultSpec()
    assert (spec.sensor, spec.mode, spec.axes, spec.t_fault_s) == ("gyro", "zero", "xyz", 30.0)
    s = SensorSuite("paper", seed=1, faults=spec)
    out = run(s, 3010)
    assert np.all(out["gyro"][:3000] != 0.0)
    assert np.all(out["gyro"][3000:] == 0.0)


@pytest.mark.parametrize("axes", ["x", "y", "z", "yz", "xz", "zx", "xyz"])
def test_axis_subsets(axes):
    f, h = faulty_and_healthy(FaultSpec("gyro", "zero", axes, T_F))
    idx = ["xyz".index(c) for c in axes]
    rest = [i for i in range(3) if i not in idx]
    assert np.all(f["gyro"][K_F:, idx] == 0.0)
    assert np.array_equal(f["gyro"][:, rest], h["gyro"][:, rest])
    assert np.array_equal(f["gyro"][:K_F], h["gyro"][:K_F])


@pytest.mark.parametrize("sensor", ["gyro", "mag"])
def test_stuck_holds_last_healthy_value(sensor):
    f, h = faulty_and_healthy(FaultSpec(sensor, "stuck", "xz", T_F))
    assert np.array_equal(f[sensor][:K_F], h[sensor][:K_F])
    last = h[sensor][K_F - 1]
    assert np.array_equal(f[sensor][K_F:, [0, 2]], np.tile(last[[0, 2]], (200 - K_F, 1)))
    assert np.array_equal(f[sensor][:, 1], h[sensor][:, 1])
    assert np.all(np.diff(h[sensor][K_F:, 0]) != 0.0)   # healthy keeps moving


def test_stuck_from_start_holds_first_value():
    f, h = faulty_and_healthy(FaultSpec("mag", "stuck", "xyz", 0.0))
    assert np.array_equal(f["mag"], np.tile(h["mag"][0], (200, 1)))


def test_stuck_gps_holds_last_healthy_sample():
    # 10 Hz GPS, onset 0.55 s -> first faulty sample at step 60
    f, h = faulty_and_healthy(FaultSpec("gps_pos", "stuck", "xyz", 0.55), gps_rate_hz=10.0)
    assert np.array_equal(f["gps_pos"][:60], h["gps_pos"][:60])
    assert np.array_equal(f["gps_pos"][60:], np.tile(h["gps_pos"][59], (140, 1)))
    assert not np.array_equal(h["gps_pos"][60], h["gps_pos"][59])
    np.testing.assert_array_equal(f["new"], h["new"])


def test_gps_fault_acts_on_samples():
    f, h = faulty_and_healthy(FaultSpec("gps_vel", "zero", "xyz", 0.55), gps_rate_hz=10.0)
    assert np.array_equal(f["gps_vel"][:60], h["gps_vel"][:60])   # 55..59 still hold sample 50
    assert np.all(f["gps_vel"][60:] == 0.0)


def test_nan_fault():
    f, h = faulty_and_healthy(FaultSpec("mag", "nan", "y", T_F))
    assert np.all(np.isfinite(f["mag"][:K_F]))
    assert np.all(np.isnan(f["mag"][K_F:, 1]))
    assert np.array_equal(f["mag"][:, [0, 2]], h["mag"][:, [0, 2]])


def test_garbage_fault_uniform_in_range():
    n, a = 20000, 5.0
    f, h = faulty_and_healthy(FaultSpec("gyro", "garbage", "xyz", T_F, magnitude=a), n=n)
    g = f["gyro"][K_F:]
    assert np.all(np.abs(g) <= a)
    np.testing.assert_allclose(g.std(axis=0), a / math.sqrt(3.0), rtol=0.03)
    assert np.all(np.abs(g.mean(axis=0)) < 0.1)
    assert np.array_equal(f["gyro"][:K_F], h["gyro"][:K_F])


def test_bias_fault():
    f, h = faulty_and_healthy(FaultSpec("mag", "bias", "xy", T_F, magnitude=-3.5))
    d = f["mag"] - h["mag"]
    assert np.all(d[:K_F] == 0.0)
    np.testing.assert_allclose(d[K_F:, :2], -3.5, atol=1e-12)
    assert np.all(d[:, 2] == 0.0)


def test_drift_fault_slope():
    rate = 0.02   # rad/s per s
    t_f = 0.505   # off the step grid: onset at step 51
    f, h = faulty_and_healthy(FaultSpec("gyro", "drift", "z", t_f, magnitude=rate), n=400)
    d = (f["gyro"] - h["gyro"])[:, 2]
    assert np.all(d[:51] == 0.0)
    t = np.arange(400) * DT
    np.testing.assert_allclose(d[51:], rate * (t[51:] - t_f), atol=1e-12)
    slope = np.polyfit(t[51:], d[51:], 1)[0]
    assert slope == pytest.approx(rate, rel=1e-9)


def test_noise_fault_multiplies_std():
    n, factor = 20000, 3.0
    f, h = faulty_and_healthy(FaultSpec("gyro", "noise", "xyz", T_F, magnitude=factor), n=n,
                              noise=NoiseProfile(0.1, 0.02, 0.3, 0.3, 0.3))
    ref = truth(n)["gyro"]
    e_f, e_h = f["gyro"][K_F:] - ref[K_F:], h["gyro"][K_F:] - ref[K_F:]
    np.testing.assert_allclose(e_f.std(axis=0), factor * 0.02, rtol=0.05)
    np.testing.assert_allclose(e_h.std(axis=0), 0.02, rtol=0.05)
    np.testing.assert_allclose(e_f, factor * e_h, atol=1e-12)   # same draws, scaled
    assert np.array_equal(f["gyro"][:K_F], h["gyro"][:K_F])


def test_intermittent_dropout_rate():
    n, p = 20000, 0.2
    f, h = faulty_and_healthy(FaultSpec("gyro", "intermittent", "xy", T_F, probability=p), n=n)
    g = f["gyro"][K_F:]
    dropped = np.all(g[:, :2] == 0.0, axis=1)
    assert abs(dropped.mean() - p) < 0.015
    # dropouts hit both selected axes together; others pass unchanged
    assert np.array_equal(g[:, 0] == 0.0, g[:, 1] == 0.0)
    assert np.array_equal(g[~dropped], h["gyro"][K_F:][~dropped])
    assert np.array_equal(f["gyro"][:, 2], h["gyro"][:, 2])
    assert np.all(f["gyro"][:K_F] != 0.0)


def test_none_fault_changes_nothing():
    f, h = faulty_and_healthy(FaultSpec("gyro", "none", "xyz", 0.0))
    for key in ("mag", "gyro", "gps_pos", "gps_vel"):
        assert np.array_equal(f[key], h[key])


def test_several_faults_applied_in_order():
    specs = [FaultSpec("mag", "bias", "x", 0.2, magnitude=10.0),
             FaultSpec("mag", "stuck", "x", T_F),
             FaultSpec("gyro", "zero", "y", 0.3)]
    f = run(SensorSuite("paper", seed=21, faults=specs), 200)
    h = run(SensorSuite("paper", seed=21), 200)
    np.testing.assert_allclose(f["mag"][20:K_F, 0] - h["mag"][20:K_F, 0], 10.0, atol=1e-12)
    # stuck holds the biased value it saw last
    assert np.all(f["mag"][K_F:, 0] == h["mag"][K_F - 1, 0] + 10.0)
    assert np.all(f["gyro"][30:, 1] == 0.0)
    assert np.array_equal(f["gyro"][:, [0, 2]], h["gyro"][:, [0, 2]])


# =============================================================== state save/restore
def _config():
    return dict(noise="mems", gps_rate_hz=10.0,
                faults=[FaultSpec("gyro", "stuck", "xy", 1.0), FaultSpec("mag", "nan", "z", 1.5),
                        FaultSpec("mag", "stuck", "z", 1.7), FaultSpec("gyro", "intermittent", "z", 0.5, 0.0, 0.3),
                        FaultSpec("gps_vel", "garbage", "x", 0.2, 4.0)])


@pytest.mark.parametrize("k_snap", [0, 1, 95, 237, 400])
def test_get_set_state_reproduces_bit_for_bit(k_snap):
    ref = SensorSuite(seed=5, **_config())
    run(ref, k_snap)
    snap = json.loads(json.dumps(ref.get_state(), allow_nan=False))   # strict JSON round trip
    tail = run(ref, 300, start=k_snap)
    restored = SensorSuite(seed=999, **_config())   # other seed: the state must carry everything
    restored.set_state(snap)
    assert restored.next_step == k_snap
    tail2 = run(restored, 300, start=k_snap)
    for key in ("mag", "gyro", "gps_pos", "gps_vel", "new"):
        assert np.array_equal(tail[key], tail2[key], equal_nan=key != "new"), key


def test_set_state_restores_outputs_and_rewinds():
    s = SensorSuite(seed=5, **_config())
    run(s, 123)
    snap = s.get_state()
    out_at_snap = s.outputs.copy()
    a = run(s, 50, start=123)
    s.set_state(snap)
    assert np.array_equal(s.outputs, out_at_snap, equal_nan=True)
    b = run(s, 50, start=123)
    assert np.array_equal(a["gyro"], b["gyro"]) and np.array_equal(a["gps_vel"], b["gps_vel"])


def test_set_state_rejects_other_configuration():
    s = SensorSuite(seed=5, **_config())
    run(s, 10)
    snap = s.get_state()
    with pytest.raises(ValueError, match="gps_steps"):
        SensorSuite("mems", gps_rate_hz=5.0, seed=5, faults=_config()["faults"]).set_state(snap)
    with pytest.raises(ValueError, match="faults"):
        SensorSuite("mems", gps_rate_hz=10.0, seed=5).set_state(snap)
    with pytest.raises(ValueError, match="malformed"):
        SensorSuite(seed=5, **_config()).set_state({k: v for k, v in snap.items() if k != "rng"})


# =============================================================== validation
@pytest.mark.parametrize("kwargs, field", [
    (dict(sensor="baro"), "sensor"),
    (dict(mode="broken"), "mode"),
    (dict(axes=""), "axes"),
    (dict(axes="xw"), "axes"),
    (dict(axes="xx"), "axes"),
    (dict(axes="X"), "axes"),
    (dict(t_fault_s=-1.0), "t_fault_s"),
    (dict(t_fault_s=float("nan")), "t_fault_s"),
    (dict(magnitude=float("inf")), "magnitude"),
    (dict(mode="garbage", magnitude=-1.0), "magnitude"),
    (dict(mode="noise", magnitude=-2.0), "magnitude"),
    (dict(probability=1.5), "probability"),
    (dict(probability=-0.1), "probability"),
])
def test_bad_fault_spec_names_field(kwargs, field):
    with pytest.raises(ValueError, match=f"FaultSpec.{field}"):
        FaultSpec(**kwargs)


def test_fault_error_lists_allowed_values():
    with pytest.raises(ValueError) as exc:
        FaultSpec(mode="broken")
    for m in FAULT_MODES:
        assert m in str(exc.value)
    with pytest.raises(ValueError) as exc:
        FaultSpec(sensor="baro")
    assert "gps_vel" in str(exc.value)


def test_parse_faults():
    assert parse_faults(None) == ()
    spec = FaultSpec()
    assert parse_faults(spec) == (spec,)
    assert parse_faults([spec, spec]) == (spec, spec)
    with pytest.raises(ValueError, match="faults"):
        parse_faults(3)
    with pytest.raises(ValueError, match=r"faults\[1\]"):
        parse_faults([spec, "gyro"])


@pytest.mark.parametrize("kwargs, field", [
    (dict(gyro_model="rate"), "gyro_model"),
    (dict(seed=-1), "seed"),
    (dict(seed=1.5), "seed"),
    (dict(dt_s=0.0), "dt_s"),
    (dict(noise="none"), "noise_profile"),
    (dict(mag_field_earth_uT=[1.0, 2.0]), "mag_field_earth_uT"),
])
def test_bad_suite_parameters(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SensorSuite(**kwargs)


@pytest.mark.parametrize("field", ["sigma_mag_uT", "sigma_gyro_rad_s", "sigma_gps_pos_xy_m",
                                   "sigma_gps_pos_z_m", "sigma_gps_vel_m_s", "gps_pos_tau_s"])
def test_bad_noise_profile(field):
    values = dict(sigma_mag_uT=1.0, sigma_gyro_rad_s=1.0, sigma_gps_pos_xy_m=1.0,
                  sigma_gps_pos_z_m=1.0, sigma_gps_vel_m_s=1.0, gps_pos_tau_s=0.0)
    values[field] = -0.1
    with pytest.raises(ValueError, match=f"NoiseProfile.{field}"):
        NoiseProfile(**values)
    with pytest.raises(ValueError, match="NoiseProfile.gps_rate_hz"):
        NoiseProfile(1.0, 1.0, 1.0, 1.0, 1.0, 0.0, gps_rate_hz=0.0)

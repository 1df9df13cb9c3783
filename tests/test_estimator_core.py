"""Core tests of the FTCEKF estimator (estimator_fmu): Jacobians, the CEKF update,
convergence, the gyro fault detector, and state save/restore.

Flights: the truth is PlantCore driven by the project's SMC controller
(controller_fmu.smc) on the Table 3 helix, measured by the project's SensorSuite
with the "paper" noise profile (true noise variances = the filter's R).  Unless a
test says otherwise the controller is fed the *true* state, so the truth does not
depend on the estimator under test.
"""
from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from controller_fmu.reference import make_reference
from controller_fmu.smc import SMCController
from plant_fmu.dynamics import QuadrotorModel, rotation_body_to_earth, wrap_angle
from plant_fmu.plant import PlantCore
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FaultSpec
from sensors_fmu.models import magnetometer

from estimator_fmu.config import (Q_PRESETS, X0_PAPER, ConfigError, DetectorConfig, FilterTuning)
from estimator_fmu.detector import GyroFaultDetector, nis3, paper_likelihood
from estimator_fmu.ekf import CEKF
from estimator_fmu.ftcekf import FTCEKF
from estimator_fmu.measurement import (AXIS_NAMES, CEKF1_CHANNELS, CEKF2_CHANNELS, MeasurementStack,
                                       gyro_h, gyro_jacobian, magnetometer_h, magnetometer_jacobian,
                                       rotation_derivatives, screen_measurements, stacked_h,
                                       stacked_jacobian)

TS = 0.01
DEG = 180.0 / math.pi


# =============================================================================== helpers
def central_jacobian(fun, x, eps=1e-6):
    """Central-difference Jacobian of fun: R^n -> R^m at x, shape (m, n)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = eps
        cols.append((np.asarray(fun(x + e)) - np.asarray(fun(x - e))) / (2.0 * eps))
    return np.stack(cols, axis=-1)


def assert_jacobian_close(J, Jn, rtol=1e-6):
    """|J - Jn| <= rtol * max(1, |J|) entrywise (relative, with a unit floor)."""
    scale = np.maximum(1.0, np.abs(Jn))
    err = np.abs(J - Jn) / scale
    assert err.max() < rtol, f"max relative error {err.max():.3g} at {np.unravel_index(err.argmax(), err.shape)}"


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = np.concatenate([rng.uniform(-1.2, 1.2, 2), rng.uniform(-math.pi, math.pi, 1),
                            rng.uniform(-3.0, 3.0, 3), rng.uniform(-50.0, 50.0, 3),
                            rng.uniform(-10.0, 10.0, 3)])
        u = np.array([rng.uniform(1.0, 10.0), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                      rng.uniform(-0.01, 0.01)])
        out.append((x, u))
    return out


def attitude_error_deg(x_hat, x_true):
    e = (np.asarray(x_hat)[..., :3] - np.asarray(x_true)[..., :3]).copy()
    e[..., 2] = (e[..., 2] + math.pi) % (2.0 * math.pi) - math.pi
    return e * DEG


@functools.lru_cache(maxsize=None)
def fly(duration_s, faults=None, scenario="ftcekf", detector=DetectorConfig(), tuning=FilterTuning(),
        seed=1, feedback="truth", trajectory="helix"):
    """A flight in the co-simulation's order plant -> sensors -> estimator -> controller.

    Returns per-step logs, index k = time t_k = k TS: truth x, readings z (12,) and
    gps_new at t_k, the command u_in held over [t_{k-1}, t_k] (the estimator's input
    at step k; unused at k = 0), and the estimator's outputs after its step k (at
    k = 0 its initial X0, before any step).
    """
    plant = PlantCore()
    ctl = SMCController(reference=make_reference(trajectory))
    sens = SensorSuite("paper", faults=faults, seed=seed)
    est = FTCEKF(tuning, detector, scenario)
    n = int(round(duration_s / TS))
    log = {k: [] for k in ("x", "x_hat", "x2", "stat", "mode", "flag", "z", "gps_new", "u_in", "sigma")}
    u = None
    for k in range(n):
        if k > 0:
            assert plant.step(u, TS).value == "", f"plant stopped at t = {k * TS}"
        x = plant.x
        sens.measure(x, k)
        if k > 0:
            est.step(sens.mag, sens.gyro, sens.gps_pos, sens.gps_vel, sens.gps_new, u, TS)
        log["x"].append(x)
        log["z"].append(sens.outputs.copy())
        log["gps_new"].append(bool(sens.gps_new))
        log["u_in"].append(np.zeros(4) if u is None else np.array(u))
        log["x_hat"].append(est.x_hat.copy())
        log["x2"].append(None if est.cekf2 is None else est.cekf2.x.copy())
        log["sigma"].append(est.sigma)
        log["stat"].append(est.statistic)
        log["mode"].append(est.active_mode)
        log["flag"].append(est.fault_flag)
        u, _ = ctl.step(x if feedback == "truth" else est.x_hat, k * TS)
    out = {k: (np.array(v) if k != "x2" or v[0] is not None else None) for k, v in log.items()}
    out["est"] = est
    return out


# =============================================================================== config
class TestConfig:
    def test_table5_presets_and_defaults(self):
        t = FilterTuning()
        assert (t.Q1, t.Q2, t.Q3, t.Q4) == Q_PRESETS["not_optimized"] == (7.61e-11, 6.72e-7, 2.44e-8, 2.70e-10)
        o = FilterTuning.preset("optimized")
        assert (o.Q1, o.Q2, o.Q3, o.Q4) == (9.39e-7, 1.00e-7, 2.78e-6, 8.36e-5)
        assert (t.R1, t.R2, t.R3, t.R4) == (0.3, 0.05, 0.1, 0.1)
        assert t.P0 == 0.1
        assert t.X0 == X0_PAPER and t.X0[2] == -math.pi / 3 and sum(abs(v) for v in t.X0) == math.pi / 3
        np.testing.assert_array_equal(o.q_diag(), np.repeat([9.39e-7, 1.00e-7, 2.78e-6, 8.36e-5], 3))

    @pytest.mark.parametrize("kwargs, field", [
        (dict(R2=-0.05), "R2"), (dict(R1=0.0), "R1"), (dict(Q3=-1e-9), "Q3"), (dict(P0=float("nan")), "P0"),
        (dict(Q1=float("inf")), "Q1"), (dict(X0=(0.0,) * 11), "X0"), (dict(X0=(0.0, 2.0) + (0.0,) * 10), "X0[1]"),
        (dict(gyro_model="strapdown"), "gyro_model"),
    ])
    def test_filter_tuning_rejects(self, kwargs, field):
        with pytest.raises(ConfigError) as ei:
            FilterTuning(**kwargs)
        assert ei.value.field == field and str(ei.value).startswith(field + ":")
        assert isinstance(ei.value, ValueError)

    def test_unknown_preset(self):
        with pytest.raises(ValueError, match="q_preset"):
            FilterTuning.preset("gwo")

    @pytest.mark.parametrize("kwargs, field", [
        (dict(mode="bayes"), "mode"), (dict(window=0), "window"), (dict(pfa_upper=0.7), "pfa_upper"),
        (dict(pfa_lower=-0.1), "pfa_lower"), (dict(stuck_count=1), "stuck_count"),
        (dict(persistence=0), "persistence"), (dict(arming_delay_s=-1.0), "arming_delay_s"),
        (dict(rho=0.0), "rho"), (dict(mu=-3.0), "mu"), (dict(paper_w_source="truth"), "paper_w_source"),
        (dict(window=2.5), "window"),
    ])
    def test_detector_config_rejects(self, kwargs, field):
        with pytest.raises(ConfigError) as ei:
            DetectorConfig(**kwargs)
        assert ei.value.field == field

    def test_scenario_rejected(self):
        with pytest.raises(ConfigError, match="scenario"):
            FTCEKF(scenario="cekf3")


# =============================================================================== Jacobians
class TestJacobians:
    @pytest.mark.parametrize("x, u", random_states(6, seed=11))
    def test_process_jacobian(self, x, u):
        model = QuadrotorModel()
        J = model.jacobian(x, u, out=np.full((12, 12), 7.0))    # out= must be fully rewritten
        assert_jacobian_close(J, central_jacobian(lambda v: model.f(v, u), x))

    def test_phi_is_first_order_rk4_transition(self):
        # eq. (38): Phi = I + Ts df/dX approximates d(RK4 step)/dX to O(Ts^2)
        model = QuadrotorModel()
        x, u = random_states(1, seed=5)[0]
        errs = []
        for ts in (0.02, 0.01, 0.005):
            phi = np.eye(12) + ts * model.jacobian(x, u)
            fd = central_jacobian(lambda v: model.rk4(v, u, ts, 1), x)
            errs.append(np.abs(phi - fd).max())
        assert errs[2] < errs[1] < errs[0]
        assert 3.0 < errs[0] / errs[1] < 5.0 and 3.0 < errs[1] / errs[2] < 5.0   # quadratic

    def test_rotation_derivatives(self):
        for x, _ in random_states(5, seed=3):
            dR = rotation_derivatives(*x[:3])
            for j in range(3):
                num = central_jacobian(lambda a: rotation_body_to_earth(*a).ravel(), x[:3])[:, j].reshape(3, 3)
                assert_jacobian_close(dR[j], num)

    @pytest.mark.parametrize("x, u", random_states(6, seed=21))
    def test_magnetometer_jacobian(self, x, u):
        H = magnetometer_jacobian(x)
        assert_jacobian_close(H, central_jacobian(magnetometer_h, x))
        np.testing.assert_allclose(magnetometer_h(x), magnetometer(*x[:3]), rtol=0, atol=1e-12)
        assert np.all(H[:, 3:] == 0.0)

    @pytest.mark.parametrize("model", ["body", "euler"])
    @pytest.mark.parametrize("x, u", random_states(5, seed=31))
    def test_gyro_jacobian(self, x, u, model):
        H = gyro_jacobian(x, model)
        assert_jacobian_close(H, central_jacobian(lambda v: gyro_h(v, model), x))
        if model == "euler":
            np.testing.assert_array_equal(H[:, 3:6], np.eye(3))
            assert np.all(H[:, :3] == 0.0)
        else:
            assert np.any(H[:, :2] != 0.0)   # body rates depend on phi, theta

    @pytest.mark.parametrize("channels", [CEKF1_CHANNELS, CEKF2_CHANNELS])
    @pytest.mark.parametrize("model", ["body", "euler"])
    def test_stacked_jacobian_and_hot_path(self, channels, model):
        stack = MeasurementStack(channels, None, model)
        assert stack.n_rows == 3 * len(channels)
        h = np.zeros(stack.n_rows)
        H = stack.new_jacobian()
        for x, _ in random_states(5, seed=41):
            Href = stacked_jacobian(x, channels, model)
            assert_jacobian_close(Href, central_jacobian(lambda v: stacked_h(v, channels, model), x))
            stack.evaluate(x, h, H)
            np.testing.assert_allclose(h, stacked_h(x, channels, model), rtol=0, atol=1e-12)
            np.testing.assert_allclose(H, Href, rtol=0, atol=1e-12)

    def test_stacking_order_and_r(self):
        s1 = MeasurementStack(CEKF1_CHANNELS, {"mag": 0.3, "gyro": 0.05, "gps_pos": 0.1, "gps_vel": 0.2})
        s2 = MeasurementStack(CEKF2_CHANNELS, {"mag": 0.3, "gps_pos": 0.1, "gps_vel": 0.2})
        # eq. (40): R_k1 = diag(R1, R2, R3, R4); eq. (43): R_k2 = diag(R1, R3, R4)
        np.testing.assert_array_equal(s1.r_diag, np.repeat([0.3, 0.05, 0.1, 0.2], 3))
        np.testing.assert_array_equal(s2.r_diag, np.repeat([0.3, 0.1, 0.2], 3))
        np.testing.assert_array_equal(s1.full_index, np.arange(12))
        np.testing.assert_array_equal(s2.full_index, [0, 1, 2, 6, 7, 8, 9, 10, 11])


# =============================================================================== screening
class TestScreening:
    def test_nonfinite_axes_skipped_and_reported(self):
        z, valid = np.full(12, 9.0), np.full(12, 9.0)
        skipped = screen_measurements([1.0, float("nan"), 3.0], [0.1, 0.2, float("inf")],
                                      [1.0, 2.0, 3.0], [float("-inf"), 0.0, 0.0], True, z, valid)
        assert [AXIS_NAMES[i] for i, s in enumerate(skipped) if s] == ["mag_y", "gyro_z", "gps_vx"]
        np.testing.assert_array_equal(valid, [1, 0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1])
        assert np.all(np.isfinite(z)) and z[1] == z[5] == z[9] == 0.0 and z[0] == 1.0 and z[8] == 3.0

    def test_gps_rows_only_on_new_sample(self):
        z, valid = np.zeros(12), np.zeros(12)
        nan3 = [float("nan")] * 3
        skipped = screen_measurements([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], nan3, [4.0, 5.0, 6.0], False, z, valid)
        assert not any(skipped)   # held / stale GPS values are not "skipped"
        np.testing.assert_array_equal(valid, [1] * 6 + [0] * 6)
        assert np.all(z[6:] == 0.0)


# =============================================================================== CEKF
def _make_cekf(channels=CEKF1_CHANNELS, x0=X0_PAPER, p0=0.1, r=None):
    t = FilterTuning()
    return CEKF(QuadrotorModel(), MeasurementStack(channels, r or t.r_by_channel()), t.q_diag(), x0, p0)


def _textbook_update(x, P, z, valid, stack, rows):
    """EKF update on the used rows only, with an explicit inverse (reference)."""
    h = stacked_h(x, stack.channels)[rows]
    H = stacked_jacobian(x, stack.channels)[rows]
    R = np.diag(stack.r_diag[rows])
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    xn = x + K @ (z[stack.full_index][rows] - h)
    xn[2] = wrap_angle(xn[2])
    A = np.eye(12) - K @ H
    return xn, A @ P @ A.T + K @ R @ K.T


class TestCEKF:
    def test_predict_is_plant_rk4_and_eq37(self):
        f = _make_cekf()
        rng = np.random.default_rng(2)
        x0 = np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.05, 1.0, 2.0, 3.0, 0.5, -0.5, 0.1])
        A = rng.normal(size=(12, 12))
        P0 = A @ A.T * 0.01 + np.eye(12) * 1e-3
        f.x[:] = x0
        f.P[:] = P0
        u = (4.9, 0.01, -0.02, 0.001)
        f.predict(u, TS)
        m = QuadrotorModel()
        expected = m.rk4(x0, np.array(u), TS, 1)
        np.testing.assert_array_equal(f.x, expected)          # eq. (36): the plant's own RK4 step
        phi = np.eye(12) + TS * m.jacobian(x0, u)              # eq. (38), at X_hat
        np.testing.assert_allclose(f.P, phi @ P0 @ phi.T + np.diag(FilterTuning().q_diag()), rtol=1e-13,
                                   atol=1e-16)

    def test_predict_wraps_psi(self):
        f = _make_cekf(x0=(0.0, 0.0, math.pi - 1e-3, 0.0, 0.0, 0.5) + (0.0,) * 6)
        f.predict((4.7628, 0.0, 0.0, 0.0), TS)
        assert -math.pi <= f.x[2] < -math.pi + 0.01

    @pytest.mark.parametrize("gps_new, nan_axes", [(True, ()), (False, ()), (True, (1, 4, 10)), (False, (3, 4, 5))])
    def test_update_equals_textbook_on_used_rows(self, gps_new, nan_axes):
        for channels in (CEKF1_CHANNELS, CEKF2_CHANNELS):
            f = _make_cekf(channels, x0=(0.05, -0.03, 0.4, 0.1, 0.0, -0.1, 1.0, 2.0, 3.0, 0.0, 0.1, 0.2))
            rng = np.random.default_rng(7)
            vals = rng.normal(size=12)
            vals[:3] = magnetometer(0.0, 0.0, 0.5) + rng.normal(size=3)
            for i in nan_axes:
                vals[i] = float("nan")
            z, valid = np.zeros(12), np.zeros(12)
            screen_measurements(vals[0:3], vals[3:6], vals[6:9], vals[9:12], gps_new, z, valid)
            rows = valid[f.stack.full_index] > 0.5
            x_ref, P_ref = _textbook_update(f.x.copy(), f.P.copy(), z, valid, f.stack, rows)
            f.linearize(z, valid)
            assert f.update()
            np.testing.assert_allclose(f.x, x_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(f.P, P_ref, rtol=0, atol=1e-12)

    @pytest.mark.parametrize("r_scale", [1.0, 1e-6])
    def test_joseph_keeps_P_symmetric_positive_definite(self, r_scale):
        # flight data, random skipped axes, GPS every 3rd step; r_scale = 1e-6 makes
        # the measurements 1e6 times tighter than the prior (cond(P) ~ 1e9)
        r = fly(20.0)
        f = _make_cekf(r={k: v * r_scale for k, v in FilterTuning().r_by_channel().items()})
        rng = np.random.default_rng(3)
        z, valid = np.zeros(12), np.zeros(12)
        min_eig = []
        for k in range(1, len(r["u_in"])):
            f.predict(r["u_in"][k], TS)
            vals = r["z"][k].copy()
            vals[rng.integers(0, 12, 2)] = float("nan")
            screen_measurements(vals[0:3], vals[3:6], vals[6:9], vals[9:12], k % 3 == 0, z, valid)
            f.linearize(z, valid)
            assert f.update()
            assert np.array_equal(f.P, f.P.T), f"P not symmetric after update {k}"
            min_eig.append(np.linalg.eigvalsh(f.P).min())
        assert min(min_eig) > 0.0
        assert f.healthy

    def test_diverged_filter_freezes_instead_of_raising(self):
        f = _make_cekf()
        f.x[3] = 1e200      # absurd rate: RK4 overflows
        f.predict((4.7628, 0.0, 0.0, 0.0), TS)
        f.predict((4.7628, 0.0, 0.0, 0.0), TS)
        assert not f.healthy


# =============================================================================== filter behaviour
class TestFilterBehaviour:
    @pytest.mark.parametrize("feedback", ["truth", "estimate"])
    def test_converges_from_paper_x0_within_3s(self, feedback):
        r = fly(12.0, feedback=feedback)
        e = attitude_error_deg(r["x_hat"], r["x"])
        k = lambda t: int(round(t / TS))  # noqa: E731
        assert abs(e[0, 2] + 60.0) < 1e-9                       # X0: yaw estimate error -pi/3
        assert np.abs(e[k(1.0):, 2]).max() < 10.0               # gross yaw error gone within 1 s
        late = np.abs(e[k(3.0):])
        assert late[:, 0].max() < 3.0 and late[:, 1].max() < 3.0 and late[:, 2].max() < 5.0
        rmse = np.sqrt((e[k(5.0):] ** 2).mean(axis=0))
        assert np.all(rmse < 1.0), rmse
        # sigma consistent: the late errors are mostly within 3 sigma
        sig = r["sigma"][k(5.0):, :3] * DEG
        assert np.mean(np.abs(e[k(5.0):]) < 3.0 * sig) > 0.95

    def test_yaw_wrap_across_pi(self):
        # truth at psi = -3.1 rad, estimate starting at +3.1 rad: 0.083 rad apart across the wrap
        t = FilterTuning(X0=(0.0, 0.0, 3.1) + (0.0,) * 9)
        est = FTCEKF(t, scenario="cekf1")
        m = magnetometer(0.0, 0.0, -3.1)
        for _ in range(300):
            est.step(m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True, (4.7628, 0.0, 0.0, 0.0), TS)
            assert -math.pi <= est.x_hat[2] < math.pi
        assert abs(wrap_angle(est.x_hat[2] + 3.1)) < 0.01

    def test_cekf2_keeps_attitude_without_gyro(self):
        r = fly(60.0)
        e2 = attitude_error_deg(r["x2"], r["x"])
        k5 = int(5.0 / TS)
        assert np.abs(e2[k5:]).max() < 3.0
        assert np.all(np.sqrt((e2[k5:] ** 2).mean(axis=0)) < 1.0)
        # and it never sees the gyro: a garbage gyro from t = 0 leaves it bit-identical
        g = fly(60.0, faults=FaultSpec("gyro", "garbage", t_fault_s=0.0, magnitude=5.0))
        np.testing.assert_array_equal(g["x2"], r["x2"])

    def test_cekf1_alone_degrades_after_total_gyro_failure(self):
        # Scenario 1: CEKF1 keeps fusing the zero gyro; Scenario 2 hands over to CEKF2
        s1 = fly(45.0, faults=FaultSpec(), scenario="cekf1")
        s2 = fly(45.0, faults=FaultSpec(), scenario="ftcekf")
        k30 = int(30.0 / TS)
        np.testing.assert_array_equal(s1["x_hat"][:k30], s2["x_hat"][:k30])
        assert np.all(s1["mode"] == 1) and s1["flag"][-1]      # flagged, but no switch in Scenario 1
        r1 = np.sqrt((attitude_error_deg(s1["x_hat"], s1["x"])[k30:] ** 2).mean(axis=0))
        r2 = np.sqrt((attitude_error_deg(s2["x_hat"], s2["x"])[k30:] ** 2).mean(axis=0))
        assert r2[0] < r1[0] and r2[2] < r1[2]
        rate1 = np.abs(s1["x_hat"][k30:, 3:6] - s1["x"][k30:, 3:6]).mean()
        rate2 = np.abs(s2["x_hat"][k30:, 3:6] - s2["x"][k30:, 3:6]).mean()
        assert rate2 < rate1


# =============================================================================== detector
FAULTS = {
    "zero": FaultSpec("gyro", "zero", t_fault_s=30.0),
    "stuck": FaultSpec("gyro", "stuck", t_fault_s=30.0),
    "nan": FaultSpec("gyro", "nan", t_fault_s=30.0),
    "bias": FaultSpec("gyro", "bias", t_fault_s=30.0, magnitude=0.5),
    "garbage": FaultSpec("gyro", "garbage", t_fault_s=30.0, magnitude=1.0),
}


class TestNisDetector:
    @pytest.mark.parametrize("name", list(FAULTS))
    def test_detects_fault_and_switches(self, name):
        r = fly(31.0, faults=FAULTS[name])
        est = r["est"]
        assert est.fault_flag, name
        delay = est.detection_time_s - 30.0
        assert 0.0 <= delay < 0.5, (name, delay)
        k = int(round(est.detection_time_s / TS))
        assert np.all(r["mode"][:k] == 1) and np.all(r["mode"][k:] == 2)
        assert not np.any(r["flag"][:k]) and np.all(r["flag"][k:])     # latched
        np.testing.assert_array_equal(est.x_hat, est.cekf2.x)           # output handed to CEKF2
        e = attitude_error_deg(r["x_hat"][-50:], r["x"][-50:])
        assert np.abs(e).max() < 3.0

    def test_zero_gyro_seen_by_nis_alone_variance_collapse(self):
        r = fly(31.0, faults=FAULTS["zero"], detector=DetectorConfig(stuck_count=0))
        est = r["est"]
        assert est.fault_flag and est.detector.reason == "nis_lower"
        assert 30.0 < est.detection_time_s < 30.6
        assert r["stat"][-1] < est.detector.lower_mean < 3.0

    @pytest.mark.parametrize("seed, feedback", [(1, "truth"), (2, "estimate")])
    def test_no_false_alarm_in_60s_nominal_flight(self, seed, feedback):
        r = fly(60.0, seed=seed, feedback=feedback)
        est = r["est"]
        assert not est.fault_flag and est.detection_time_s is None and np.all(r["mode"] == 1)
        det = est.detector
        stat = r["stat"][int(5.0 / TS):]
        assert det.lower_mean < stat.min() and stat.max() < det.upper_mean
        assert abs(stat.mean() - 3.0) < 0.3          # consistent filter: E[NIS] = 3

    def test_hover_zero_gyro_invisible_to_mean_test(self):
        # In a steady hover the true rates are 0: a dead (zero) gyro reads the mean a
        # healthy one reads, so an upper-tail (mean) test cannot see it; only the
        # missing noise (lower tail) or the exact repeats (stuck check) reveal it.
        fault = FaultSpec("gyro", "zero", t_fault_s=10.0)
        upper_only = DetectorConfig(stuck_count=0, pfa_lower=0.0)
        r = fly(20.0, faults=fault, detector=upper_only, trajectory="hover")
        assert np.abs(r["x"][int(10.0 / TS):, 3:6]).max() < 1e-6      # hover: rates ~ 0
        assert not r["est"].fault_flag
        r = fly(20.0, faults=fault, trajectory="hover")
        assert r["est"].fault_flag and 10.0 <= r["est"].detection_time_s < 10.5

    def test_arming_delay_and_persistence(self):
        det = GyroFaultDetector(DetectorConfig(window=5, persistence=3, arming_delay_s=0.05, stuck_count=3))
        S = [[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]]
        flags = [det.step(0.01 * k, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), S, (0.0, 0.0, 0.0)) for k in range(12)]
        # stuck from the 3rd reading (k = 2); armed from k = 5; 3 consecutive -> k = 7
        assert flags.index(True) == 7 and all(flags[7:])
        assert det.detection_time_s == pytest.approx(0.07)
        assert "stuck" in det.reason and "nis_lower" in det.reason

    def test_persistence_needs_consecutive_failures(self):
        det = GyroFaultDetector(DetectorConfig(arming_delay_s=0.0, persistence=3))
        S = np.eye(3) * 0.05
        nan = float("nan")
        for k in range(21):     # fail, fail, pass, fail, fail, pass, ..., pass
            z = (nan, 0.0, 0.0) if k % 3 != 2 else (0.1 * k, -0.1, 0.2)
            det.step(0.01 * k, z, (0.0, 0.0, 0.0), S, (0.0, 0.0, 0.0))
        assert not det.fault_flag
        for t in (0.21, 0.22, 0.23):
            det.step(t, (nan, 0, 0), (0, 0, 0), S, (0, 0, 0))
        assert det.fault_flag and det.detection_time_s == 0.23

    def test_nan_reading_fails(self):
        det = GyroFaultDetector(DetectorConfig(arming_delay_s=0.0, persistence=2))
        S = np.eye(3) * 0.05
        det.step(0.0, (float("nan"), 0.1, 0.2), (0, 0, 0), S, (0, 0, 0))
        assert not det.fault_flag and det.failing
        det.step(0.01, (0.1, float("nan"), 0.2), (0, 0, 0), S, (0, 0, 0))
        assert det.fault_flag and det.reason == "nan"

    def test_thresholds_from_chi2(self):
        from scipy.stats import chi2
        det = GyroFaultDetector(DetectorConfig(window=50, pfa_upper=1e-6, pfa_lower=1e-6))
        assert det.upper_threshold == pytest.approx(chi2.isf(1e-6, 150))
        assert det.lower_threshold == pytest.approx(chi2.ppf(1e-6, 150))
        assert det.lower_threshold < 150 < det.upper_threshold
        assert GyroFaultDetector(DetectorConfig(pfa_lower=0.0)).lower_threshold == -math.inf

    def test_nis3(self):
        rng = np.random.default_rng(4)
        for _ in range(10):
            A = rng.normal(size=(3, 3))
            S = A @ A.T + 0.1 * np.eye(3)
            nu = rng.normal(size=3)
            assert nis3(nu, S) == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-12)
        assert math.isnan(nis3([1, 1, 1], [[1, 2, 0], [2, 1, 0], [0, 0, 1]]))


class TestPaperDetector:
    def test_likelihood_as_printed_hand_value(self):
        # S_g diagonal (0.05, 0.06, 0.08) (off-diagonals ignored), w = (0.1, -0.2, 0.3), rho = 0.011:
        # L1 = 1/sqrt(2 pi 0.05) exp(-0.0055 * 0.01 / 0.05) = 1.784124 * 0.998901 = 1.782163
        # L2 = 1/sqrt(2 pi 0.06) exp(-0.0055 * 0.04 / 0.06) = 1.628675 * 0.996340 = 1.622714
        # L3 = 1/sqrt(2 pi 0.08) exp(-0.0055 * 0.09 / 0.08) = 1.410474 * 0.993832 = 1.401774
        # NL = sqrt(1.782163^2 + 1.622714^2 + 1.401774^2) = sqrt(7.774274) = 2.788239
        S = [[0.05, 0.01, 0.0], [0.01, 0.06, 0.02], [0.0, 0.02, 0.08]]
        nl, L = paper_likelihood((0.1, -0.2, 0.3), S, 0.011)
        assert L == pytest.approx((1.782163, 1.622714, 1.401774), rel=1e-6)
        assert nl == pytest.approx(2.788239, rel=1e-6)

    def test_maximum_just_above_mu_with_R2(self):
        # NL_max = sqrt(3) / sqrt(2 pi R2) = 3.0902 for R2 = 0.05, just above mu = 3.08125
        mu = DetectorConfig().mu
        nl, _ = paper_likelihood((0.0, 0.0, 0.0), np.eye(3) * 0.05, 0.011)
        assert nl == pytest.approx(math.sqrt(3.0) / math.sqrt(2 * math.pi * 0.05)) and nl == pytest.approx(3.0902, abs=1e-4)
        assert nl >= mu
        assert paper_likelihood((0.0, 0.0, 0.0), np.eye(3) * 0.0504, 0.011)[0] < mu    # +0.8 % of R2: never
        assert paper_likelihood((0.2, 0.2, 0.2), np.eye(3) * 0.05, 0.011)[0] < mu     # typical healthy reading

    @pytest.mark.parametrize("w_source", ["measurement", "predicted"])
    def test_paper_mode_uses_selected_w(self, w_source):
        det = GyroFaultDetector(DetectorConfig(mode="paper", paper_w_source=w_source, arming_delay_s=0.0,
                                               persistence=1))
        S = np.eye(3) * 0.05
        z, h = (0.0, 0.0, 0.0), (0.5, 0.5, 0.5)
        det.step(0.0, z, (-0.5, -0.5, -0.5), S, h)
        w = z if w_source == "measurement" else h
        assert det.statistic == paper_likelihood(w, S, 0.011)[0]
        assert det.fault_flag == (w_source == "measurement")     # eq. (48): NL >= mu
        if det.fault_flag:
            assert det.reason == "likelihood"

    def test_paper_mode_in_flight(self):
        # With the paper's noise the printed test fires on a dead gyro -- and, measured, also
        # on healthy readings (NL hovers at mu): the reason the NIS test is the default.
        r = fly(31.0, faults=FAULTS["zero"], detector=DetectorConfig(mode="paper", arming_delay_s=0.0,
                                                                     persistence=1))
        stat = r["stat"]
        k30 = int(30.0 / TS)
        assert np.all(stat[k30 + 1:] >= DetectorConfig().mu)          # every dead-gyro sample fails
        healthy = stat[int(5.0 / TS):k30]
        assert 0.0 < np.mean(healthy >= DetectorConfig().mu) < 0.6
        assert r["est"].detection_time_s < 30.0                        # a false alarm came first


# =============================================================================== state
def _replay(est, r, k0, k1):
    """Feed the logged inputs of steps k0..k1-1 (k0 >= 1) to ``est``; snapshots after each."""
    out = []
    z = r["z"]
    for k in range(k0, k1):
        est.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], r["gps_new"][k], r["u_in"][k], TS)
        out.append(_snapshot(est))
    return out


GARBAGE_THEN_NAN = (FaultSpec("gyro", "garbage", t_fault_s=30.0, magnitude=0.6),
                    FaultSpec("gyro", "nan", axes="y", t_fault_s=30.3))


def _snapshot(est):
    return (est.x_hat.copy(), est.sigma, est.statistic, est.fault_flag, est.active_mode,
            est.detection_time_s, est.skipped, est.cekf1.P.copy(), est.time_s)


def _assert_same(ra, rb):
    for va, vb in zip(ra, rb):
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb)
        elif isinstance(va, float) and math.isnan(va):
            assert math.isnan(vb)
        else:
            assert va == vb


class TestState:
    # save points: before arming; inside the detection window of a garbage fault; after
    # the switch with a NaN axis being skipped; mid stuck-run of a zero fault (the run
    # lengths decide when it is declared)
    @pytest.mark.parametrize("faults, save_at_s", [(GARBAGE_THEN_NAN, 2.0), (GARBAGE_THEN_NAN, 30.03),
                                                   (GARBAGE_THEN_NAN, 30.4), (FaultSpec(), 30.05)])
    def test_get_set_state_reproduces_the_rest_bit_for_bit(self, faults, save_at_s):
        r = fly(31.0, faults=faults)
        n = len(r["u_in"])
        k = int(round(save_at_s / TS))
        a = FTCEKF()
        assert _replay(a, r, 1, k)[-1][-1] == pytest.approx(save_at_s - TS)    # time of the estimate
        blob = json.dumps(a.get_state(), allow_nan=False)        # strict JSON
        at_save = _snapshot(a)
        rest_a = _replay(a, r, k, n)
        b = FTCEKF()
        b.set_state(json.loads(blob))
        _assert_same(at_save, _snapshot(b))
        rest_b = _replay(b, r, k, n)
        assert a.fault_flag and a.active_mode == 2
        for ra, rb in zip(rest_a, rest_b):
            _assert_same(ra, rb)
        # and the restored instance is not trivially equal: a fresh one differs
        c = FTCEKF()
        rest_c = _replay(c, r, k, n)
        assert not np.array_equal(rest_c[0][0], rest_a[0][0])

    def test_set_state_rejects_other_configuration(self):
        a = FTCEKF()
        with pytest.raises(ValueError, match="configuration"):
            FTCEKF(FilterTuning(R2=0.06)).set_state(a.get_state())
        with pytest.raises(ValueError, match="configuration"):
            FTCEKF(scenario="cekf1").set_state(a.get_state())


# =============================================================================== non-finite inputs
def test_nonfinite_channel_skipped_state_stays_finite():
    r = fly(6.0)
    a, b = FTCEKF(), FTCEKF()
    z, u = r["z"], r["u_in"]
    k0 = 500
    for k in range(1, k0):
        for e in (a, b):
            e.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], True, u[k], TS)
    for k in range(k0, k0 + 50):
        bad_mag, bad_vel = z[k, 0:3].copy(), z[k, 9:12].copy()
        bad_mag[1] = float("nan")
        bad_vel[0] = float("inf")
        a.step(bad_mag, z[k, 3:6], z[k, 6:9], bad_vel, True, u[k], TS)
        assert a.skipped_names == ("mag_y", "gps_vx")
        assert np.all(np.isfinite(a.x_hat)) and np.all(np.isfinite(a.cekf1.P)) and np.all(np.isfinite(a.cekf2.P))
        b.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], True, u[k], TS)
    # the skipped rows carried no information: the x_dot uncertainty grows relative to the complete filter
    assert a.sigma[9] > b.sigma[9]
    assert np.abs(attitude_error_deg(a.x_hat, r["x"][k0 + 49])).max() < 3.0
    assert not a.fault_flag
    k = k0 + 50
    a.step(z[k, 0:3], z[k, 3:6], z[k, 6:9], z[k, 9:12], True, u[k], TS)
    assert a.skipped_names == ()


def test_step_rejects_bad_inputs():
    est = FTCEKF()
    m = magnetometer(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="u"):
        est.step(m, (0, 0, 0), (0, 0, 0), (0, 0, 0), True, (float("nan"), 0, 0, 0), TS)
    with pytest.raises(ValueError, match="dt"):
        est.step(m, (0, 0, 0), (0, 0, 0), (0, 0, 0), True, (4.7, 0, 0, 0), 0.0)
    assert est.time_s == 0.0 and np.array_equal(est.x_hat, X0_PAPER)


def test_linearize_all_valid_fast_path_is_bit_identical():
    """all_valid=True skips the row masking (a product by 1.0): same innovation, H, S and update."""
    model = QuadrotorModel()
    tun = FilterTuning()
    stack = MeasurementStack(CEKF1_CHANNELS, tun.r_by_channel(), tun.gyro_model, (22.0, 0.0, -42.0))
    rng = np.random.default_rng(7)
    x0 = 0.1 * rng.standard_normal(12)
    a, b = (CEKF(model, stack, tun.q_diag(), x0, 0.1) for _ in range(2))
    z = 0.1 * rng.standard_normal(12)
    valid = np.ones(12)
    for f, fast in ((a, False), (b, True)):
        f.predict((2.0, 0.01, -0.02, 0.003), 0.01)
        f.linearize(z, valid, fast)
    assert np.array_equal(a.nu, b.nu) and np.array_equal(a.S, b.S) and np.array_equal(a.H, b.H)
    a.update(), b.update()
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)


def test_monitor_detector_is_passive_and_sees_the_same_innovations():
    """A paper-mode monitor changes nothing in the flight, and its statistic is what an acting
    paper-mode detector computes on the same innovations until the first switch."""
    from cosim.flight.coreloop import LoopConfig, simulate
    faults = (FaultSpec("gyro", "zero", "xyz", 8.0),)
    base = LoopConfig(stop_time_s=10.0, faults=faults)
    plain = simulate(base, record_filters=True)
    mon = simulate(LoopConfig(stop_time_s=10.0, faults=faults, monitor=DetectorConfig(mode="paper")),
                   record_filters=True)
    assert np.array_equal(plain.x_hat, mon.x_hat) and np.array_equal(plain.x_true, mon.x_true)
    assert plain.detection_time_s == mon.detection_time_s
    assert "monitor_statistic" not in plain.extra
    # the same detector acting: identical statistic up to its own declaration (then the flight differs)
    acting = simulate(LoopConfig(stop_time_s=10.0, faults=faults, detector=DetectorConfig(mode="paper")))
    td = acting.detection_time_s
    assert td is not None and mon.extra["monitor_detection_time_s"] == td
    upto = acting.t <= td + 1e-9
    assert np.array_equal(mon.extra["monitor_statistic"][upto], acting.statistic[upto])
    assert mon.extra["monitor_reason"] == "likelihood"


def test_monitor_state_round_trip():
    est = FTCEKF(monitor=DetectorConfig(mode="paper"))
    rng = np.random.default_rng(3)
    for _ in range(20):
        est.step(rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3),
                 rng.standard_normal(3), True, (2.0, 0.0, 0.0, 0.0), 0.01)
    st = json.loads(json.dumps(est.get_state()))
    other = FTCEKF(monitor=DetectorConfig(mode="paper"))
    other.set_state(st)
    assert other.monitor.get_state() == est.monitor.get_state()
    with pytest.raises(ValueError, match="another configuration"):
        FTCEKF().set_state(st)           # a state with a monitor does not fit an FTCEKF without one


class TestPrincipalBranch:
    """(phi, theta, psi) and (phi + pi, pi - theta, psi + pi) are one rotation (eq. (25)): a
    filter that drifts into the second branch (CEKF2, without the gyro, did in a realistic
    helix and handed over a 176 deg roll) is mapped back to theta in [-pi/2, pi/2]."""

    def _alias(self, x):
        a = np.array(x, dtype=float)
        a[0] += np.pi
        a[1] = np.pi - a[1]
        a[2] += np.pi
        a[4] = -a[4]
        return a

    def test_the_map_keeps_every_prediction_and_the_innovation_covariance(self):
        from estimator_fmu.ekf import CEKF
        from estimator_fmu.measurement import CEKF1_CHANNELS, MeasurementStack
        from plant_fmu.dynamics import QuadrotorModel, wrap_angle
        rng = np.random.default_rng(3)
        stack = MeasurementStack(CEKF1_CHANNELS, None, "body")
        x = np.concatenate([rng.uniform(-0.6, 0.6, 3), rng.normal(0, 0.5, 3), rng.normal(0, 2, 6)])
        A = rng.normal(size=(12, 12))
        P = A @ A.T * 1e-3 + np.eye(12) * 1e-4
        f = CEKF(QuadrotorModel(), stack, np.zeros(12), self._alias(x), 1e-3)
        f.P = P
        h_alias, H_alias = np.zeros(12), stack.new_jacobian()
        stack.evaluate(f.x, h_alias, H_alias)
        S_alias = H_alias @ P @ H_alias.T
        f._principal_branch()
        np.testing.assert_allclose([wrap_angle(v - w) for v, w in zip(f.x[:3], x[:3])], 0.0, atol=1e-12)
        np.testing.assert_allclose(f.x[3:], x[3:], atol=1e-12)
        assert f.branch_flips == 1
        h, H = np.zeros(12), stack.new_jacobian()
        stack.evaluate(f.x, h, H)
        np.testing.assert_allclose(h, h_alias, atol=1e-12)           # the same readings predicted
        np.testing.assert_allclose(H @ f.P @ H.T, S_alias, atol=1e-12)   # the same innovation covariance
        f._principal_branch()                                           # in the branch: nothing changes
        assert f.branch_flips == 1

    def test_predict_and_update_map_back_and_the_paper_branch_is_untouched(self):
        from estimator_fmu.ekf import CEKF
        from estimator_fmu.measurement import CEKF2_CHANNELS, MeasurementStack
        from plant_fmu.dynamics import QuadrotorModel
        stack = MeasurementStack(CEKF2_CHANNELS, None, "body")
        u = (4.8, 0.0, 0.0, 0.0)
        x0 = np.zeros(12)
        x0[1], x0[4] = 0.5 * np.pi - 1e-4, 1.0          # pitching up through 90 deg
        f = CEKF(QuadrotorModel(), stack, np.zeros(12), x0, 1e-3)
        f.predict(u, 0.01)
        assert f.branch_flips == 1 and abs(f.x[1]) <= 0.5 * np.pi and f.x[4] < 0.0
        g = CEKF(QuadrotorModel(), stack, np.zeros(12), np.zeros(12), 1e-3)
        z = np.zeros(12)
        v = np.zeros(12)
        for _ in range(20):
            g.predict(u, 0.01)
            g.linearize(z, v)
            g.update()
        assert g.branch_flips == 0

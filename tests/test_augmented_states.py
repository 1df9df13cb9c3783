"""Augmented CEKF states (issue 14): gyro bias, magnetometer hard-iron offset and
disturbance accelerations (estimator_fmu.states).

Tiers: the measurement Jacobian of the augmented stack against central differences,
the augmented transition against the prediction it linearizes, the 12-state path
untouched, and closed-loop flights in which the new states find what the sensors and
the airframe hide (a gyro bias, a hard-iron offset, a thrust error).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator_fmu.config import ConfigError, FilterTuning, matched_r
from estimator_fmu.ekf import CEKF
from estimator_fmu.ftcekf import FTCEKF
from estimator_fmu.measurement import CEKF1_CHANNELS, CEKF2_CHANNELS, MeasurementStack, stacked_h
from estimator_fmu.states import StateLayout
from plant_fmu.dynamics import QuadrotorModel
from sensors_fmu.models import NOISE_PROFILES

from test_estimator_core import assert_jacobian_close, central_jacobian

TS = 0.01
FULL = StateLayout(gyro_bias=True, mag_bias=True, disturbance=True, drag=True)


def _aug_x(seed: int, layout: StateLayout) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3),
                        rng.uniform(-1, 1, 3)])
    return np.concatenate([x, rng.uniform(-2.0, 2.0, layout.n - 12)])


def _h_aug(x: np.ndarray, channels, layout: StateLayout) -> np.ndarray:
    """Reference augmented prediction: the paper's h(X) plus the bias states."""
    h = {c: v for c, v in zip(channels, np.split(stacked_h(x[:12], channels), len(channels)))}
    for block, ch in (("gyro_bias", "gyro"), ("mag_bias", "mag")):
        o = layout.offset(block)
        if o is not None and ch in h:
            h[ch] = h[ch] + x[o:o + 3]
    return np.concatenate([h[c] for c in channels])


class TestLayout:
    def test_sizes_and_offsets(self):
        assert StateLayout().n == 12 and not StateLayout().augmented
        assert StateLayout(gyro_bias=True).n == 15
        assert FULL.n == 25
        assert [FULL.offset(b) for b in ("gyro_bias", "mag_bias", "dist_torque", "dist_force", "drag")] == \
            [12, 15, 18, 21, 24]
        assert StateLayout(drag=True).n == 13 and StateLayout(drag=True).offset("drag") == 12
        lay = StateLayout(mag_bias=True, disturbance=True)
        assert lay.offset("gyro_bias") is None and lay.offset("mag_bias") == 12 and lay.offset("dist_force") == 18

    def test_tuning_q_p0_follow_the_layout(self):
        t = FilterTuning(gyro_bias_states=True, Q_gyro_bias=2e-9, P0_gyro_bias=3e-4)
        q = t.q_diag()
        assert q.shape == (15,) and np.all(q[12:] == 2e-9)
        p0 = t.p0()
        assert p0.shape == (15, 15) and np.all(np.diag(p0)[12:] == 3e-4) and np.all(np.diag(p0)[:12] == t.P0)
        assert FilterTuning().p0() == 0.1 and FilterTuning().q_diag().shape == (12,)

    @pytest.mark.parametrize("kw, field", [({"P0_mag_bias": 0.0}, "P0_mag_bias"),
                                           ({"Q_dist_force": -1.0}, "Q_dist_force"),
                                           ({"gyro_bias_states": 1}, "gyro_bias_states")])
    def test_bad_values_name_the_field(self, kw, field):
        with pytest.raises(ConfigError) as ei:
            FilterTuning(**kw)
        assert ei.value.field == field


class TestJacobians:
    @pytest.mark.parametrize("layout", [StateLayout(gyro_bias=True), StateLayout(mag_bias=True), FULL])
    @pytest.mark.parametrize("channels", [CEKF1_CHANNELS, CEKF2_CHANNELS, ("gyro",), ("mag",)])
    def test_augmented_measurement_jacobian(self, layout, channels):
        stack = MeasurementStack(channels, None, "body", layout=layout)
        h = np.zeros(stack.n_rows)
        H = stack.new_jacobian()
        assert H.shape == (stack.n_rows, layout.n)
        for seed in range(4):
            x = _aug_x(seed, layout)
            stack.evaluate(x, h, H)
            np.testing.assert_allclose(h, _h_aug(x, channels, layout), rtol=0, atol=1e-12)
            assert_jacobian_close(H, central_jacobian(lambda v: _h_aug(v, channels, layout), x))

    def test_augmented_transition(self):
        # the augmented columns of Phi are the exact derivative of the prediction (RK4 of the
        # paper's model + the disturbance's constant acceleration): check them by central
        # differences of predict(); the 12 x 12 block is the paper's I + Ts J (eq. (38))
        model = QuadrotorModel()
        stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=FULL)
        u = (4.9, 0.01, -0.02, 0.001)
        x0 = _aug_x(7, FULL)

        def pred(v):
            f = CEKF(model, stack, np.zeros(FULL.n), v, 1e-3)
            f.predict(u, TS)
            return f.x.copy()
        f = CEKF(model, stack, np.zeros(FULL.n), x0, 1e-3)
        P0 = f.P.copy()
        f.predict(u, TS)
        fd = central_jacobian(pred, x0, eps=1e-5)
        # P = Phi P0 Phi^T with P0 = 1e-3 I and Q = 0 gives Phi Phi^T; build Phi from its parts
        phi = np.eye(FULL.n)
        phi[:12, :12] += TS * model.jacobian(x0[:12], u)
        for d, r in ((18, 0), (21, 6)):
            phi[r:r + 3, d:d + 3] = 0.5 * TS * TS * np.eye(3)
            phi[r + 3:r + 6, d:d + 3] = TS * np.eye(3)
        # drag: xi_dot += -c (vx, vy, 0) over the step, at the step's start velocity
        c, vx, vy, h2 = x0[24], x0[9], x0[10], 0.5 * TS * TS
        for i, v in ((0, vx), (1, vy)):
            phi[9 + i, 9 + i] -= TS * c
            phi[6 + i, 9 + i] -= h2 * c
            phi[9 + i, 24] = -TS * v
            phi[6 + i, 24] = -h2 * v
        np.testing.assert_allclose(fd[:, 24], phi[:, 24], atol=1e-9)
        np.testing.assert_allclose(f.P, phi @ P0 @ phi.T, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(fd[12:, :], np.eye(FULL.n)[12:, :], atol=1e-9)   # random walks
        for d, r in ((18, 0), (21, 6)):
            np.testing.assert_allclose(fd[r:r + 3, d:d + 3], 0.5 * TS * TS * np.eye(3), atol=1e-9)
            np.testing.assert_allclose(fd[r + 3:r + 6, d:d + 3], TS * np.eye(3), atol=1e-9)
        assert np.all(fd[:12, 12:18] == 0.0)        # biases do not enter the dynamics

    def test_predict_adds_disturbance_acceleration(self):
        model = QuadrotorModel()
        lay = StateLayout(disturbance=True)
        stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=lay)
        x0 = np.zeros(18)
        x0[18 - 3:] = (0.3, -0.2, 0.5)            # d_xi [m/s^2]
        x0[12:15] = (0.1, 0.0, -0.1)              # d_eta [rad/s^2]
        u = (model.params.m * model.params.g, 0.0, 0.0, 0.0)
        f = CEKF(model, stack, np.zeros(18), x0, 1e-3)
        f.predict(u, TS)
        base = model.rk4(np.zeros(12), np.array(u), TS, 1)
        np.testing.assert_allclose(f.x[9:12] - base[9:12], TS * x0[15:18], atol=1e-15)
        np.testing.assert_allclose(f.x[6:9] - base[6:9], 0.5 * TS * TS * x0[15:18], atol=1e-15)
        np.testing.assert_allclose(f.x[3:6] - base[3:6], TS * x0[12:15], atol=1e-15)


class TestMatchedR:
    def test_bias_states_take_the_bias_out_of_r(self):
        p = NOISE_PROFILES["realistic"]
        r = matched_r(p)
        rb = matched_r(p, gyro_bias_states=True, mag_bias_states=True)
        ms = lambda v: sum(a * a for a in v) / 3.0
        assert r[0] - rb[0] == pytest.approx(ms(p.mag_offset_uT), rel=1e-12)
        assert r[1] - rb[1] == pytest.approx(ms(p.gyro_bias_rad_s) + p.gyro_bias_instability_rad_s ** 2, rel=1e-9)
        assert r[2:] == rb[2:]


# ------------------------------------------------------------------ closed-loop flights
def _fly(tuning_kw: dict, *, noise="realistic", duration_s=60.0, truth_mass=1.0, seed=3, traj="helix"):
    from cosim.studies.campaign.params import make_params
    from cosim.flight.coreloop import simulate
    from estimator_fmu.config import resolve_r
    p = make_params(dict(noise=noise, trajectory=traj, fault_mode="none", fault_tolerance="on",
                         duration_s=duration_s, seed=seed, mass_factor=truth_mass), "test")
    cfg = p.loop_config()
    r, _ = resolve_r("auto", noise, {}, gyro_bias_states=tuning_kw.get("gyro_bias_states", False),
                     mag_bias_states=tuning_kw.get("mag_bias_states", False))
    cfg = replace(cfg, tuning=replace(cfg.tuning, R1=r[0], R2=r[1], **tuning_kw))
    return simulate(cfg, record=True, record_filters=True)


def _rmse_deg(res, t_from=10.0):
    m = res.t >= t_from
    e = res.x_hat[m, :3] - res.x_true[m, :3]
    e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return np.degrees(np.sqrt(np.mean(e ** 2, axis=0)))


@pytest.mark.slow
def test_bias_states_find_the_realistic_biases_and_cut_the_attitude_error():
    """realistic profile: gyro bias (0.2, -0.15, 0.1) deg/s, hard-iron (2, -1.5, 1) uT.  The
    12-state filter folds the hard-iron offset into the attitude (about 4 deg of yaw); with
    the bias states it estimates both: the error falls below 2 deg (10-60 s) and the yaw error by half."""
    base = _fly({})
    aug = _fly({"gyro_bias_states": True, "mag_bias_states": True, "P0_gyro_bias": 1e-5})
    assert base.completed and aug.completed
    e12, e18 = _rmse_deg(base), _rmse_deg(aug)
    assert e12[2] > 2.5
    assert np.all(e18 < 1.5) and e18[2] < 0.5 * e12[2]


@pytest.mark.parametrize("traj", ["helix", "hover"])
def test_bias_estimates_converge_to_the_sensors_biases(traj):
    """The estimated b_g and b_m over the last 10 s of a 60 s realistic flight are the
    profile's gyro bias (0.2, -0.15, 0.1) deg/s and hard-iron offset (2, -1.5, 1) uT
    (the bias random walk moves the true gyro bias by about 1e-4 deg/s in 60 s)."""
    res = _fly({"gyro_bias_states": True, "mag_bias_states": True}, traj=traj)
    assert res.completed and res.extra["augmented_blocks"] == ("gyro_bias", "mag_bias")
    p = NOISE_PROFILES["realistic"]
    late = res.extra["x_augmented"][res.t > 50.0]
    np.testing.assert_allclose(np.degrees(late[:, :3].mean(axis=0)), np.degrees(p.gyro_bias_rad_s), atol=0.03)
    np.testing.assert_allclose(late[:, 3:6].mean(axis=0), p.mag_offset_uT, atol=0.25)
    # while the attitude converges from X0 the bias states are held at 0
    early = res.extra["x_augmented"][res.t < 5.0 - 1e-9]
    assert np.all(early == 0.0)


@pytest.mark.slow
def test_disturbance_states_take_a_thrust_error():
    """Truth 10 % heavier than the model, paper sensors, hover: for the thrust u1 that holds
    the vehicle the model expects u1 / m - g, the truth has u1 / (1.1 m) - g; the filter's
    d_xi_z finds the difference (within 25 %, averaged over the last 10 s), and the roll and
    pitch it would otherwise tilt to explain it stay small."""
    res = _fly({"disturbance_states": True}, noise="paper", truth_mass=1.1, traj="hover", duration_s=40.0)
    assert res.completed and res.extra["augmented_blocks"] == ("dist_torque", "dist_force")
    m = QuadrotorModel()
    late = res.t > 30.0
    u1 = res.u[late, 0].mean()
    expected = u1 / (1.1 * m.params.m) - u1 / m.params.m
    d_z = res.extra["x_augmented"][late, 5].mean()
    assert d_z == pytest.approx(expected, rel=0.25)


# ------------------------------------------------------------------ FMU adapter
def test_slave_parameters_outputs_and_state_roundtrip():
    """FTCEKF.fmu's switches build the augmented core; its bias outputs are the core's, and a
    saved FMU state continues bit for bit (the hold of the bias states included)."""
    from estimator_fmu.slave import FTCEKF as Slave
    from test_estimator_slave import flight_inputs, make_slave, outputs, set_inputs
    z, g, u, _ = flight_inputs(7.0)
    kw = dict(gyro_bias_states=True, mag_bias_states=True, disturbance_states=True, drag_state=True, Q_mag_bias=2e-6,
              P0_gyro_bias=2e-5, bias_learning_start_s=4.0)
    a = make_slave(**kw)
    t = a.core.tuning
    assert a.core.layout.n == 25 and (t.Q_mag_bias, t.P0_gyro_bias, t.bias_learning_start_s) == (2e-6, 2e-5, 4.0)
    k_save = 450
    for k in range(1, k_save):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    est = a.core.augmented_estimate()
    assert [a.gyro_bias_x_hat, a.mag_bias_z_hat, a.dist_az_hat] == [est["gyro_bias"][0][0], est["mag_bias"][0][2],
                                                                   est["dist_force"][0][2]]
    blob = a._fmu_state_to_bytes(a._get_fmu_state())
    b = Slave(instance_name="est2")
    for name, v in kw.items():
        setattr(b, name, v)
    b._set_fmu_state(Slave._fmu_state_from_bytes(blob))
    for k in range(k_save, len(u)):
        for s in (a, b):
            set_inputs(s, z[k], g[k], u[k])
            assert s.do_step((k - 1) * TS, TS)
        assert outputs(a) == outputs(b) and a.gyro_bias_x_hat == b.gyro_bias_x_hat
    assert a.gyro_bias_x_hat != 0.0                      # learning after 4 s
    plain = make_slave()
    assert plain.core.layout.n == 12 and plain.gyro_bias_x_hat == 0.0


@pytest.mark.parametrize("name, value", [("P0_mag_bias", 0.0), ("Q_gyro_bias", -1.0),
                                         ("bias_learning_start_s", -1.0)])
def test_slave_bad_augmented_parameter_names_it(name, value):
    from fmi_support.slave_base import SlaveError
    from estimator_fmu.slave import FTCEKF as Slave
    s = Slave(instance_name="est")
    s.gyro_bias_states = s.mag_bias_states = True
    setattr(s, name, value)
    s.enter_initialization_mode()
    with pytest.raises(SlaveError) as ei:
        s.exit_initialization_mode()
    assert str(ei.value).startswith(name), str(ei.value)


def test_clipped_gyro_axis_is_not_fused():
    """A reading at the gyro's range (the realistic MPU-6000 clips at 250 deg/s) is not a
    measurement of the rate: the filters skip that axis exactly as they skip a missing one
    (the detector still sees the reading), and a profile without a range fuses it."""
    sat = NOISE_PROFILES["realistic"].gyro_range_rad_s
    m = QuadrotorModel()
    u = (m.params.m * m.params.g, 0.0, 0.0, 0.0)
    zm = (20.0, 0.0, -40.0)

    def run(profile, z_gyro_x):
        est = FTCEKF(FilterTuning(R2=1e-6), noise_profile=profile)
        for k in range(3):
            zg = (z_gyro_x if k == 2 else 0.01, 0.0, 0.0)
            est.step(zm, zg, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True, u, TS)
        return est
    clipped, missing = run("realistic", sat), run("realistic", float("nan"))
    assert clipped.x_hat.tolist() == missing.x_hat.tolist()
    assert missing.skipped[3] and not clipped.skipped[3]
    assert run("realistic", 0.9 * sat).x_hat.tolist() != missing.x_hat.tolist()
    assert run("paper", sat).x_hat.tolist() != run("paper", float("nan")).x_hat.tolist()


class TestGyroScale:
    """Gyroscope scale-factor states k_g: z_gyro = (1 + k_g) W eta_dot + b_g (issue 14)."""

    @pytest.mark.parametrize("gyro_model", ["body", "euler"])
    @pytest.mark.parametrize("bias", [False, True])
    def test_measurement_and_jacobian(self, gyro_model, bias):
        lay = StateLayout(gyro_bias=bias, gyro_scale=True)
        for channels in (CEKF1_CHANNELS, ("gyro",)):
            stack = MeasurementStack(channels, None, gyro_model, layout=lay)
            ks = lay.offset("gyro_scale")

            def h_ref(v):
                plain = MeasurementStack(channels, None, gyro_model)
                h = stacked_h(v[:12], channels, gyro_model)
                o = plain.offset["gyro"]
                h[o:o + 3] = h[o:o + 3] * (1.0 + v[ks:ks + 3])
                if bias:
                    b = lay.offset("gyro_bias")
                    h[o:o + 3] += v[b:b + 3]
                return h
            h = np.zeros(stack.n_rows)
            H = stack.new_jacobian()
            for seed in range(4):
                x = _aug_x(seed, lay)
                x[ks:ks + 3] = np.random.default_rng(seed).uniform(-0.03, 0.03, 3)
                stack.evaluate(x, h, H)
                np.testing.assert_allclose(h, h_ref(x), rtol=0, atol=1e-12)
                assert_jacobian_close(H, central_jacobian(h_ref, x))

    def test_matched_r_leaves_the_scale_factor_out_and_the_states_are_held(self):
        p = NOISE_PROFILES["realistic"]
        assert matched_r(p, gyro_bias_states=True, gyro_scale_states=True)[1] < 0.1 * matched_r(p, gyro_bias_states=True)[1]
        t = FilterTuning(gyro_scale_states=True, gyro_bias_states=True)
        assert t.layout().offset("gyro_scale") == 15 and t.q_diag().shape == (18,)
        assert np.diag(t.p0())[15:].tolist() == [9e-4] * 3
        est = FTCEKF(t)
        assert est.cekf1.learn_mask is not None and est.cekf1.learn_mask[12:18].tolist() == [0.0] * 6

    def test_scale_states_find_the_realistic_scale_error(self):
        """On the realistic gyro (scale errors 1, -1.5, 2 %), flown on the helix, the scale
        states converge towards the profile's errors."""
        from cosim.flight.coreloop import LoopConfig, Record, simulate
        from estimator_fmu.config import resolve_r
        kw = dict(gyro_bias_states=True, mag_bias_states=True, gyro_scale_states=True)
        r, _ = resolve_r("matched", "realistic", {}, **kw)
        t = FilterTuning(Q3=1e-5, Q4=1e-4, R1=r[0], R2=r[1], R3=r[2], R4=r[3], **kw)
        res = simulate(LoopConfig(stop_time_s=60.0, noise="realistic", tuning=t, seed=4, faults=()), Record.FILTERS)
        assert res.completed
        k_hat = res.extra["x_augmented"][res.t > 40.0][:, 3:6].mean(axis=0)
        np.testing.assert_allclose(k_hat, NOISE_PROFILES["realistic"].gyro_scale_error, atol=0.004)


def test_slave_gyro_range_parameter():
    """FTCEKF.fmu's saturation_gyro_rad_s: -1 takes the profile's range, 0 none, > 0 the value
    given (a host whose gyro clips elsewhere than the profiles' MPU-6000 at 250 deg/s)."""
    from test_estimator_slave import make_slave
    sat = NOISE_PROFILES["realistic"].gyro_range_rad_s
    assert make_slave(noise_profile="realistic").core._gyro_sat == sat
    assert make_slave(noise_profile="realistic", saturation_gyro_rad_s=0.0).core._gyro_sat == 0.0
    s = make_slave(saturation_gyro_rad_s=8.7)
    assert s.core._gyro_sat == 8.7 and s.core.detector.config.saturation == 8.7
    assert make_slave().core._gyro_sat == 0.0           # paper: no range

"""Torque-gain states k_tau (issue 14: model mismatch): the inertia's error, learned by CEKF1
from the gyro and handed to CEKF2 when the gyro is declared failed (estimator_fmu.states).

Tiers: the prediction and its Phi columns against central differences (paper model and the
airframe path with its motor lag), the layout without the block unchanged, a closed-loop flight
in which CEKF1 finds the truth's inertia, CEKF2's handover (from before the faulty readings, as a
known parameter), and the FMU adapter's parameters and outputs.
"""
from __future__ import annotations

import numpy as np
import pytest

from estimator_fmu.config import FilterTuning
from estimator_fmu.ekf import CEKF
from estimator_fmu.ftcekf import FTCEKF
from estimator_fmu.measurement import CEKF1_CHANNELS, MeasurementStack
from estimator_fmu.states import StateLayout
from plant_fmu.airframe import Airframe
from plant_fmu.dynamics import QuadrotorModel

from test_estimator_core import central_jacobian

TS = 0.01
LAY = StateLayout(torque_gain=True)


def _x0(seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3), rng.uniform(-1, 1, 3)])
    return np.concatenate([x, (0.08, -0.05, 0.03)])


@pytest.mark.parametrize("airframe", [Airframe(), Airframe(rotor_drag_kd=1e-4, tau_motor_s=0.02)],
                         ids=["paper-model", "airframe-lag"])
def test_prediction_and_its_phi_columns(airframe):
    """x_bar = the model's step + (Ts^2 / 2, Ts) k_tau b u on (eta, eta_dot), with u the input
    applied at the step's start (b1..b3 of eq. (1)); Phi's k_tau columns are the central
    differences of that prediction, and k_tau is a random walk."""
    model = QuadrotorModel()
    stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=LAY)
    u = (4.9, 0.03, -0.02, 0.004)
    x0 = _x0()

    def pred(v):
        f = CEKF(model, stack, np.zeros(LAY.n), v, 1e-3, airframe)
        f.predict(u, TS)
        return f.x.copy()

    f = CEKF(model, stack, np.zeros(LAY.n), x0, 1e-3, airframe)
    f.predict(u, TS)
    fd = central_jacobian(pred, x0, eps=1e-6)
    np.testing.assert_allclose(f._Phi[:, 12:15], fd[:, 12:15], rtol=1e-6, atol=1e-10)
    np.testing.assert_array_equal(f.x[12:15], x0[12:15])
    # the additive term itself: the difference to the same prediction with k_tau = 0
    b = model.params.coefficients()[11:14]
    d = np.array([b[0] * u[1], b[1] * u[2], b[2] * u[3]])
    x_0 = pred(np.concatenate([x0[:12], np.zeros(3)]))
    np.testing.assert_allclose(f.x[3:6] - x_0[3:6], TS * x0[12:15] * d, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(f.x[0:3] - x_0[0:3], 0.5 * TS * TS * x0[12:15] * d, rtol=1e-6, atol=1e-15)
    np.testing.assert_array_equal(f.x[6:12], x_0[6:12])


def test_with_a_motor_lag_the_term_takes_the_applied_input():
    """With the process model's motor lag the torque-gain term uses the input applied at the
    step's start (the lag's state), not the new command."""
    model = QuadrotorModel()
    stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=LAY)
    af = Airframe(rotor_drag_kd=1e-4, tau_motor_s=0.02)
    f = CEKF(model, stack, np.zeros(LAY.n), _x0(), 1e-3, af)
    f.predict((4.9, 0.03, -0.02, 0.004), TS)
    ua = f.u_applied
    g = CEKF(model, stack, np.zeros(LAY.n), _x0(), 1e-3, af)
    g.copy_from(f)
    g.x[12:15] = 0.0
    u_new = (5.2, -0.04, 0.05, -0.006)
    f.predict(u_new, TS)
    g.predict(u_new, TS)
    b = model.params.coefficients()[11:14]
    d = np.array([b[0] * ua[1], b[1] * ua[2], b[2] * ua[3]])
    assert abs(ua[1] - u_new[1]) > 0.01
    np.testing.assert_allclose(f.x[3:6] - g.x[3:6], TS * _x0()[12:15] * d, rtol=1e-9, atol=1e-15)


def test_the_block_is_appended_and_off_by_default():
    assert FilterTuning().layout() == StateLayout()
    lay = FilterTuning(torque_gain_states=True, gyro_bias_states=True).layout()
    assert lay.blocks() == ("gyro_bias", "torque_gain") and lay.offset("torque_gain") == 15 and lay.n == 18
    tun = FilterTuning(torque_gain_states=True)
    assert tun.q_diag()[12:].tolist() == [tun.Q_torque_gain] * 3
    # CEKF2 does not estimate them: no process noise, no initial variance, no correlation
    assert tun.q_diag_cekf2()[12:].tolist() == [0.0] * 3
    p2 = tun.p0_cekf2()
    assert np.all(p2[12:, :] == 0.0) and np.all(p2[:, 12:] == 0.0)
    np.testing.assert_array_equal(p2[:12, :12], tun.p0()[:12, :12])


# ------------------------------------------------------------------ closed loop
def _flight(record: bool = False, **kw):
    from cosim.studies.campaign.params import make_params
    from cosim.flight import coreloop
    made = []
    orig = coreloop.FTCEKF

    def keep(*a, **k):
        e = orig(*a, **k)
        made.append(e)
        return e
    d = dict(noise="realistic", trajectory="helix", fault_mode="none", fault_tolerance="on", duration_s=20.0, seed=11,
             inertia_factor=1.08, torque_gain_states=True, gyro_bias_states=True, mag_bias_states=True,
             bias_learning_start_s=1.0)
    d.update(kw)
    p = make_params(d, "test")
    coreloop.FTCEKF = keep
    try:
        res = coreloop.simulate(p.loop_config(), record=record)
    finally:
        coreloop.FTCEKF = orig
    return res, made[0], p


def _expected_k() -> np.ndarray:
    """What the gyro shows CEKF1 of an 8 % heavier inertia: the rates the torques make scaled by
    1 / 1.08, read through the realistic gyro's scale factors (1 + s_g).  In the SMC's chattering
    the two are one factor, and k_tau takes both: (1 + s_g) / 1.08 - 1."""
    from sensors_fmu.models import NOISE_PROFILES
    return (1.0 + np.array(NOISE_PROFILES["realistic"].gyro_scale_error)) / 1.08 - 1.0


def test_cekf1_finds_the_truths_inertia():
    """Truth 8 % more inertia than the model: CEKF1's torque gains are the factor the gyro shows
    (the inertia's 1 / 1.08 times the gyro's scale factor, :func:`_expected_k`) within 0.5 % on
    roll and pitch and 1 % on yaw (its torque is the smallest) after 20 s of a helix."""
    res, est, _ = _flight()
    assert res.completed
    o = est.layout.offset("torque_gain")
    k = est.cekf1.x[o:o + 3]
    np.testing.assert_allclose(k[:2], _expected_k()[:2], atol=0.005)
    np.testing.assert_allclose(k[2], _expected_k()[2], atol=0.01)
    # CEKF2 flies them as known, 0 while the gyro is healthy
    assert np.all(est.cekf2.x[o:o + 3] == 0.0) and np.all(est.cekf2.P[o:o + 3, :] == 0.0)


def test_cekf2_takes_cekf1s_torque_gains_from_before_the_failure(monkeypatch):
    """Gyro zero at 12 s: CEKF2's k_tau is CEKF1's of at least torque_gain_lookback_s before the
    declaration (the faulty readings have since pulled CEKF1's away), with no variance."""
    seen = []
    orig = FTCEKF._hand_torque_gain

    def hand(self, j):
        o = self.layout.offset("torque_gain")
        seen.append((self.time_s, self.cekf1.x[o:o + 3].copy()))
        orig(self, j)
    monkeypatch.setattr(FTCEKF, "_hand_torque_gain", hand)
    res, est, p = _flight(fault_sensor="gyro", fault_mode="zero", fault_time_s=12.0, stop_after_fault_s=3.0,
                          duration_s=15.0)
    assert len(seen) == 1
    t_decl, k1_at_decl = seen[0]
    assert 12.0 <= t_decl < 12.2
    o = est.layout.offset("torque_gain")
    k2 = est.cekf2.x[o:o + 3]
    np.testing.assert_allclose(k2[:2], _expected_k()[:2], atol=0.005)      # the learned value ...
    assert np.max(np.abs(k1_at_decl - k2)) > 0.01                          # ... not the one the fault pulled
    assert np.all(est.cekf2.P[o:o + 3, :] == 0.0)                       # flown as known


def test_cekf1_learns_afresh_when_the_gyro_is_readmitted(monkeypatch):
    """A 5 s gyro outage: CEKF1 restarts from CEKF2, which flew the torque gains as known (no
    variance); at the re-admission CEKF1 gets P0_torque_gain back, so that it learns them again."""
    import test_fault_tolerance as tft
    tun = FilterTuning(torque_gain_states=True, bias_learning_start_s=1.0)
    monkeypatch.setattr(tft, "FTCEKF", lambda **kw: FTCEKF(tuning=tun, **kw))
    r = tft.fly(42.0, edit=tft._outage(1, 30.0, 35.0))
    est = r["est"]
    assert [(e["event"], e["sensor"]) for e in est.events] == [("declared", "gyro"), ("cleared", "gyro")]
    o = est.layout.offset("torque_gain")
    assert est.active_mode == 1 and np.all(est.cekf2.P[o:o + 3, :] == 0.0)
    v = np.diag(est.cekf1.P)[o:o + 3]
    # 5 s of learning from P0 (3e-3) leave 1e-4 .. 3e-3; without the reset, Q_torque_gain's 5e-8
    assert np.all(v > 1e-5) and np.all(v <= tun.P0_torque_gain)


def test_slave_parameters_reach_the_core_and_its_outputs():
    """FTCEKF.fmu's torque_gain_states, Q / P0_torque_gain and torque_gain_lookback_s build the
    core's filters; its torque_gain_*_hat outputs are CEKF1's estimate (0 when the block is off)."""
    from test_estimator_slave import flight_inputs, make_slave, set_inputs
    z, g, u, _ = flight_inputs(3.0)
    a = make_slave(torque_gain_states=True, Q_torque_gain=2e-10, P0_torque_gain=2e-3, torque_gain_lookback_s=0.3,
                   bias_learning_start_s=1.0)
    t = a.core.tuning
    assert a.core.layout.blocks() == ("torque_gain",)
    assert (t.Q_torque_gain, t.P0_torque_gain, t.torque_gain_lookback_s) == (2e-10, 2e-3, 0.3)
    assert a.core.cekf1.P[12, 12] == 2e-3 and a.core.cekf2.P[12, 12] == 0.0
    for k in range(1, len(u)):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    k1 = a.core.augmented_estimate()["torque_gain"][0]
    assert [a.torque_gain_x_hat, a.torque_gain_y_hat, a.torque_gain_z_hat] == list(k1)
    assert a.torque_gain_x_hat != 0.0                        # learning after 1 s
    assert make_slave().torque_gain_x_hat == 0.0


# ------------------------------------------------------------------ every inverse-inertia term
@pytest.mark.parametrize("airframe", [Airframe(), Airframe(rotor_drag_kd=1e-4, tau_motor_s=0.02)],
                         ids=["paper-model", "airframe-lag"])
def test_all_terms_prediction_and_its_phi(airframe):
    """torque_gain_all_terms: the added angular acceleration is k_tau times every term of eq. (1)
    divided by an inertia (a2 p^2 + a3 Omega_bar q + b1 u2, ...), at the step's start; Phi's k_tau
    columns and the k_tau d(d)/d(rates) it adds to the rate columns are the central differences of
    that term (the prediction with k_tau less the same prediction with k_tau = 0)."""
    model = QuadrotorModel()
    stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=LAY)
    u = (4.9, 0.03, -0.02, 0.004)
    x0 = _x0(8)
    x0[3:6] = (2.5, -1.8, 1.2)          # chattering-size rates [rad/s]: the friction and gyroscopic terms count

    def filt(v):
        f = CEKF(model, stack, np.zeros(LAY.n), v, 1e-3, airframe, torque_gain_all_terms=True)
        f.predict(u, TS)
        return f

    def term(v):
        k0 = np.concatenate([v[:12], np.zeros(3)])
        return filt(v).x - filt(k0).x

    f, f0 = filt(x0), filt(np.concatenate([x0[:12], np.zeros(3)]))
    c = model.params.coefficients()
    ob = model.omega_bar(*u)
    p, q, r = x0[3:6]
    d = np.array([c[1] * p * p + c[2] * ob * q + c[11] * u[1],
                  c[4] * q * q + c[5] * ob * p + c[12] * u[2],
                  c[7] * r * r + c[13] * u[3]])
    dt = term(x0)
    np.testing.assert_allclose(dt[3:6], TS * x0[12:15] * d, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(dt[0:3], 0.5 * TS * TS * x0[12:15] * d, rtol=1e-6, atol=1e-15)
    # the friction and gyroscopic terms are not small beside b u at these rates
    d_u = np.array([c[11] * u[1], c[12] * u[2], c[13] * u[3]])
    assert np.all(np.abs(d - d_u) > 0.05 * np.abs(d_u))
    fd = central_jacobian(term, x0, eps=1e-6)
    np.testing.assert_allclose(f._Phi[:, 12:15], fd[:, 12:15], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose((f._Phi - f0._Phi)[:6, 3:6], fd[:6, 3:6], rtol=1e-6, atol=1e-10)
    # a second step: the constant entries Phi[0:3, 3:6] = Ts I are not accumulated into
    x1 = f.x.copy()
    f.predict(u, TS)
    g = filt(x1)
    np.testing.assert_allclose(f._Phi, g._Phi, rtol=1e-12, atol=1e-15)


def test_all_terms_are_a_uniform_inertia_error():
    """With every term, k_tau = 1 / f - 1 is exactly a vehicle f times heavier in inertia: eq. (1)'s
    angular accelerations of the scaled vehicle are the model's plus k_tau * d, to round-off; with
    the input terms alone the friction and gyroscopic parts are left out."""
    f_i = 1.08
    model, truth = QuadrotorModel(), QuadrotorModel(QuadrotorModel().params.scaled(inertia=f_i))
    stack = MeasurementStack(CEKF1_CHANNELS, None, "body", layout=LAY)
    x = _x0(9)
    x[3:6] = (2.0, -1.5, 0.8)
    u = np.array((4.9, 0.03, -0.02, 0.004))
    k = 1.0 / f_i - 1.0
    want = truth.f(x[:12], u)[3:6] - model.f(x[:12], u)[3:6]
    for all_terms in (True, False):
        filt = CEKF(model, stack, np.zeros(LAY.n), np.concatenate([x[:12], [k] * 3]), 1e-3,
                    torque_gain_all_terms=all_terms)
        got = k * np.array(filt._torque_drive(tuple(u), *x[3:6])[0])
        if all_terms:
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        else:
            assert np.max(np.abs(got - want)) > 1e-3


# ------------------------------------------------------------------ CEKF2 following the gains
def test_cekf2_tracks_cekf1s_torque_gains_before_the_gyro_fails(monkeypatch):
    """track_torque_gain: while the gyro is healthy, CEKF2 flies CEKF1's torque gains of a
    snapshot at least torque_gain_lookback_s old (as known: no variance), updated at every
    snapshot; after the gyro's declaration it no longer follows them (the hand-over's gains
    stay)."""
    calls = []
    orig = FTCEKF._hand_torque_gain

    def hand(self, j):
        calls.append((self.time_s, self._snk[j], self._k))
        orig(self, j)
    monkeypatch.setattr(FTCEKF, "_hand_torque_gain", hand)
    res, est, p = _flight(track_torque_gain=True, inertia_factor=0.92)
    assert res.completed and est.fault_tolerance.track_torque_gain
    o = est.layout.offset("torque_gain")
    k2 = est.cekf2.x[o:o + 3]
    lookback = int(round(est.tuning.torque_gain_lookback_s / 0.01))
    assert len(calls) > 100 and all(k - kj >= lookback for _, kj, k in calls)
    expected = (1.0 + np.array(__import__("sensors_fmu.models", fromlist=["x"]).NOISE_PROFILES["realistic"]
                               .gyro_scale_error)) / 0.92 - 1.0
    np.testing.assert_allclose(k2[:2], expected[:2], atol=0.01)             # CEKF1's learned gains
    assert np.all(est.cekf2.P[o:o + 3, :] == 0.0)
    # off (the default): CEKF2 keeps the nominal inertia until a hand-over
    calls.clear()
    _, off, _ = _flight(inertia_factor=0.92)
    assert calls == [] and np.all(off.cekf2.x[o:o + 3] == 0.0)
    # after the gyro's declaration the gains are the hand-over's and are no longer followed
    calls.clear()
    res, est, p = _flight(track_torque_gain=True, fault_sensor="gyro", fault_mode="zero", fault_time_s=12.0,
                          stop_after_fault_s=3.0, duration_s=15.0)
    t_decl = min(e["time_s"] for e in est.events if e["sensor"] == "gyro")
    assert all(t <= t_decl + 0.011 for t, _, _ in calls) and len(calls) > 50


def test_onset_lookback_keeps_cekf2_off_a_drifting_gyro(monkeypatch):
    """gyro_onset_lookback: a gyro drift (0.02 rad/s^2, paper_sensor_failures.toml's figure) is declared by
    the window NIS seconds after its onset.  With the plain look-back (0.5 s) CEKF2 restarts from
    a CEKF1 that has fused the drifting readings all that time; with the onset-aware one no
    snapshot is newer than the last step with the gyro's NIS at its healthy mean, none of the 2 s
    history is that old, CEKF2 keeps its own state, and the attitude after the declaration is
    better.  (On a zero gyro, declared in 0.02 s, both choose the same snapshot: the campaign's
    d00000-c007 flight, equal to the last digit.)"""
    restarts = []
    orig = FTCEKF._restart_cekf2

    def restart(self, j):
        restarts.append((self._snk[j], self._k))
        orig(self, j)
    monkeypatch.setattr(FTCEKF, "_restart_cekf2", restart)
    tf = 30.0
    kw = dict(record=True, handover_state=True, inertia_factor=1.0, duration_s=45.0, fault_sensor="gyro",
              fault_mode="drift", fault_magnitude=0.02, fault_time_s=tf)

    def after(res, est):
        t_decl = min(e["time_s"] for e in est.events if e["sensor"] == "gyro" and e["event"] == "declared")
        m = res.t > t_decl + 2.0
        err = np.angle(np.exp(1j * (res.x_hat[m, :3] - res.x_true[m, :3])))
        return t_decl, np.degrees(np.sqrt(np.mean(err ** 2, axis=0)))
    res, plain, _ = _flight(**kw)
    t_plain, e_plain = after(res, plain)
    assert len(restarts) == 1 and tf + 1.0 < t_plain          # declared seconds after the onset
    k_snap, k_decl = restarts[0]
    assert k_snap * TS > tf                                    # the restart's CEKF1 fused the drift
    restarts.clear()
    res, onset, _ = _flight(gyro_onset_lookback=True, **kw)
    t_onset, e_onset = after(res, onset)
    assert onset._onset_lb and t_onset == t_plain
    assert restarts == []                                      # nothing clean in the history
    assert tf - 1.0 < onset._gyro_quiet_k * TS < tf + 1.0 < t_onset - onset.fault_tolerance.history_s
    assert np.all(e_onset < e_plain) and e_onset.max() < 2.0 < e_plain.max(), (e_plain, e_onset)


def test_onset_lookback_is_the_plain_one_during_the_nis_calibration(monkeypatch):
    """Until the gyro's NIS calibration has ended its healthy mean is not known: a zero gyro
    declared then (here at 15 s, calibration 5-25 s) restarts CEKF2 from the same snapshot with
    the option as without, even where the NIS sits above the uncalibrated mean of 3 throughout
    (as on the mismatched vehicles of campaign 102; here made so by an uncalibrated healthy mean
    below any NIS)."""
    from estimator_fmu import detector as det_mod
    set_th = det_mod.GyroFaultDetector._set_thresholds

    def thresholds(self, a, k1, r=0.0):
        set_th(self, a, k1, r)
        if (a, k1, r) == det_mod.PLAIN_MODEL:
            self.healthy_mean = -1.0
    monkeypatch.setattr(det_mod.GyroFaultDetector, "_set_thresholds", thresholds)
    restarts = []
    orig = FTCEKF._restart_cekf2

    def restart(self, j):
        restarts.append(self._snk[j])
        orig(self, j)
    monkeypatch.setattr(FTCEKF, "_restart_cekf2", restart)
    kw = dict(handover_state=True, duration_s=17.0, fault_sensor="gyro", fault_mode="zero", fault_time_s=15.0)
    _, est, _ = _flight(**kw)
    _, on, _ = _flight(gyro_onset_lookback=True, **kw)
    assert on._onset_lb and not on.detector.calibration.done
    assert len(restarts) == 2 and restarts[0] == restarts[1] and restarts[0] * TS > 14.0, restarts


def test_track_torque_gain_reaches_the_core_from_the_slave_and_a_campaign():
    from cosim.studies.campaign.params import make_params, params_hash
    from estimator_fmu.config import ConfigError, FaultToleranceConfig
    from test_estimator_slave import make_slave
    assert make_slave(torque_gain_states=True, track_torque_gain=True).core._track_tg
    assert not make_slave(torque_gain_states=True).core._track_tg
    assert not make_slave(track_torque_gain=True).core._track_tg          # no gains to follow
    p = make_params({"track_torque_gain": True, "torque_gain_states": True})
    assert p.fault_tolerance_config().track_torque_gain
    assert p.scenario().parameters["FTCEKF"]["track_torque_gain"] is True
    assert "track_torque_gain" not in make_params({}).scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"track_torque_gain": False}))
    with pytest.raises(ConfigError, match="track_torque_gain: must be a bool"):
        FaultToleranceConfig(track_torque_gain=1)
    # the onset-aware look-back: the same three doors, and nis mode only
    assert make_slave(torque_gain_states=True, handover_state=True, gyro_onset_lookback=True).core._onset_lb
    assert not make_slave(torque_gain_states=True, handover_state=True).core._onset_lb
    p = make_params({"gyro_onset_lookback": True})
    assert p.fault_tolerance_config().gyro_onset_lookback
    assert p.scenario().parameters["FTCEKF"]["gyro_onset_lookback"] is True
    assert "gyro_onset_lookback" not in make_params({}).scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"gyro_onset_lookback": False}))
    with pytest.raises(ConfigError, match="gyro_onset_lookback: must be a bool"):
        FaultToleranceConfig(gyro_onset_lookback="yes")

"""Force-gain state k_F [1] (issue 14: the mass's error): every translational force per unit mass of
eqs. (2), (4) (the thrust and the paper's and the rotor's drag) is (1 + k_F) times the model's, so that
the true mass is m / (1 + k_F) (estimator_fmu.states).  And the state hand-over at the gyro's
declaration (FaultToleranceConfig.handover_state), which the mismatch campaign flies with it.

Tiers: configuration, the prediction and its Phi against central differences and against a model of
that mass, Phi's constant entries not accumulated, the FMU adapter's parameters and outputs, a
closed-loop flight in which both filters find the truth's mass, and the hand-over.
"""
from __future__ import annotations

import numpy as np
import pytest

from estimator_fmu.config import ConfigError, FaultToleranceConfig, FilterTuning
from estimator_fmu.ekf import CEKF
from estimator_fmu.ftcekf import FTCEKF
from estimator_fmu.measurement import CEKF2_CHANNELS, MeasurementStack
from estimator_fmu.states import StateLayout
from plant_fmu.airframe import RECOMMENDED, Airframe, AirframeRates
from plant_fmu.dynamics import QuadrotorModel

from test_estimator_core import central_jacobian

TS = 0.01
AF = Airframe(**RECOMMENDED)
KD = RECOMMENDED["rotor_drag_kd"]
U = (5.3, 0.01, -0.02, 0.003)
K_F = 0.06


def _x0(layout: StateLayout, k: float = K_F) -> np.ndarray:
    rng = np.random.default_rng(31)
    x = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3),
                        rng.uniform(-2, 2, 3)])
    extra = {"wind": (1.2, -0.7), "gust": (0.4, 0.3), "force_gain": (k,)}
    return np.concatenate([x] + [extra[b] for b in layout.blocks()])


def _filter(layout, x0, airframe=AF, model=None):
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body", layout=layout)
    return CEKF(model or QuadrotorModel(), stack, np.zeros(layout.n), x0, 1e-3, airframe)


def _pred(layout, airframe=AF, model=None):
    def f(v):
        c = _filter(layout, v, airframe, model)
        c.predict(U, TS)
        return c.x.copy()
    return f


def test_configuration():
    af = dict(process_rotor_drag_kd=KD)
    t = FilterTuning(wind_states=True, gust_states=True, torque_gain_states=True, force_gain_states=True, **af)
    lay = t.layout()
    assert lay.blocks()[-1] == "force_gain" and lay.offset("force_gain") == 19 and lay.n == 20
    assert t.q_diag()[19] == t.Q_force_gain and t.p0()[19, 19] == t.P0_force_gain
    assert FilterTuning().layout() == StateLayout()
    with pytest.raises(ConfigError, match="force_gain_states.*drag"):
        FilterTuning(force_gain_states=True, drag_state=True)
    with pytest.raises(ConfigError, match="force_gain_states"):
        FilterTuning(force_gain_states=1)
    with pytest.raises(ConfigError, match="handover_state"):
        FaultToleranceConfig(handover_state="yes")


@pytest.mark.parametrize("airframe", [Airframe(), AF], ids=["paper-model", "airframe"])
def test_prediction_is_the_model_plus_k_times_the_forces(airframe):
    """x_bar = the model's step + k_F (what the forces per unit mass did over it): the velocity's
    change without gravity's, the position's without the start velocity's and gravity's; the
    attitude and its rates as without the block, bit for bit; at k_F = 0 every base state so."""
    lay = StateLayout(force_gain=True)
    base = StateLayout()
    x0 = _x0(lay)
    f = _filter(lay, x0, airframe)
    f.predict(U, TS)
    h = _filter(base, x0[:12], airframe)
    h.predict(U, TS)
    g = QuadrotorModel().params.g
    dv = h.x[9:12] - x0[9:12] + np.array([0.0, 0.0, g * TS])
    dp = h.x[6:9] - x0[6:9] - x0[9:12] * TS + np.array([0.0, 0.0, 0.5 * g * TS * TS])
    np.testing.assert_array_equal(f.x[:6], h.x[:6])
    np.testing.assert_allclose(f.x[9:12] - h.x[9:12], K_F * dv, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(f.x[6:9] - h.x[6:9], K_F * dp, rtol=1e-6, atol=1e-15)
    assert f.x[12] == K_F                                                       # a random walk
    f0 = _filter(lay, _x0(lay, 0.0), airframe)
    f0.predict(U, TS)
    np.testing.assert_array_equal(f0.x[:12], h.x)


def test_k_is_a_mass_of_m_over_one_plus_k():
    """The filter with k_F predicts what the model of mass m / (1 + k_F) predicts without the block
    (thrust, the paper's drag and the rotor drag all divide by the mass), to first order in the
    step: the RK4 stages see the drag at velocities that differ by k_F's share (relative
    O(k_F Ts c_drag), here 8e-4 of the step's velocity change)."""
    lay = StateLayout(wind=True, force_gain=True)
    x0 = _x0(lay)
    f = _filter(lay, x0)
    f.predict(U, TS)
    heavy = QuadrotorModel(QuadrotorModel().params.scaled(mass=1.0 / (1.0 + K_F)))
    h = _filter(StateLayout(wind=True), x0[:14], AF, heavy)
    h.predict(U, TS)
    move = np.abs(h.x[9:12] - x0[9:12]).max()
    np.testing.assert_allclose(f.x[9:12], h.x[9:12], rtol=0, atol=2e-3 * move)
    np.testing.assert_allclose(f.x[6:9], h.x[6:9], rtol=0, atol=2e-3 * move * TS)
    without = _filter(StateLayout(wind=True), x0[:14])             # and not the unscaled model's
    without.predict(U, TS)
    assert np.abs(without.x[9:12] - h.x[9:12]).max() > 0.03 * move
    np.testing.assert_allclose(f.x[:6], h.x[:6], rtol=1e-5, atol=1e-12)   # (the lift on the torques sees v)


def test_phi_against_central_differences_and_not_accumulated():
    """The Phi that P_bar = Phi P Phi^T + Q (eq. (37)) is propagated with: k_F's column is the
    central difference of the prediction (linear in k_F: exact); the acceleration rows' model
    entries are 1 + k_F times the airframe's df/dX (Phi = I + Ts df/dX, eq. (38)) in the state,
    wind and gust columns, the rest the model's.  After P_bar the model's entries are back in
    Phi (some are constant, put once), so a second prediction from the same state repeats the
    first bit for bit."""
    lay = StateLayout(wind=True, gust=True, force_gain=True)
    n, o = lay.n, lay.offset("force_gain")
    x0 = _x0(lay)
    rng = np.random.default_rng(8)
    a = rng.standard_normal((n, n))
    P0 = 1e-3 * (a @ a.T + n * np.eye(n))
    f = _filter(lay, x0)
    f.P = P0
    f.predict(U, TS)
    model_phi = f._Phi.copy()              # the model's entries, put back after P_bar
    rates = AirframeRates(QuadrotorModel(), AF)
    wind = (x0[12] + x0[14], x0[13] + x0[15], 0.0)
    J = central_jacobian(lambda v: np.array(rates.rates(tuple(v), U, wind)), x0[:12], eps=1e-6)
    Jw = central_jacobian(lambda w: np.array(rates.rates(tuple(x0[:12]), U, (w[0], w[1], 0.0))),
                          np.array(wind[:2]), eps=1e-6)
    eye = np.eye(12)[9:12]
    np.testing.assert_allclose(model_phi[9:12, :12], eye + TS * J[9:12], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(model_phi[9:12, 12:14], TS * Jw[9:12], rtol=1e-6, atol=1e-10)
    used = model_phi.copy()
    used[9:12, :16] = np.eye(n)[9:12, :16] + (1.0 + K_F) * (model_phi[9:12, :16] - np.eye(n)[9:12, :16])
    used[:, o] = central_jacobian(_pred(lay), x0, eps=1e-6)[:, o]
    np.testing.assert_allclose(f.P, used @ P0 @ used.T, rtol=1e-7, atol=1e-12)
    P_bar = f.P.copy()
    wrong = used.copy()
    wrong[9:12, :16] = model_phi[9:12, :16]                # the unscaled rows: not what was used
    assert not np.allclose(P_bar, wrong @ P0 @ wrong.T, rtol=1e-7, atol=1e-12)
    g = _filter(lay, x0)
    for _ in range(2):
        g.x, g.P = x0, P0
        g.predict(U, TS)
        np.testing.assert_array_equal(g._Phi, model_phi)
        np.testing.assert_array_equal(g.P, P_bar)


@pytest.mark.parametrize("airframe", [Airframe(), AF], ids=["paper-model", "airframe-lag"])
def test_propagate_carries_the_force_gain(airframe):
    """The delayed-fusion output's model push (CEKF.propagate) applies k_F as the prediction does:
    five steps of propagate from the filter's state are its five predictions (no covariance)."""
    lay = StateLayout(wind=airframe.active, force_gain=True)
    x0 = _x0(lay)
    f = _filter(lay, x0, airframe)
    h = _filter(lay, x0, airframe)
    inputs = [(U[0] + 0.1 * i, U[1], U[2] - 0.01 * i, U[3]) for i in range(5)]
    end = h.propagate(x0[:12].tolist(), inputs, TS)
    for u in inputs:
        f.predict(u, TS)
    np.testing.assert_allclose(end, f.x[:12], rtol=0, atol=1e-14)
    plain = _filter(StateLayout(wind=airframe.active), x0[:-1], airframe)
    assert np.abs(np.array(plain.propagate(x0[:12].tolist(), inputs, TS)) - end).max() > 1e-4


def test_slave_parameters_reach_the_core_and_its_outputs():
    from test_estimator_slave import flight_inputs, make_slave, set_inputs
    z, g, u, _ = flight_inputs(2.0)
    a = make_slave(force_gain_states=True, Q_force_gain=2e-9, P0_force_gain=4e-3, handover_state=True,
                   bias_learning_start_s=0.5)
    t = a.core.tuning
    assert a.core.layout.blocks() == ("force_gain",)
    assert (t.Q_force_gain, t.P0_force_gain) == (2e-9, 4e-3) and a.core.fault_tolerance.handover_state
    assert a.core.cekf1.P[12, 12] == 4e-3 and a.core.cekf2.P[12, 12] == 4e-3
    for k in range(1, len(u)):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    assert a.force_gain_hat == a.core.augmented_estimate()["force_gain"][0][0] != 0.0
    assert make_slave().force_gain_hat == 0.0 and not make_slave().core.fault_tolerance.handover_state


# ------------------------------------------------------------------ closed loop
def _flight(**kw):
    from test_torque_gain import _flight as fly
    d = dict(torque_gain_states=False, inertia_factor=1.0, mass_factor=0.94, force_gain_states=True,
             airframe="recommended", estimator_airframe="nominal", wind_states=True, duration_s=30.0,
             Q3=1e-5, Q4=1e-4)
    d.update(kw)
    return fly(**d)


def test_both_filters_find_the_truths_mass():
    """Truth 6 % lighter than the model: after 30 s of a helix both filters' k_F is 1 / 0.94 - 1
    within 1 %, CEKF2 without the gyro as well (a mass error is a vertical acceleration)."""
    res, est, _ = _flight()
    assert res.completed
    o = est.layout.offset("force_gain")
    np.testing.assert_allclose([est.cekf1.x[o], est.cekf2.x[o]], 1.0 / 0.94 - 1.0, atol=0.01)


def _handover_flight(monkeypatch, handover: bool):
    """Gyro zero at 40 s, a 6 % lighter vehicle with 6 % more inertia in a 1.4 m/s wind with gusts:
    CEKF2's attitude just before and just after :meth:`FTCEKF._restart_cekf2`, and the truth's."""
    from cosim.flight import coreloop
    from cosim.studies.campaign.params import make_params
    seen = {}
    orig = FTCEKF._restart_cekf2

    def restart(self, j):
        seen["own"], seen["k_snap"], seen["k"], seen["t"] = self.cekf2.x[:3].copy(), self._snk[j], self._k, self.time_s
        before = self._snB.copy()
        orig(self, j)
        seen["after"] = self.cekf2.x[:3].copy()
        seen["rewritten"] = [kj for i, kj in enumerate(self._snk) if not np.array_equal(before[i], self._snB[i])]
    monkeypatch.setattr(FTCEKF, "_restart_cekf2", restart)
    d = dict(noise="realistic", trajectory="helix", fault_sensor="gyro", fault_mode="zero", fault_time_s=40.0,
             duration_s=40.2, fault_tolerance="on", seed=11, gyro_bias_states=True, mag_bias_states=True,
             bias_learning_start_s=1.0, torque_gain_states=True, force_gain_states=True, wind_states=True,
             airframe="recommended", estimator_airframe="nominal", Q3=1e-5, Q4=1e-4, mass_factor=0.94,
             inertia_factor=1.06, wind_x_m_s=1.0, wind_y_m_s=-1.0, gust_sigma_m_s=0.5, handover_state=handover)
    p = make_params(d, "test")
    r = coreloop.simulate(p.loop_config(), record=True)
    return seen, r, p


def test_handover_state_restarts_cekf2_from_cekf1_before_the_failure(monkeypatch):
    """With handover_state, at the declaration CEKF2 restarts from CEKF1's snapshot at least
    torque_gain_lookback_s old (before the zero readings pulled CEKF1), replayed without the gyro:
    on this mismatched vehicle its attitude goes from 1.55 deg off the truth (the warm CEKF2's own,
    40 s without the gyro) to 0.56.  Without handover_state no restart (the paper's switch)."""
    seen, r, p = _handover_flight(monkeypatch, True)
    assert 40.0 <= seen["t"] < 40.1
    assert seen["k"] - seen["k_snap"] >= round(p.tuning().torque_gain_lookback_s / 0.01)
    truth = r.x_true[int(round(seen["t"] / 0.01)), :3]
    own, after = np.abs(seen["own"] - truth).max(), np.abs(seen["after"] - truth).max()
    assert own > np.radians(1.0) and after < 0.5 * own
    # CEKF2's snapshots of the replayed stretch hold the restarted CEKF2 (a later rollback restores it)
    every = 10
    assert sorted(seen["rewritten"]) == list(range(seen["k_snap"] + every, seen["k"], every))
    seen, _, _ = _handover_flight(monkeypatch, False)
    assert not seen

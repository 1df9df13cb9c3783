"""Gust states g = (g_x, g_y) [m/s] (issue 14: wind gusts): first-order Gauss-Markov gusts on top
of the random-walk wind states, g_{k+1} = exp(-Ts / tau) g_k + w_k, the process model's drag seeing
the air velocity xi - (w + g) (estimator_fmu.states).

Tiers: configuration (the block needs the wind states, off by default), the prediction and its Phi
columns against central differences, the decay, and the FMU adapter's parameters and outputs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from estimator_fmu.config import ConfigError, FilterTuning
from estimator_fmu.ekf import CEKF
from estimator_fmu.measurement import CEKF2_CHANNELS, MeasurementStack
from estimator_fmu.states import StateLayout
from plant_fmu.airframe import RECOMMENDED, Airframe
from plant_fmu.dynamics import QuadrotorModel

from test_estimator_core import central_jacobian

TS = 0.01
LAY = StateLayout(wind=True, gust=True)
AF = Airframe(**RECOMMENDED)
KD = RECOMMENDED["rotor_drag_kd"]
U = (4.9, 0.01, -0.02, 0.003)


def _x0() -> np.ndarray:
    rng = np.random.default_rng(21)
    x = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3),
                        rng.uniform(-2, 2, 3)])
    return np.concatenate([x, (1.2, -0.7), (0.4, 0.3)])          # wind, gust [m/s]


def _filter(x0, tau_s=2.0):
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body", layout=LAY)
    return CEKF(QuadrotorModel(), stack, np.zeros(LAY.n), x0, 1e-3, AF, gust_tau_s=tau_s)


def test_configuration():
    assert FilterTuning().layout() == StateLayout()
    af = dict(process_rotor_drag_kd=KD)
    t = FilterTuning(wind_states=True, gust_states=True, torque_gain_states=True, **af)
    lay = t.layout()
    assert lay.blocks() == ("wind", "torque_gain", "gust") and lay.offset("gust") == 17 and lay.n == 19
    assert t.q_diag()[17:].tolist() == [t.Q_gust] * 2 and np.diag(t.p0())[17:].tolist() == [t.P0_gust] * 2
    with pytest.raises(ConfigError, match="gust_states.*wind_states"):
        FilterTuning(gust_states=True, **af)
    with pytest.raises(ConfigError, match="gust_state_tau_s"):
        FilterTuning(wind_states=True, gust_states=True, gust_state_tau_s=0.0, **af)


def test_the_drag_sees_wind_plus_gust_and_the_gust_decays():
    """The 12 base states predicted with (w, g) are those predicted with (w + g, 0); the gust decays
    by exp(-Ts / tau) per step, the wind stays (a random walk)."""
    x0 = _x0()
    f = _filter(x0)
    f.predict(U, TS)
    y0 = x0.copy()
    y0[12:14] += y0[14:16]
    y0[14:16] = 0.0
    h = _filter(y0)
    h.predict(U, TS)
    np.testing.assert_allclose(f.x[:12], h.x[:12], rtol=0, atol=1e-14)
    assert not np.allclose(f.x[:12], _pred(np.concatenate([x0[:14], (0.0, 0.0)]))[:12], atol=1e-9)
    np.testing.assert_array_equal(f.x[12:14], x0[12:14])
    np.testing.assert_allclose(f.x[14:16], x0[14:16] * math.exp(-TS / 2.0), rtol=1e-15)
    f5 = _filter(x0, tau_s=5.0)
    f5.predict(U, TS)
    np.testing.assert_allclose(f5.x[14:16], x0[14:16] * math.exp(-TS / 5.0), rtol=1e-15)


def _pred(v):
    f = _filter(v)
    f.predict(U, TS)
    return f.x.copy()


def test_phi_gust_columns_are_the_central_differences():
    """Phi's gust columns: the wind's (the drag depends on w + g) in the dynamics rows, exp(-Ts / tau)
    on the gust's own diagonal; central differences of the airframe's rates in the wind
    (Phi = I + Ts df/dX, eq. (38): compared with the RK4 step's differences at Ts's order)."""
    x0 = _x0()
    f = _filter(x0)
    f.predict(U, TS)
    Phi = f._Phi
    np.testing.assert_array_equal(Phi[:12, 14:16], Phi[:12, 12:14])
    assert np.any(Phi[9:12, 14:16] != 0.0)
    np.testing.assert_array_equal(Phi[14:16, 14:16], math.exp(-TS / 2.0) * np.eye(2))
    np.testing.assert_array_equal(Phi[14:16, :14], 0.0)
    # against the airframe's continuous rates f(X, U, wind): Phi = I + Ts df/dX (eq. (38)), so
    # the gust columns are Ts df/d(wind) at the air velocity xi - (w + g)
    from plant_fmu.airframe import AirframeRates
    rates = AirframeRates(QuadrotorModel(), AF)
    w = x0[12:14] + x0[14:16]
    fd = central_jacobian(lambda v: np.array(rates.rates(tuple(x0[:12]), U, (v[0], v[1], 0.0))), w, eps=1e-6)
    np.testing.assert_allclose(Phi[:12, 14:16], TS * fd, rtol=1e-6, atol=1e-12)
    fd_own = central_jacobian(_pred, x0, eps=1e-6)[14:16, 14:16]
    np.testing.assert_allclose(Phi[14:16, 14:16], fd_own, rtol=1e-8)


def test_slave_parameters_reach_the_core_and_its_outputs():
    from test_estimator_slave import flight_inputs, make_slave, set_inputs
    z, g, u, _ = flight_inputs(2.0)
    a = make_slave(wind_states=True, gust_states=True, Q_gust=2e-3, P0_gust=0.2, gust_state_tau_s=3.0,
                   process_rotor_drag_kd=KD, bias_learning_start_s=0.5)
    t = a.core.tuning
    assert a.core.layout.blocks() == ("wind", "gust")
    assert (t.Q_gust, t.P0_gust, t.gust_state_tau_s) == (2e-3, 0.2, 3.0)
    assert a.core.cekf1.gust_tau_s == 3.0 and a.core.cekf2.P[14, 14] == 0.2
    for k in range(1, len(u)):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    gx = a.core.augmented_estimate()["gust"][0]
    assert [a.gust_x_hat, a.gust_y_hat] == list(gx) and a.gust_x_hat != 0.0
    assert make_slave().gust_x_hat == 0.0

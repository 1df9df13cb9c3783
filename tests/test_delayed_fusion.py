"""Delayed fusion (issue 14 item 3): estimator_fmu.delay.DelayedFusion runs the FTCEKF core on a
horizon delayed by the largest latency and fuses each reading at its time of validity."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from estimator_fmu.delay import DelayedFusion
from estimator_fmu.ftcekf import FTCEKF
from sensors_fmu.faults import FaultSpec
from estimator_fmu.slave import FTCEKF as FTCEKFSlave
from test_estimator_slave import flight_inputs, make_slave, set_inputs

TS = 0.01


def _split(z):
    return z[0:3], z[3:6], z[6:9], z[9:12]


@pytest.mark.parametrize("li,lg", [(0, 0), (1, 1), (0, 3), (2, 5)])
def test_delayed_readings_fused_at_their_time_equal_undelayed_fusion(li, lg):
    """Readings delivered late by (li, lg) steps: the delayed core after n steps is bit for bit the
    undelayed core after n - D steps on the same readings, and the output is its estimate
    propagated over the inputs of the last D steps.  With both latencies 0 the wrapper is the
    undelayed core, bit for bit (issue 14: the delayed path equals undelayed fusion at latency 0)."""
    z, g, u, _ = flight_inputs(6.5, faults=(FaultSpec("gyro", "zero", t_fault_s=6.0),))
    n = len(z)
    d = max(li, lg)
    ref, wrapped = FTCEKF(), DelayedFusion(FTCEKF(), li, lg)
    # the reference one step at a time beside the wrapper, keeping only its last d + 1 states
    # (a state is ~250 kB: all of them would take hundreds of MB)
    ref_states = deque(maxlen=d + 1)
    for k in range(1, n):
        m, gy, p, v = _split(z[k])
        ref.step(m, gy, p, v, g[k], u[k], TS)
        ref_states.append(ref.get_state())
        ki, kg = k - li, k - lg                     # validity of what arrives at step k
        m, gy = (_split(z[ki])[:2] if ki >= 1 else ((np.nan,) * 3, (np.nan,) * 3))
        p, v = (_split(z[kg])[2:] if kg >= 1 else ((np.nan,) * 3, (np.nan,) * 3))
        wrapped.step(m, gy, p, v, g[kg] if kg >= 1 else False, u[k], TS)
        if k > d:
            assert wrapped.core.get_state() == ref_states[0], k      # the reference after k - d steps
    # the fault (gyro zero at 6.0 s, after arming) is declared at the same validity time
    ref_at = FTCEKF()
    ref_at.set_state(ref_states[0])
    assert wrapped.detection_time_s == ref_at.detection_time_s is not None
    # output = the horizon estimate propagated on the model over the last d inputs
    s = wrapped.core.x_hat.tolist()
    for uk in u[n - d:]:
        s = wrapped.core.model.rk4_tuple(s, uk, TS, 1)
    np.testing.assert_allclose(wrapped.x_hat, s, rtol=0, atol=0)


def test_slave_without_latency_is_the_core_and_with_it_the_wrapper():
    assert isinstance(make_slave().core, FTCEKF)
    s = make_slave(latency_imu_steps=1, latency_gps_steps=1)
    assert isinstance(s.core, DelayedFusion) and s.core.delay_steps == 1


def test_slave_state_round_trip_with_latency():
    z, g, u, _ = flight_inputs(1.0)
    a = make_slave(latency_imu_steps=2, latency_gps_steps=4)
    for k in range(1, 50):
        set_inputs(a, z[k], g[k], u[k])
        assert a.do_step((k - 1) * TS, TS)
    blob = a._fmu_state_to_bytes(a._get_fmu_state())
    b = make_slave(latency_imu_steps=2, latency_gps_steps=4)
    b._set_fmu_state(FTCEKFSlave._fmu_state_from_bytes(blob))
    for k in range(50, 80):
        for s in (a, b):
            set_inputs(s, z[k], g[k], u[k])
            assert s.do_step((k - 1) * TS, TS)
    assert a.get_internal_state() == b.get_internal_state()
    w = DelayedFusion(FTCEKF(), 1, 4)
    with pytest.raises(ValueError, match="latencies"):
        w.set_state(a.core.get_state())


def test_bad_latency_is_refused():
    with pytest.raises(ValueError, match="latency_gps_steps"):
        DelayedFusion(FTCEKF(), 0, -1)
    w = DelayedFusion(FTCEKF(), 1, 1)
    with pytest.raises(ValueError, match="n_predict"):
        w.step((0,) * 3, (0,) * 3, (0,) * 3, (0,) * 3, False, (5.0, 0, 0, 0), TS, n_predict=2)


def test_jacobi_scenario_sets_the_latency():
    from cosim.flight.scenarios import load_scenario
    from estimator_fmu.delay import JACOBI_LATENCY_STEPS
    gs = load_scenario("paper-s2").fmu_parameters()["FTCEKF"]
    assert "latency_imu_steps" not in gs and "latency_gps_steps" not in gs
    ja = load_scenario("paper-s2", {"algorithm": "jacobi"}).fmu_parameters()["FTCEKF"]
    assert ja["latency_imu_steps"] == ja["latency_gps_steps"] == JACOBI_LATENCY_STEPS == 2


@pytest.mark.slow
def test_jacobi_with_latency_within_ten_percent_of_gauss_seidel(fmu_dir, tmp_path):
    """Issue 14: in Jacobi order FTCEKF.fmu gets readings late; fused at their time of validity the
    nominal accuracy over [3, 30] s is within 10 % of Gauss-Seidel's (measured 1-2 %), against
    three to eight times worse without (measured 1.68 / 1.23 / 4.77 deg)."""
    from dataclasses import replace
    from cosim.flight.runner import run_scenario
    from cosim.flight.scenarios import load_scenario
    base = load_scenario("paper-s2", {"stop_time_s": 30.0})

    def rmse(scn, name):
        s = run_scenario(scn, tmp_path / name, fmu_dir, progress=False, fsync=False)
        w = s["rmse_deg"]["[3,30]"]
        return [w["roll"], w["pitch"], w["yaw"]]

    gs = rmse(base, "gs")
    ja = rmse(replace(base, algorithm="jacobi"), "ja")
    raw = rmse(replace(base, algorithm="jacobi", parameters={"FTCEKF": {"latency_imu_steps": 0,
                                                                         "latency_gps_steps": 0}}), "raw")
    for a, b, c in zip(ja, gs, raw):
        assert a <= 1.10 * b, (ja, gs)
        assert c > 2.0 * b, (raw, gs)

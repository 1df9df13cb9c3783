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
    assert isinstance(s.core, DelayedFusion) and s.core.delay_steps == 1 and not s.core.output_correction
    assert make_slave(latency_gps_steps=10, output_correction=True).core.output_correction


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


def _fly_delayed(wrapped, z, g, u, li, lg, n, on_step=None):
    """Feed ``wrapped`` the readings of ``flight_inputs`` late by (li, lg) steps, as in the test above."""
    for k in range(1, n):
        ki, kg = k - li, k - lg
        m, gy = (_split(z[ki])[:2] if ki >= 1 else ((np.nan,) * 3, (np.nan,) * 3))
        p, v = (_split(z[kg])[2:] if kg >= 1 else ((np.nan,) * 3, (np.nan,) * 3))
        wrapped.step(m, gy, p, v, g[kg] if kg >= 1 else False, u[k], TS)
        if on_step is not None:
            on_step(k, wrapped)


def _stuck_declaration_step(zg, li, det):
    """The step at which a stuck check with the detector's run lengths, persistence and arming,
    run on the gyro readings as they arrive (latency li), declares: written out here on its own."""
    cfg = det.config
    last, run, consec = [None] * 3, [0] * 3, 0
    for k in range(1, len(zg) + li):
        j = k - li
        if j < 1:
            continue
        for i in range(3):
            v = zg[j][i]
            run[i] = run[i] + 1 if v == last[i] else 1
            last[i] = v
        if j * TS < cfg.arming_delay_s - 1e-9:
            continue
        failing = (max(run) >= det.stuck_count or (det.joint_stuck_count and min(run) >= det.joint_stuck_count)
                   or not np.all(np.isfinite(zg[j])))
        consec = consec + 1 if failing else 0
        if consec >= cfg.persistence:
            return k
    return None


@pytest.mark.parametrize("mode", ["zero", "stuck", "nan"])
def test_arrival_watch_declares_a_total_gyro_failure_as_its_readings_arrive(mode):
    """With the GPS 10 steps late and the gyro on time the core runs 10 steps behind.  The arrival
    watch (the detector's stuck check on each gyro reading as it comes) raises the fault flag at
    the step an undelayed stuck check would, 10 steps before the core sees the readings; it
    changes nothing of the core's estimate; events and detection_known_s are on flight time."""
    li, lg = 0, 10
    z, g, u, _ = flight_inputs(6.5, faults=(FaultSpec("gyro", mode, t_fault_s=6.0),))
    n = len(z)
    plain = DelayedFusion(FTCEKF(), li, lg)
    plain._watch = False                    # the same wrapper without the watch
    _fly_delayed(plain, z, g, u, li, lg, n)
    wrapped = DelayedFusion(FTCEKF(), li, lg)
    assert wrapped._watch
    flags = {}
    _fly_delayed(wrapped, z, g, u, li, lg, n,
                 lambda k, w: flags.setdefault("watch", k) if w.fault_flag and not w.core.fault_flag else None)
    assert wrapped.core.get_state() == plain.core.get_state()            # the estimate is untouched
    np.testing.assert_array_equal(wrapped.x_hat, plain.x_hat)
    k_w = _stuck_declaration_step(z[:, 3:6], li, wrapped.core.detector)
    assert k_w is not None and flags["watch"] == k_w
    assert wrapped.detection_known_s == k_w * TS                          # flight time
    assert wrapped.detection_known_s < plain.detection_known_s             # earlier than the core alone
    assert plain.detection_known_s == pytest.approx(plain.detection_time_s + 10 * TS, abs=1e-12)  # D steps late
    assert 6.0 <= wrapped.detection_known_s < 6.0 + 0.1
    ev = wrapped.events
    assert [e["known_s"] for e in ev] == sorted(e["known_s"] for e in ev)
    arrival = [e for e in ev if e.get("at") == "arrival"]
    assert len(arrival) == 1 and arrival[0]["sensor"] == "gyro" and arrival[0]["known_s"] == k_w * TS
    assert arrival[0]["test"] == ("nonfinite" if mode == "nan" else "stuck")
    assert arrival[0]["time_s"] == (k_w - li) * TS
    core_gyro = [e for e in ev if e["sensor"] == "gyro" and e.get("at") != "arrival" and e["event"] == "declared"]
    assert core_gyro and all(abs(e["known_s"] - e["time_s"] - 10 * TS) < 1e-12 for e in core_gyro)


def test_arrival_watch_state_round_trip_and_reset():
    """Its state survives get_state / set_state mid-flight; when the core re-admits the gyro the
    watch starts afresh; with no lead over the core (li == lg) there is no watch."""
    li, lg = 0, 10
    z, g, u, _ = flight_inputs(6.5, faults=(FaultSpec("gyro", "stuck", t_fault_s=6.0),))
    n = len(z)
    a = DelayedFusion(FTCEKF(), li, lg)
    saved = {}
    _fly_delayed(a, z, g, u, li, lg, n,
                 lambda k, w: saved.setdefault("s", (k, w.get_state())) if w.fault_flag else None)
    k0, st = saved["s"]
    assert a.core.fault_flag and st["watch"]["early"] is not None and not st["core"]["detector"]["fault_flag"]
    b = DelayedFusion(FTCEKF(), li, lg)
    b.set_state(st)
    for k in range(k0 + 1, n):
        m, gy = _split(z[k - li])[:2]
        p, v = _split(z[k - lg])[2:]
        b.step(m, gy, p, v, g[k - lg], u[k], TS)
    assert b.get_state() == a.get_state() and b.events == a.events
    # the core re-admits the gyro (its detector reset): the watch is reset at the next step
    a.core.detector.reset()
    m, gy = _split(z[n - 1])[:2]
    p, v = _split(z[n - 1 - lg])[2:]
    a.step(m, gy, p, v, False, u[n - 1], TS)
    assert a._early is None and a.detection_known_s is None
    assert [e for e in a.events if e.get("at") == "arrival"]     # its declaration stays on record
    assert not DelayedFusion(FTCEKF(), 2, 2)._watch
    assert not DelayedFusion(FTCEKF(), 3, 1)._watch


def test_slave_outputs_the_flight_time_of_the_declaration():
    """FTCEKF.fmu's detection_known_s: the time fault_flag went up; detection_time_s the validity
    time of the reading that showed it; equal without a latency."""
    z, g, u, _ = flight_inputs(6.3, faults=(FaultSpec("gyro", "stuck", t_fault_s=6.0),))
    for li, lg in ((0, 0), (0, 10)):
        s = make_slave(latency_imu_steps=li, latency_gps_steps=lg)
        rose = None
        for k in range(1, len(z)):
            set_inputs(s, z[k], g[k], u[k])
            assert s.do_step((k - 1) * TS, TS)
            if s.fault_flag and rose is None:
                rose = k * TS
        assert rose is not None and s.detection_known_s == pytest.approx(rose, abs=1e-9)
        if lg == 0:
            assert s.detection_known_s == s.detection_time_s
        else:
            assert s.detection_time_s == pytest.approx(s.detection_known_s - li * TS, abs=1e-9)


@pytest.mark.parametrize("li", [0, 2])
def test_output_correction_uses_each_reading_from_its_arrival_and_never_touches_the_core(li):
    """output_correction: a gyro reading valid at step j (arriving at j + li) changes the output
    from the step it arrives, while the horizon (10 steps behind) has not reached it, and the core
    not at all; before it arrives the outputs are equal.  Its state survives a round trip."""
    lg, j = 10, 530                                    # after the arming (5 s): the corrector is on
    z, g, u, _ = flight_inputs(5.6)
    zb = z.copy()
    zb[j, 3] += 0.05                                   # the gyro's x reading valid at j [rad/s]
    n = len(z)
    a, b = DelayedFusion(FTCEKF(), li, lg, True), DelayedFusion(FTCEKF(), li, lg, True)
    plain = DelayedFusion(FTCEKF(), li, lg)
    assert a.output_correction and not plain.output_correction
    seen = {}

    def watch(k, w):
        if w is b:
            seen[k] = (w.x_hat.copy(), w.core.get_state())
    outs = {}
    _fly_delayed(a, z, g, u, li, lg, j + li + 3, lambda k, w: outs.setdefault(k, (w.x_hat.copy(), w.core.get_state())))
    _fly_delayed(b, zb, g, u, li, lg, j + li + 3, watch)
    _fly_delayed(plain, z, g, u, li, lg, j + li + 3)
    for k in range(j + li - 3, j + li + 3):
        same_out = np.array_equal(outs[k][0], seen[k][0])
        assert same_out == (k < j + li), k
        assert outs[k][1] == seen[k][1], k            # the core: the horizon has not reached j
    assert a.core.get_state() == plain.core.get_state()
    assert not np.array_equal(a.x_hat, plain.x_hat)
    # round trip of the wrapper with its gain
    c = DelayedFusion(FTCEKF(), li, lg, True)
    c.set_state(a.get_state())
    for w in (a, c):
        _fly_delayed_from(w, z, g, u, li, lg, j + li + 3, j + li + 20)
    np.testing.assert_array_equal(a.x_hat, c.x_hat)
    assert a.get_state() == c.get_state()
    assert not DelayedFusion(FTCEKF(), 3, 3, True).output_correction      # nothing arrives ahead
    # before the arming the push is the model's: the filters still converge from X0
    early = [k for k in outs if k < 400]
    assert early and all(np.array_equal(outs[k][0], _plain_outputs(z, g, u, li, lg)[k]) for k in early[-3:])


def _plain_outputs(z, g, u, li, lg, cache={}):
    key = (li, lg)
    if key not in cache:
        w, out = DelayedFusion(FTCEKF(), li, lg), {}
        _fly_delayed(w, z, g, u, li, lg, 400, lambda k, w: out.__setitem__(k, w.x_hat.copy()))
        cache[key] = out
    return cache[key]


def _fly_delayed_from(w, z, g, u, li, lg, k0, k1):
    for k in range(k0, k1):
        m, gy = _split(z[k - li])[:2]
        p, v = _split(z[k - lg])[2:]
        w.step(m, gy, p, v, g[k - lg], u[k], TS)


def test_output_correction_stops_when_the_gyro_is_declared():
    """Once the gyro is declared (here by the arrival watch, before the horizon reaches the
    failure) the push is the model's alone: the corrected output equals the plain one."""
    li, lg = 0, 10
    z, g, u, _ = flight_inputs(6.3, faults=(FaultSpec("gyro", "stuck", t_fault_s=6.0),))
    n = len(z)
    outs = {}
    for oc in (False, True):
        w = DelayedFusion(FTCEKF(), li, lg, oc)
        _fly_delayed(w, z, g, u, li, lg, n, lambda k, w: outs.setdefault(oc, {}).__setitem__(
            k, (w.x_hat.copy(), w.fault_flag)))
    rose = min(k for k, (_, f) in outs[True].items() if f)
    assert rose < n - 5
    for k in range(rose - 3, n):
        same = np.array_equal(outs[True][k][0], outs[False][k][0])
        assert same == (k >= rose), k


@pytest.mark.parametrize("where", ["watch", "x_out", "core"])
def test_set_state_is_all_or_nothing(where):
    """A state dict that cannot be read is refused with the field named, and the estimator is left
    exactly as it was (no half-restored buffers), the core included."""
    import copy
    li, lg = 0, 10
    z, g, u, _ = flight_inputs(2.0)
    a = DelayedFusion(FTCEKF(), li, lg)
    _fly_delayed(a, z, g, u, li, lg, 150)
    good = a.get_state()
    b = DelayedFusion(FTCEKF(), li, lg)
    _fly_delayed(b, z, g, u, li, lg, 60)
    before = copy.deepcopy(b.get_state())
    bad = copy.deepcopy(good)
    if where == "watch":
        bad["watch"]["run"] = [1, "x", 2]
    elif where == "x_out":
        bad["x_out"] = bad["x_out"][:5]
    else:
        bad["core"]["detector"] = {"nonsense": 1}    # the filters' parts readable, the detector's not
    with pytest.raises((ValueError, KeyError, TypeError), match=None if where == "core" else where):
        b.set_state(bad)
    assert b.get_state() == before
    b.set_state(good)
    assert b.get_state() == good

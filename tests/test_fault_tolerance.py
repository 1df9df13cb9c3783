"""Every-sensor fault tolerance on the cores (docs/fault-tolerance.md): detection and
isolation per sensor, reconfiguration without the fault in the output, dead reckoning,
recovery with hysteresis, a dying filter handed over, a statistic that cannot be
computed failing its test, state save/restore in the middle of a reconfiguration.

Flights: PlantCore + SensorSuite ("paper" noise) + FTCEKF + the SMC controller on the
*estimate* (closed loop, as a user flies it), Table 3 helix, 0.01 s steps.  A test
that needs a fault the sensor suite cannot make (an outage that ends) edits the
readings between the sensors and the estimator.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller_fmu.smc import SMCController
from plant_fmu.plant import PlantCore
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FaultSpec

from estimator_fmu.config import (DetectorConfig, FaultToleranceConfig, SensorTestConfig)
from estimator_fmu.detector import GyroFaultDetector
from estimator_fmu.ftcekf import FTCEKF, HANDOVER_REASONS, SENSOR_BITS
from estimator_fmu.monitor import FAULT_TESTS, TEST_CODE, SensorMonitor, nis3_flat

TS = 0.01
DEG = 180.0 / math.pi
TF = 15.0          # fault onset in the short flights [s]


def fly(duration_s, faults=(), seed=1, edit=None, ft=None, detector=DetectorConfig(), scenario="ftcekf",
        save_at=None):
    """Closed-loop flight; returns a dict of per-step logs and the estimator.

    ``edit(k, readings)`` may change the list [mag, gyro, gps_pos, gps_vel] (lists of
    3 floats) read at step k before the estimator sees it.  ``save_at``: steps at
    which the estimator's JSON state is stored in out["states"] (with the readings
    and commands of every step in out["inputs"], to replay the rest).
    """
    plant = PlantCore()
    ctl = SMCController()
    sens = SensorSuite("paper", faults=list(faults), seed=seed)
    est = FTCEKF(detector=detector, scenario=scenario, fault_tolerance=ft)
    n = int(round(duration_s / TS))
    log = {k: [] for k in ("t", "x", "x_hat", "sigma", "mode", "bits")}
    inputs, states = [], {}
    sens.measure(plant.state, 0)
    u, _ = ctl.step_tuple(tuple(est.x_hat.tolist()), 0.0)
    completed = True
    for k in range(1, n + 1):
        if plant.step(u, TS).value != "":
            completed = False
            break
        sens.measure(plant.state, k)
        r = [sens.mag.tolist(), sens.gyro.tolist(), sens.gps_pos.tolist(), sens.gps_vel.tolist()]
        if edit is not None:
            edit(k, r)
        row = (*r, bool(sens.gps_new), tuple(u))
        inputs.append(row)
        est.step(*row[:5], row[5], TS)
        if save_at is not None and k in save_at:
            states[k] = json.loads(json.dumps(est.get_state()))
        if not est.finite:
            completed = False
            break
        log["t"].append(k * TS)
        log["x"].append(np.array(plant.state))
        log["x_hat"].append(est.x_hat.copy())
        log["sigma"].append(est.sigma)
        log["mode"].append(est.active_mode)
        log["bits"].append(est.active_sensors)
        u, _ = ctl.step_tuple(tuple(est.x_hat.tolist()), k * TS)
    out = {k: np.array(v) for k, v in log.items()}
    out.update(est=est, completed=completed, inputs=inputs, states=states)
    return out


def declared(r):
    return [(e["sensor"], e["time_s"], e["test"]) for e in r["est"].events if e["event"] == "declared"]


def rmse_deg(r, t0, t1=math.inf):
    m = (r["t"] > t0) & (r["t"] <= t1)
    e = r["x_hat"][m, :3] - r["x"][m, :3]
    e[:, 2] = (e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return np.sqrt((e ** 2).mean(axis=0)) * DEG


def _receiver(mode):
    return [FaultSpec("gps_pos", mode, t_fault_s=TF), FaultSpec("gps_vel", mode, t_fault_s=TF)]


# =============================================================================== detection / isolation
TOTAL = [
    ("mag", "zero"), ("mag", "stuck"), ("mag", "nan"), ("mag", "garbage"),
    ("gyro", "zero"), ("gyro", "stuck"), ("gyro", "nan"),
    ("gps_pos", "zero"), ("gps_pos", "stuck"), ("gps_pos", "nan"),
    ("gps_vel", "zero"), ("gps_vel", "stuck"), ("gps_vel", "nan"),
]


@pytest.mark.parametrize("sensor,mode", TOTAL)
def test_total_failure_declared_on_the_right_sensor_quickly(sensor, mode):
    mag = {"mag": 60.0}.get(sensor, 1.0)
    r = fly(TF + 10.0, [FaultSpec(sensor, mode, t_fault_s=TF, magnitude=mag)])
    assert r["completed"]
    d = declared(r)
    assert [s for s, _, _ in d] == [sensor], d
    assert TF < d[0][1] <= TF + 0.1, d            # the p95 target: 0.1 s after the onset
    assert np.all(rmse_deg(r, TF) < 2.0), rmse_deg(r, TF)
    est = r["est"]
    assert est.sensor_fault(sensor)
    assert FAULT_TESTS[est.sensor_test_code(sensor)] == d[0][2]
    assert not est.active_sensors & SENSOR_BITS[sensor]       # the output filter no longer uses it


@pytest.mark.parametrize("mode", ["zero", "stuck", "nan"])
def test_whole_gps_receiver_lost_dead_reckons_with_growing_sigma(mode):
    r = fly(TF + 15.0, _receiver(mode))
    assert r["completed"]
    assert sorted(s for s, _, _ in declared(r)) == ["gps_pos", "gps_vel"]
    assert all(t <= TF + 0.1 for _, t, _ in declared(r))
    assert np.all(rmse_deg(r, TF) < 3.0)
    k0, k1 = int(TF / TS) - 10, len(r["t"]) - 1
    # dead reckoning: the position sigma grows (x10 in 15 s) and still covers the error
    assert np.all(r["sigma"][k1, 6:9] > 10.0 * r["sigma"][k0, 6:9])
    assert np.all(np.abs(r["x_hat"][k1, 6:9] - r["x"][k1, 6:9]) < 3.0 * r["sigma"][k1, 6:9])
    assert r["bits"][-1] == SENSOR_BITS["mag"] + SENSOR_BITS["gyro"]


@pytest.mark.parametrize("spec", [
    FaultSpec("mag", "bias", t_fault_s=TF, magnitude=20.0),
    FaultSpec("gps_pos", "bias", t_fault_s=TF, magnitude=5.0),
    FaultSpec("gyro", "bias", t_fault_s=TF, magnitude=0.2),
    FaultSpec("gps_vel", "noise", t_fault_s=TF, magnitude=10.0),
], ids=lambda s: f"{s.sensor}-{s.mode}")
def test_soft_fault_never_blamed_on_another_sensor(spec):
    r = fly(TF + 15.0, [spec])
    assert r["completed"]
    assert {s for s, _, _ in declared(r)} <= {spec.sensor}, declared(r)
    assert np.all(rmse_deg(r, TF) < 2.0)


def test_magnetometer_bias_is_not_declared_a_gyro_fault():
    # issue 13: the revision before this layer declared a gyro fault 0.17 s after a
    # 20 uT magnetometer bias and flew CEKF2 on the biased magnetometer into a crash
    r = fly(TF + 10.0, [FaultSpec("mag", "bias", t_fault_s=TF, magnitude=20.0)])
    est = r["est"]
    assert not est.fault_flag and est.active_mode == 1
    assert declared(r)[0][:1] == ("mag",) and declared(r)[0][2] == "nis_upper"


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_false_alarm_in_nominal_flights(seed):
    r = fly(60.0, seed=seed)
    assert r["completed"] and r["est"].events == []


def test_output_filter_never_absorbed_the_failed_sensor():
    # After the rollback the filters are those that would have run without the GPS
    # position from the snapshot on: bit-identical to an estimator fed NaN there
    # (a NaN reading is skipped, its row masked exactly as an excluded one), with
    # the dead-reckoning noise off in both and the oracle's GPS position monitor off.
    ft = FaultToleranceConfig(dr_q3=0.0, dr_q4=0.0)
    r = fly(TF + 3.0, [FaultSpec("gps_pos", "zero", t_fault_s=TF)], ft=ft)
    est = r["est"]
    ks = est.last_rollback_step
    assert ks is not None and ks < int(TF / TS)
    oracle = FTCEKF(fault_tolerance=FaultToleranceConfig(dr_q3=0.0, dr_q4=0.0,
                                                         gps_pos=SensorTestConfig(enabled=False)))
    nan3 = [math.nan] * 3
    for k, row in enumerate(r["inputs"], start=1):
        oracle.step(row[0], row[1], row[2] if k <= ks else nan3, row[3], row[4], row[5], TS)
    np.testing.assert_array_equal(est.cekf1.x, oracle.cekf1.x)
    np.testing.assert_array_equal(est.cekf2.x, oracle.cekf2.x)
    np.testing.assert_array_equal(est.cekf2.P, oracle.cekf2.P)


# =============================================================================== recovery
def _outage(sensor_index, t0, t1, value=0.0):
    def edit(k, r):
        if t0 <= k * TS < t1:
            r[sensor_index] = [value] * 3
    return edit


def test_gps_outage_30_to_40s_recovers_once_after_its_readmission_time():
    r = fly(50.0, edit=_outage(2, 30.0, 40.0))
    est = r["est"]
    ev = [(e["event"], e["sensor"]) for e in est.events]
    assert ev == [("declared", "gps_pos"), ("cleared", "gps_pos")], est.events
    t_clear = est.events[1]["time_s"]
    # the window flushes the outage's samples, then readmit_s of passing tests
    assert 40.0 + est.fault_tolerance.gps_pos.readmit_s <= t_clear < 44.0
    assert not est.sensor_fault("gps_pos") and r["bits"][-1] == sum(SENSOR_BITS.values())
    k29, k39, k49 = (int(t / TS) - 1 for t in (29.0, 39.0, 49.0))
    assert np.all(r["sigma"][k39, 6:9] > 5.0 * r["sigma"][k29, 6:9])      # dead reckoning shows
    assert np.all(r["sigma"][k49, 6:9] < 2.0 * r["sigma"][k29, 6:9])      # and GPS is fused again
    assert np.all(np.abs(r["x_hat"][k49, 6:9] - r["x"][k49, 6:9]) < 0.5)
    assert np.all(rmse_deg(r, 30.0) < 2.0)


@pytest.mark.parametrize("p", [0.2, 0.02])
def test_intermittent_dropouts_excluded_without_flapping(p):
    r = fly(45.0, [FaultSpec("gps_vel", "intermittent", t_fault_s=TF, probability=p)])
    est = r["est"]
    ev = [(e["event"], e["time_s"]) for e in est.events if e["sensor"] == "gps_vel"]
    assert {e["sensor"] for e in est.events} == {"gps_vel"}, est.events
    assert ev and ev[0][0] == "declared"
    # declared / cleared alternate, and the n-th re-admission waited readmit_s * 2^(n-1)
    readmit = est.fault_tolerance.gps_vel.readmit_s
    for i in range(1, len(ev), 2):
        assert ev[i][0] == "cleared" and ev[i][1] - ev[i - 1][1] >= readmit * 2 ** (i // 2) - 1e-9, ev
        if i + 1 < len(ev):
            assert ev[i + 1][0] == "declared"
    assert len(ev) <= 5, ev                 # at most 3 declarations in 30 s of dropouts
    assert r["completed"] and np.all(rmse_deg(r, TF) < 2.0)


def test_gyro_outage_readmitted_and_cekf1_restarted_from_cekf2():
    r = fly(45.0, edit=_outage(1, 30.0, 35.0))
    est = r["est"]
    ev = [(e["event"], e["sensor"]) for e in est.events]
    assert ev == [("declared", "gyro"), ("cleared", "gyro")], est.events
    assert est.active_mode == 1 and not est.fault_flag
    assert HANDOVER_REASONS[est.handover_reason] == "gyro_readmitted"
    assert 35.0 + est.fault_tolerance.gyro_readmit_s <= est.events[1]["time_s"] < 39.0
    assert np.all(rmse_deg(r, 30.0) < 2.0)


def test_readmission_hysteresis_one_failure_restarts_the_clock():
    m = SensorMonitor("mag", SensorTestConfig(window=1, persistence=1, readmit_s=1.0, stuck_count=0), 0.0)
    z = [1.0, 2.0, 3.0]
    assert m.step(0.0, z, 100.0) == 1 and m.fault
    t = 0.01
    for _ in range(60):                       # 0.6 s passing, then one failure
        assert m.step(t, z, 3.0) == 0
        t += 0.01
    assert m.step(t, z, 100.0) == 0 and m.fault
    t += 0.01
    events = []
    while t < 3.0:
        events.append((round(t, 2), m.step(t, z, 3.0)))
        t += 0.01
    cleared = [tt for tt, e in events if e == -1]
    assert len(cleared) == 1 and abs(cleared[0] - (0.62 + 1.0)) < 0.011, cleared


# =============================================================================== dying filter, undefined statistic
def test_dying_active_filter_hands_over_with_the_reason():
    r = fly(12.0)
    est = r["est"]
    assert est.active_mode == 1
    est.cekf1.x[0] = math.nan             # CEKF1 dies (before any declaration)
    row = r["inputs"][-1]
    est.step(*row[:5], row[5], TS)
    assert est.finite and est.active_mode == 2
    assert HANDOVER_REASONS[est.handover_reason] == "filter_nonfinite"
    assert est.events[-1]["event"] == "handover" and est.events[-1]["test"] == "filter_nonfinite"
    assert np.all(np.isfinite(est.x_hat)) and est.cekf1.healthy        # the dead one restarted


def test_uncomputable_statistic_fails_the_test():
    nan_s = [math.nan] * 9
    assert math.isnan(nis3_flat(nan_s, 0, [0.0, 0.0, 0.0], 0))
    not_pd = [1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert math.isnan(nis3_flat(not_pd, 0, [0.1, 0.1, 0.1], 0))
    m = SensorMonitor("gps_pos", SensorTestConfig(persistence=3), 0.0)
    codes = [m.step(0.01 * i, [float(i), 1.0, 2.0], math.nan) for i in range(3)]
    assert codes == [0, 0, 1] and FAULT_TESTS[m.test_code] == "undefined"
    # the gyro detector: an S_g that is not positive definite fails (it passed before)
    det = GyroFaultDetector(DetectorConfig(persistence=2, arming_delay_s=0.0, stuck_count=0))
    S_bad = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for i in range(2):
        det.step(0.01 * i, [0.1 * i, 0.2, 0.3], [0.01, 0.0, 0.0], S_bad, [0.0, 0.0, 0.0])
    assert det.fault_flag and det.reason == "nis_undefined"


def test_a_gross_error_is_declared_at_once():
    """gross_factor: one reading whose NIS exceeds gross_factor x the one-sample threshold is
    declared at that reading; a failing reading below that level, or any reading with the
    option off, waits for the persistence.  The first failing sample is the declaration's."""
    from scipy.special import chdtri
    th1 = float(chdtri(3, 1e-8))                          # one-sample threshold, chi2(3) at pfa_upper
    rng = np.random.default_rng(3)
    healthy = list(rng.chisquare(3, 60))
    for factor, nis, expected in ((10.0, 10.5 * th1, [1]), (10.0, 9.5 * th1, [0, 0, 1]), (0.0, 1e6, [0, 0, 1])):
        m = SensorMonitor("gps_vel", SensorTestConfig(window=1, persistence=3, stuck_count=0, gross_factor=factor), 0.0)
        for i, v in enumerate(healthy):
            assert m.step(0.1 * i, [0.1 * i, 0.2, 0.3], v) == 0
        codes = [m.step(6.0 + 0.1 * i, [0.5 + i, 0.2, 0.3], nis) for i in range(3)]
        assert codes[:len(expected)] == expected, (factor, nis / th1, codes)
        assert m.fault and FAULT_TESTS[m.test_code] == "nis_upper" and m.first_fail_s == pytest.approx(6.0)
    # the sample alone decides: a 500-sample window of small NIS still passes its sum test with it
    m = SensorMonitor("gps_vel", SensorTestConfig(window=500, persistence=3, stuck_count=0, gross_factor=10.0), 0.0)
    for i in range(499):
        assert m.step(0.1 * i, [0.1 * i, 0.2 + i, 0.3], 0.5) == 0
    assert m.step(50.0, [0.5, 0.2, 0.3], 10.5 * th1) == 1 and m.gross
    assert 10.5 * th1 + 499 * 0.5 < m._up[-1]                   # (the window's sum test alone passes)
    # a non-finite reading is the grossest error: at once with the option, after the persistence without
    for factor, expected in ((10.0, [1]), (0.0, [0, 0, 1])):
        m = SensorMonitor("gps_pos", SensorTestConfig(window=1, persistence=3, stuck_count=0, gross_factor=factor), 0.0)
        for i, v in enumerate(healthy):
            m.step(0.1 * i, [0.1 * i, 0.2 + i, 0.3], v)
        codes = [m.step(6.0 + 0.1 * i, [math.nan, 0.2, 0.3], math.nan) for i in range(3)]
        assert codes[:len(expected)] == expected and FAULT_TESTS[m.test_code] == "nonfinite", (factor, codes)
    with pytest.raises(ValueError, match="gross_factor: must be 0 \\(off\\) or > 1"):
        SensorTestConfig(gross_factor=0.5)


def test_gross_factor_reaches_the_tests_from_the_slave_and_a_campaign():
    from cosim.studies.campaign.params import make_params, params_hash
    from test_estimator_slave import make_slave
    core = make_slave(nis_gross_factor=10.0, fault_tolerance="on").core
    assert all(core.monitors[s].config.gross_factor == 10.0 for s in ("mag", "gps_pos", "gps_vel"))
    assert make_slave(fault_tolerance="on").core.monitors["mag"].config.gross_factor == 0.0
    p = make_params({"ft_gross_factor": 10.0})
    assert p.fault_tolerance_config().gps_vel.gross_factor == 10.0
    assert p.scenario().parameters["FTCEKF"]["nis_gross_factor"] == 10.0
    assert "nis_gross_factor" not in make_params({}).scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"ft_gross_factor": 0.0}))
    from estimator_fmu.slave import SlaveError
    with pytest.raises(SlaveError, match="nis_gross_factor: must be 0 \\(off\\) or > 1"):
        make_slave(nis_gross_factor=0.5, fault_tolerance="on")


# =============================================================================== two failures
def test_gyro_then_magnetometer():
    faults = [FaultSpec("gyro", "zero", t_fault_s=TF), FaultSpec("mag", "zero", t_fault_s=TF + 10.0)]
    r = fly(TF + 20.0, faults)
    d = declared(r)
    assert [s for s, _, _ in d] == ["gyro", "mag"], d
    assert d[1][1] <= TF + 10.1
    # only GPS is left for the attitude (documented limit: roll/pitch from the model's
    # thrust direction, yaw barely observable): the flight is not guaranteed
    assert r["bits"][-1] == SENSOR_BITS["gps_pos"] + SENSOR_BITS["gps_vel"]


def test_magnetometer_kept_as_the_last_attitude_sensor():
    """keep_last_attitude: after the gyro, a windowed test does not exclude a magnetometer that
    still reads a field of the Earth's strength (here with a 10 uT bias); by default it is
    excluded, and a dead (zero) one is excluded either way (test above)."""
    faults = [FaultSpec("gyro", "zero", t_fault_s=TF), FaultSpec("mag", "bias", t_fault_s=TF + 10.0, magnitude=10.0)]
    off = fly(TF + 20.0, faults)
    assert [s for s, _, _ in declared(off)][:2] == ["gyro", "mag"], declared(off)
    on = fly(TF + 20.0, faults, ft=FaultToleranceConfig(keep_last_attitude=True))
    assert "mag" not in [s for s, _, _ in declared(on)], declared(on)
    kept = [e for e in on["est"].events if e["event"] == "kept"]
    assert kept and kept[0]["sensor"] == "mag" and kept[0]["time_s"] > TF + 10.0
    assert on["bits"][-1] & SENSOR_BITS["mag"]
    zero = [FaultSpec("gyro", "zero", t_fault_s=TF), FaultSpec("mag", "zero", t_fault_s=TF + 10.0)]
    r = fly(TF + 20.0, zero, ft=FaultToleranceConfig(keep_last_attitude=True))
    assert [s for s, _, _ in declared(r)] == ["gyro", "mag"]


def test_gps_then_gyro():
    faults = _receiver("zero") + [FaultSpec("gyro", "zero", t_fault_s=TF + 10.0)]
    r = fly(TF + 20.0, faults)
    d = declared(r)
    assert sorted(s for s, _, _ in d[:2]) == ["gps_pos", "gps_vel"] and d[2][0] == "gyro", d
    assert r["bits"][-1] == SENSOR_BITS["mag"]


# =============================================================================== paper mode, state
def test_paper_detector_mode_keeps_the_gyro_only_scheme():
    ft = FaultToleranceConfig().resolved("paper")
    assert ft.enabled is False
    r = fly(TF + 3.0, [FaultSpec("mag", "stuck", t_fault_s=TF)],
            detector=DetectorConfig(mode="paper", arming_delay_s=1000.0))
    assert r["est"].events == [] and not r["est"].sensor_fault("mag")


@pytest.mark.parametrize("spec,offsets", [
    (FaultSpec("gps_pos", "zero", t_fault_s=TF), (0, 1, 2, 3, 60)),        # between first failure and declaration
    (FaultSpec("mag", "stuck", t_fault_s=TF), (1, 2, 3)),
])
def test_state_save_restore_mid_reconfiguration(spec, offsets):
    k0 = int(TF / TS)
    saves = {k0 + o for o in offsets}
    r = fly(TF + 2.0, [spec], save_at=saves, edit=None)
    est = r["est"]
    assert declared(r)
    for k in sorted(saves):
        b = FTCEKF()
        b.set_state(r["states"][k])
        for row in r["inputs"][k:]:
            b.step(*row[:5], row[5], TS)
        np.testing.assert_array_equal(b.cekf1.x, est.cekf1.x)
        np.testing.assert_array_equal(b.cekf2.P, est.cekf2.P)
        assert b.events == est.events and b.active_sensors == est.active_sensors


def test_state_rejects_other_fault_tolerance_configuration():
    a = FTCEKF()
    with pytest.raises(ValueError, match="configuration"):
        FTCEKF(fault_tolerance=FaultToleranceConfig(history_s=1.0)).set_state(a.get_state())


def test_test_codes_are_a_stable_table():
    # the FMU's fault_test_<sensor> codes and summary.json's "test" names come from here
    assert FAULT_TESTS[:6] == ("none", "nis_upper", "nis_lower", "stuck", "nonfinite", "undefined")
    assert TEST_CODE["stuck"] == 3


def test_slow_magnetometer_drift_named_by_leave_one_out_replays():
    # A 2 uT/s magnetometer drift is tracked by the filter (the attitude follows it), so
    # the GPS velocity's window test fails first; the leave-one-out replays find that
    # excluding the magnetometer, not the GPS velocity, leaves a consistent filter.
    r = fly(45.0, [FaultSpec("mag", "drift", t_fault_s=30.0, magnitude=2.0)])
    est = r["est"]
    assert [s for s, _, _ in declared(r)] == ["mag"], est.events
    sc = est.isolation_scores
    assert set(sc) == {"mag", "gps_pos", "gps_vel"} and min(sc, key=sc.get) == "mag"
    assert est.last_rollback_step <= int(30.0 / TS)         # rolled back to before the onset
    assert r["completed"] and np.all(rmse_deg(r, 30.0) < 2.0)

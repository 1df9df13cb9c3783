"""Fault tests on real sensors (issue 14 item 4): estimator_fmu.calibration (NIS calibration over
an interval after arming, quantization-aware stuck check), their use in the gyro detector and the
per-sensor monitors, and the defaults a sensor profile gives them."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import chdtri, gammaincinv

from estimator_fmu.calibration import (NisCalibration, joint_stuck_run_length, repeat_probability,
                                       stuck_run_length, window_thresholds)
from estimator_fmu.config import DetectorConfig, SensorTestConfig, resolve_profile_tests
from estimator_fmu.detector import GyroFaultDetector
from estimator_fmu.monitor import SensorMonitor
from sensors_fmu.models import NOISE_PROFILES, quantize
from test_estimator_slave import make_slave

S3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def test_plain_thresholds_are_the_chi_square_quantiles_bit_for_bit():
    up, lo = window_thresholds(50, 1e-8, 1e-8)
    assert up == [float(chdtri(3 * c, 1e-8)) for c in range(1, 51)]
    assert lo == [float(2.0 * gammaincinv(1.5 * c, 1e-8)) for c in range(1, 51)]
    assert window_thresholds(4, 1e-8, 0.0)[1] == [-math.inf] * 4


def test_a_calibration_only_relaxes():
    pu, pl = window_thresholds(20, 1e-6, 1e-6)
    for a, k1 in ((0.1, 3.0), (10.0, 3.0), (2.0, 0.5), (0.5, 12.0)):
        up, lo = window_thresholds(20, 1e-6, 1e-6, a, k1)
        assert all(x >= y for x, y in zip(up, pu)) and all(x <= y for x, y in zip(lo, pl))
    up, _ = window_thresholds(20, 1e-6, 1e-6, 10.0, 3.0)
    assert up[-1] == pytest.approx(10.0 * chdtri(60, 1e-6))


@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.2, 6.5])
def test_repeat_probability_against_monte_carlo(ratio):
    """Two successive codes equal: the computed worst case over the offset, against simulated
    quantized white noise at the worst of a few offsets (1e5 pairs each)."""
    lsb = 1.0
    p = repeat_probability(ratio * lsb, lsb)
    rng = np.random.default_rng(7)
    worst = 0.0
    for u in np.linspace(0.0, 0.5, 6):
        x = u + ratio * rng.standard_normal(100_001)
        q = np.round(x / lsb)
        worst = max(worst, float(np.mean(q[1:] == q[:-1])))
    assert worst == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / 1e5) + 0.002)
    assert repeat_probability(0.0, 1.0) == 1.0 and repeat_probability(1.0, 0.0) == 0.0


def test_stuck_run_length_holds_its_false_alarm_probability():
    """A healthy quantized sensor (3 axes, sigma = LSB, constant signal at the worst offset):
    runs of the computed length occur at most at the stated rate; one sample shorter, they are
    more frequent than it (the length is the smallest that works)."""
    pfa = 1e-3
    n = stuck_run_length(1.0, 1.0, pfa)
    assert n >= 3
    rng = np.random.default_rng(11)
    m = 400_000
    u = 0.0                                  # the signal on a code: the worst offset
    q = np.round(u + rng.standard_normal((m, 3)))
    run = np.ones((m, 3), dtype=int)
    for k in range(1, m):
        same = q[k] == q[k - 1]
        run[k] = np.where(same, run[k - 1] + 1, 1)
    rate = lambda length: float(np.mean((run >= length).any(axis=1)))   # noqa: E731
    assert rate(n) <= pfa * 1.2
    assert rate(n - 1) > 0.8 * pfa
    assert stuck_run_length(1e-6, 1.0, 1e-9) == 0          # noise far below an LSB: no stuck check


def test_joint_stuck_run_length_holds_its_false_alarm_probability():
    """All three axes of a healthy quantized sensor repeating at once (sigma = LSB, the worst
    offset): runs of the joint length occur at most at the stated rate, one sample shorter more
    often; the joint length is shorter than the per-axis one."""
    pfa = 1e-3
    n = joint_stuck_run_length(1.0, 1.0, pfa)
    assert 2 <= n < stuck_run_length(1.0, 1.0, pfa)
    rng = np.random.default_rng(12)
    m = 400_000
    q = np.round(rng.standard_normal((m, 3)))
    run = np.ones((m, 3), dtype=int)
    for k in range(1, m):
        run[k] = np.where(q[k] == q[k - 1], run[k - 1] + 1, 1)
    rate = lambda length: float(np.mean((run >= length).all(axis=1)))   # noqa: E731
    assert rate(n) <= pfa * 1.2
    assert rate(n - 1) > 0.8 * pfa
    assert joint_stuck_run_length(1e-6, 1.0, 1e-9) == 0    # noise far below an LSB: no check
    assert joint_stuck_run_length(1.0, 0.0, 1e-9) == 2     # unquantized: a float never repeats


@pytest.mark.parametrize("axes", ["xyz", "x"])
def test_a_total_failure_is_declared_at_the_joint_run_before_the_calibration_ends(axes):
    """A realistic quantized gyro in a hover, dead at 5 s, with the NIS calibration still running
    (20 s): a zero output on every axis is declared at the joint run length (4 codes, not 9);
    one axis stuck, at the per-axis length.  No declaration before the fault."""
    p = NOISE_PROFILES["realistic"]
    cfg = DetectorConfig(arming_delay_s=0.0, calibration_s=20.0, lsb=p.gyro_lsb_rad_s,
                         noise_std=p.sigma_gyro_rad_s)
    det = GyroFaultDetector(cfg)
    assert det.joint_stuck_count == 4 and det.stuck_count == 9
    rng = np.random.default_rng(3)
    k0 = 500
    for k in range(1000):
        z = [quantize(1e-3 + p.sigma_gyro_rad_s * rng.standard_normal(), p.gyro_lsb_rad_s) for _ in range(3)]
        if k >= k0:
            for i in range(3):
                if "xyz"[i] in axes:
                    z[i] = 0.0
        if det.step(k * 0.01, z, [0.0, 0.0, 0.0], S3, None):
            break
    assert det.fault_flag and det.reason == "stuck"
    run = det.joint_stuck_count if axes == "xyz" else det.stuck_count
    assert k == k0 + run - 1 + cfg.persistence - 1


def test_monitor_declares_a_dead_magnetometer_at_the_joint_run():
    """The per-sensor monitor's joint check: a realistic magnetometer frozen on every axis is
    declared at the joint run length, shorter than the per-axis one."""
    p = NOISE_PROFILES["realistic"]
    cfg = SensorTestConfig(lsb=p.mag_lsb_uT, noise_std=p.sigma_mag_uT)
    mon = SensorMonitor("mag", cfg, 0.0)
    assert 0 < mon.joint_stuck_count < mon.stuck_count
    rng = np.random.default_rng(4)
    z0, last, k0 = (20.0, 1.0, -40.0), None, 300
    for k in range(600):
        z = tuple(quantize(v + p.sigma_mag_uT * rng.standard_normal(), p.mag_lsb_uT) for v in z0)
        if k >= k0:
            z = last
        last = z
        if mon.step(k * 0.01, z, 3.0) > 0:
            break
    assert mon.fault and mon.test_code == 3
    assert k == k0 - 1 + mon.joint_stuck_count - 1 + cfg.persistence - 1


def _chi2_3(rng, n, scale=1.0):
    return scale * np.sum(rng.standard_normal((n, 3)) ** 2, axis=1)


def test_calibration_moments():
    rng = np.random.default_rng(3)
    cal = NisCalibration(0.0, 100.0)
    for i, v in enumerate(_chi2_3(rng, 20_000)):
        cal.add(i * 0.001, float(v))
    a, k1, r = cal.scale()
    assert a == pytest.approx(1.0, abs=0.05) and k1 == pytest.approx(3.0, rel=0.05) and r < 0.03
    cal = NisCalibration(0.0, 100.0)
    for i, v in enumerate(_chi2_3(rng, 20_000, 0.1)):
        cal.add(i * 0.001, float(v))
    assert cal.scale()[0] == pytest.approx(0.1, rel=0.05)
    # correlated: an AR(1) sequence of chi2 draws raises the spread factor
    cal = NisCalibration(0.0, 100.0)
    v = 3.0
    for i, e in enumerate(_chi2_3(rng, 20_000)):
        v = 0.9 * v + 0.1 * float(e)
        cal.add(i * 0.001, v)
    m, var, r = cal.moments()
    assert r == pytest.approx(0.9, abs=0.03)
    assert cal.add(100.0, 1.0) and cal.done and not cal.add(101.0, 1.0)


def _feed(det, rng, t0, t1, scale, dt=0.01, fault_from=None):
    """Gyro detector fed nu ~ N(0, scale) with S = I: NIS ~ scale chi2(3); from ``fault_from`` on,
    nu is 10 sigma off.  Returns the declaration time or None."""
    for k in range(int(round((t1 - t0) / dt))):
        t = t0 + k * dt
        nu = list(math.sqrt(scale) * rng.standard_normal(3))
        if fault_from is not None and t >= fault_from:
            nu = [x + 10.0 for x in nu]
        z = list(rng.standard_normal(3))            # never repeats: no stuck check
        if det.step(t, z, nu, S3, None):
            return det.detection_time_s
    return None


def test_calibrated_gyro_detector_takes_a_quiet_sensor_and_still_sees_a_fault():
    rng = np.random.default_rng(5)
    # NIS ten times below chi2(3) (R overestimated): the plain lower tail declares at arming
    plain = GyroFaultDetector(DetectorConfig(pfa_lower=1e-8, arming_delay_s=5.0, calibration_s=0.0))
    assert _feed(plain, rng, 0.0, 10.0, 0.1) == pytest.approx(5.0, abs=0.6)
    assert plain.reason == "nis_lower"
    cal = GyroFaultDetector(DetectorConfig(pfa_lower=1e-8, arming_delay_s=5.0, calibration_s=10.0))
    assert _feed(cal, rng, 0.0, 60.0, 0.1) is None
    assert cal.calibration.done and cal.calibration.scale()[0] == pytest.approx(0.1, rel=0.15)
    cal2 = GyroFaultDetector(DetectorConfig(pfa_lower=1e-8, arming_delay_s=5.0, calibration_s=10.0))
    t = _feed(cal2, rng, 0.0, 60.0, 0.1, fault_from=40.0)
    assert t is not None and 40.0 <= t < 40.1 and cal2.reason == "nis_upper"


def test_calibration_state_round_trip_mid_calibration():
    rng = np.random.default_rng(9)
    cfg = DetectorConfig(arming_delay_s=1.0, calibration_s=5.0)
    a, b = GyroFaultDetector(cfg), GyroFaultDetector(cfg)
    _feed(a, rng, 0.0, 3.0, 0.2)
    b.set_state(a.get_state())
    seq = np.random.default_rng(1)
    for det in (a, b):
        r = np.random.default_rng(1)
        _feed(det, r, 3.0, 20.0, 0.2)
    assert a.get_state() == b.get_state() and a.upper_threshold == b.upper_threshold
    with pytest.raises(ValueError, match="NIS calibration"):
        GyroFaultDetector(DetectorConfig()).set_state(a.get_state())
    del seq


def test_quantized_sensor_stuck_check():
    """A realistic magnetometer (0.2 uT noise, 1/1090 G LSB) at rest repeats codes: the plain
    stuck_count 3 declares it, the quantization-aware run length does not; a reading that
    really sticks is declared after that run length."""
    p = NOISE_PROFILES["realistic"]
    rng = np.random.default_rng(2)
    z0 = (20.0, 1.0, -40.0)

    def fly(cfg, stick_at=None, n=3000):
        mon = SensorMonitor("mag", cfg, 0.0)
        last = None
        for k in range(n):
            z = tuple(quantize(v + p.sigma_mag_uT * rng.standard_normal(), p.mag_lsb_uT) for v in z0)
            if stick_at is not None and k >= stick_at:
                z = last
            last = z
            if mon.step(k * 0.01, z, 3.0) > 0:
                return k, mon
        return None, mon

    k, mon = fly(SensorTestConfig(lsb=0.0, noise_std=0.0))
    assert k is not None and mon.test_code == 3            # "stuck" on a healthy sensor
    cfg = SensorTestConfig(lsb=p.mag_lsb_uT, noise_std=p.sigma_mag_uT)
    k, mon = fly(cfg)
    assert k is None and mon.stuck_count > 3
    k, mon = fly(cfg, stick_at=1000)
    assert k is not None and 1000 <= k <= 1000 + mon.stuck_count + mon.config.persistence


def test_profile_defaults():
    d = resolve_profile_tests(DetectorConfig(), "gyro", "realistic")
    p = NOISE_PROFILES["realistic"]
    assert (d.lsb, d.noise_std, d.calibration_s) == (p.gyro_lsb_rad_s, p.sigma_gyro_rad_s, 20.0)
    assert resolve_profile_tests(DetectorConfig(), "gyro", "paper").calibration_s == 0.0
    s = resolve_profile_tests(SensorTestConfig(calibration_s=0.0, lsb=0.0), "mag", "realistic")
    assert (s.lsb, s.noise_std, s.calibration_s) == (0.0, p.sigma_mag_uT, 0.0)   # explicit values kept
    assert resolve_profile_tests(SensorTestConfig(), "gps_pos", "realistic").lsb == 0.0


def test_slave_parameters_reach_the_tests():
    s = make_slave(noise_profile="realistic")
    det, mag = s.core.detector, s.core.monitors["mag"]
    assert det.calibration is not None and mag.calibration is not None
    assert det.stuck_count == stuck_run_length(NOISE_PROFILES["realistic"].sigma_gyro_rad_s,
                                               NOISE_PROFILES["realistic"].gyro_lsb_rad_s, 1e-9)
    s = make_slave()
    assert s.core.detector.calibration is None and s.core.detector.stuck_count == 3
    s = make_slave(noise_profile="realistic", nis_calibration_s=0.0, lsb_gyro_rad_s=0.0)
    assert s.core.detector.calibration is None and s.core.detector.stuck_count == 3


def test_fine_quantization_uses_the_closed_form_without_big_arrays():
    """An LSB tiny against the noise (hypothesis found 5e-79 rad/s): the closed form, no array of
    16 sigma/LSB codes (which ran out of memory); it is the sum's limit."""
    import resource
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert stuck_run_length(0.22, 5e-79, 1e-9) == 2
    assert stuck_run_length(0.22, 1e-5, 1e-9) == 3
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 20_000      # KiB
    from estimator_fmu.calibration import run_probability
    exact = run_probability(50.0, 1.0, 5)           # sigma/LSB = 50: still the sum
    assert run_probability(50.001, 1.0, 5) == pytest.approx(exact, rel=1e-3)   # the closed form


def test_zero_mean_nis_has_at_most_three_degrees_of_freedom_per_sample():
    """The bound the calibration's cap rests on: for e ~ N(0, C) and any S, NIS = e^T S^-1 e has
    2 mean^2 / variance <= 3 (here from the eigenvalues of S^-1 C, and by Monte Carlo)."""
    rng = np.random.default_rng(21)
    for _ in range(20):
        A, B = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
        C, S = A @ A.T + 1e-3 * np.eye(3), B @ B.T + 1e-3 * np.eye(3)
        lam = np.linalg.eigvals(np.linalg.solve(S, C)).real
        assert 2 * lam.sum() ** 2 / (2 * (lam ** 2).sum()) <= 3.0 + 1e-9
    e = rng.multivariate_normal(np.zeros(3), C, 200_000)
    nis = np.einsum("ij,jk,ik->i", e, np.linalg.inv(S), e)
    assert 2 * nis.mean() ** 2 / nis.var() <= 3.0 * 1.02


def _biased_nis(rng, n, bias, noise=0.4):
    """NIS = |b + e|^2 with S = I: a bias of ``bias`` per axis and white noise ``noise`` (the
    realistic hover's gps_vel: mean ~45, variance ~30, from a filter's velocity error)."""
    return np.sum((bias + noise * rng.standard_normal((n, 3))) ** 2, axis=1)


def test_a_calibrated_bias_is_not_taken_for_a_noise_free_constant():
    """A bias in the innovation (NIS mean 45, variance ~30: 2 m^2 / v ~ 130 > 3) calibrates to
    at most 3 degrees of freedom per sample, and a drift of the bias by 20 % (its NIS mean by
    44 %) then passes; before the cap the calibrated model had k1 ~ 130, a threshold 12 % above
    the mean, and the drift failed the test within the window."""
    rng = np.random.default_rng(4)
    cal = NisCalibration(0.0, 20.0)
    for i, v in enumerate(_biased_nis(rng, 100, 3.87)):
        cal.add(i * 0.2, float(v))
    m, v, _ = cal.moments()
    assert m == pytest.approx(45.0, rel=0.1) and 2 * m * m / v > 50      # the bias's signature
    a, k1, _ = cal.scale()
    assert k1 == 3.0 and a * k1 == pytest.approx(m)
    cfg = SensorTestConfig(calibration_s=20.0)
    mon = SensorMonitor("gps_vel", cfg, 5.0)
    t, codes = 0.0, []
    for v in _biased_nis(rng, 150, 3.87):                                  # 5 s + the 20 s calibration
        mon.step(t, [t, t, t], float(v))
        t += 0.2
    for v in _biased_nis(rng, 500, 1.2 * 3.87):                            # the bias drifts by 20 %
        codes.append(mon.step(t, [t, t, t], float(v)))
        t += 0.2
    assert mon.calibration.done and not mon.fault and 1 not in codes
    # and a fault the size of the calibrated NIS level still fails: the mean tripled
    for v in _biased_nis(rng, 60, math.sqrt(3) * 3.87):
        mon.step(t, [t, t, t], float(v))
        t += 0.2
    assert mon.fault and mon.test_code == 1


def test_profile_gives_the_gyro_its_range_as_saturation():
    real = NOISE_PROFILES["realistic"]
    assert resolve_profile_tests(DetectorConfig(), "gyro", "realistic").saturation == real.gyro_range_rad_s > 0
    assert resolve_profile_tests(DetectorConfig(), "gyro", "paper").saturation == 0.0
    assert resolve_profile_tests(SensorTestConfig(), "mag", "realistic").saturation == 0.0
    assert resolve_profile_tests(DetectorConfig(saturation=1.0), "gyro", "realistic").saturation == 1.0


def test_a_gyro_at_its_range_is_not_stuck_but_a_stuck_one_still_is():
    """A rate past the gyro's range repeats the clip value bit for bit (a realistic figure-8: the
    roll rate above 250 deg/s for 0.11 s): no stuck declaration with the range known, one without;
    a gyro stuck at any value inside the range is declared at the run length either way."""
    sat = NOISE_PROFILES["realistic"].gyro_range_rad_s

    def fly(cfg, reading):
        det = GyroFaultDetector(cfg)
        rng = np.random.default_rng(2)
        for k in range(300):
            t = k * 0.01
            z = reading(k) if k >= 100 else list(0.01 * rng.standard_normal(3))
            if det.step(t, z, [0.0, 0.0, 0.0], S3, None):
                return det.detection_time_s, det.reason
        return None, ""

    base = dict(arming_delay_s=0.0, calibration_s=0.0, pfa_lower=0.0, lsb=0.0)
    clipped = lambda k: [sat if k < 120 else 0.1 * math.sin(k), 0.01 * math.cos(k), 0.0 + 1e-3 * k]  # noqa: E731
    assert fly(DetectorConfig(saturation=sat, **base), clipped) == (None, "")
    t, reason = fly(DetectorConfig(saturation=0.0, **base), clipped)
    assert t == pytest.approx(1.04) and reason == "stuck"
    stuck = lambda k: [0.123, 0.01 * math.cos(k), 1e-3 * k]                              # noqa: E731
    assert fly(DetectorConfig(saturation=sat, **base), stuck)[1] == "stuck"
    mon = SensorMonitor("gyro", SensorTestConfig(saturation=sat, lsb=0.0), 0.0)
    assert [mon.step(k * 0.01, [-sat, 0.0 + k, 1.0 + k], 3.0) for k in range(20)] == [0] * 20


def test_ar1_sum_factor_is_the_variance_of_a_short_sum():
    """h_c of calibration.ar1_sum_factor: the closed form against the defining sum, h_1 = 1, its
    limit (1 + r) / (1 - r), and the variance of sums of c samples of a simulated AR(1) sequence."""
    from estimator_fmu.calibration import ar1_sum_factor
    for r in (0.0, 0.3, 0.9, 0.99):
        for c in (1, 2, 7, 50):
            direct = 1.0 + 2.0 * sum((1.0 - k / c) * r ** k for k in range(1, c))
            assert ar1_sum_factor(c, r) == pytest.approx(direct, rel=1e-12)
    assert ar1_sum_factor(1, 0.9) == 1.0
    assert ar1_sum_factor(100_000, 0.9) == pytest.approx(19.0, rel=1e-3)
    rng = np.random.default_rng(11)
    r, n = 0.9, 400_000
    e = rng.standard_normal(n) * math.sqrt(1.0 - r * r)
    x = np.empty(n)
    x[0] = rng.standard_normal()
    for i in range(1, n):
        x[i] = r * x[i - 1] + e[i]
    for c in (1, 5, 50):
        sums = x[: n - n % c].reshape(-1, c).sum(axis=1)
        assert np.var(sums) / c == pytest.approx(ar1_sum_factor(c, r), rel=0.06)


def test_a_correlated_calibration_leaves_a_one_sample_test_its_threshold():
    """A per-sample test (window 1) calibrated on a strongly correlated NIS (lag-1 r ~ 0.9, the
    realistic GPS position's) keeps the one-sample spread: its threshold is the plain chi2(3) one,
    and a jump to 1.5 times it is declared.  Counting the correlation factor (1 + r) / (1 - r) into
    one sample, as the asymptotic model did, set the threshold at 4 times the chi-square one (a
    20 m GPS position bias on a helix went undeclared)."""
    rng = np.random.default_rng(12)
    cfg = SensorTestConfig(window=1, calibration_s=20.0)
    mon = SensorMonitor("gps_pos", cfg, 5.0)
    t, v = 0.0, 0.4
    for e in _chi2_3(rng, 130, 0.14):                 # 5 s + the 20 s calibration at 5 Hz
        v = 0.9 * v + 0.1 * float(e)
        mon.step(t, [t, t, t], v)
        t += 0.2
    a, k1, r = mon.calibration.scale()
    assert mon.calibration.done and r > 0.6
    plain = float(chdtri(3, 1e-8))
    assert mon._up == [plain]
    for _ in range(3):
        mon.step(t, [t, t, t], 1.5 * plain)
        t += 0.2
    assert mon.fault and mon.test_code == 1


def test_noise_floor_lower_against_monte_carlo():
    """The noise-only floor of calibration.noise_floor_lower: the lower quantile of a sum of c
    NIS samples of white noise N(0, q I) against a correlated S, against simulated sums."""
    from estimator_fmu.calibration import noise_floor_lower
    rng = np.random.default_rng(21)
    M = rng.standard_normal((3, 3))
    S = M @ M.T + 0.5 * np.eye(3)
    q, c, pfa = 0.3, 20, 1e-3
    Si = np.linalg.inv(S)
    nu = rng.standard_normal((200_000, c, 3)) * math.sqrt(q)
    sums = np.einsum("nci,ij,ncj->n", nu, Si, nu)
    emp = np.quantile(sums, pfa)
    floor = noise_floor_lower(S.tolist(), q, c, pfa)
    assert floor == pytest.approx(emp, rel=0.05)
    assert math.isnan(noise_floor_lower([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], q, c, pfa))


def _feed_noise(det, rng, t0, t1, S, noise_scale, dt=0.01):
    """Gyro detector fed nu = noise_scale * N(0, I) against the innovation covariance S; returns
    the declaration time or None."""
    for k in range(int(round((t1 - t0) / dt))):
        t = t0 + k * dt
        nu = list(noise_scale * rng.standard_normal(3))
        if det.step(t, list(rng.standard_normal(3)), nu, S, None):
            return det.detection_time_s
    return None


def test_calibrated_lower_test_keeps_the_noise_floor():
    """A gyro whose prediction error vanishes after the calibration (the model predicting a
    smooth phase well while S keeps its process noise: NIS falls from ~2 to the noise's 1) is
    not declared by the lower test, which a calibration at the NIS level of 2 alone declared;
    an output with a tenth of the noise's spread still is."""
    S = [[3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 3.0]]        # noise variance 1: S = 3 R
    cfg = dict(pfa_lower=1e-8, arming_delay_s=5.0, calibration_s=10.0, noise_std=1.0, lsb=0.0)
    for floor, expect in ((True, None), (False, "nis_lower")):
        rng = np.random.default_rng(22)
        det = GyroFaultDetector(DetectorConfig(**cfg))
        if not floor:
            det._floor_var = 0.0                                   # the calibrated test alone
        assert _feed_noise(det, rng, 0.0, 15.0, S, math.sqrt(2.0)) is None      # NIS ~ (2/3) chi2(3)
        t = _feed_noise(det, rng, 15.0, 60.0, S, 1.0)                          # NIS ~ (1/3) chi2(3)
        assert (t is None) == (expect is None) and (expect is None or det.reason == expect)
    rng = np.random.default_rng(23)
    det = GyroFaultDetector(DetectorConfig(**cfg))
    _feed_noise(det, rng, 0.0, 15.0, S, math.sqrt(2.0))
    t = _feed_noise(det, rng, 15.0, 30.0, S, 0.1)
    assert t is not None and 15.0 <= t < 16.0 and det.reason == "nis_lower"


# ------------------------------------------------------------- the window sums' spread
def test_ar1_correlation_for_factor_inverts_the_sum_factor():
    from estimator_fmu.calibration import MAX_CORRELATION_FACTOR, ar1_correlation_for_factor, ar1_sum_factor
    for c in (2, 10, 50):
        for r in (0.0, 0.2, 0.7, 0.95):
            h = ar1_sum_factor(c, r)
            assert ar1_correlation_for_factor(c, h) == pytest.approx(r, abs=1e-9)
    assert ar1_correlation_for_factor(50, 0.5, 0.3) == 0.3          # below r_min's factor: r_min
    r_max = (MAX_CORRELATION_FACTOR - 1.0) / (MAX_CORRELATION_FACTOR + 1.0)
    assert ar1_correlation_for_factor(50, 1e6) == pytest.approx(r_max)
    assert ar1_correlation_for_factor(1, 5.0, 0.1) == 0.1            # one sample: nothing to fit


def _bursty(rng, n, dwell=200, high=8.0):
    """chi2(3) samples times a two-level factor (1 or ``high``) that switches after a geometric
    number of samples (mean ``dwell``): an innovation whose error comes in bursts, with a small
    lag-1 correlation but window sums far more spread than an AR(1) sequence's."""
    x = _chi2_3(rng, n)
    level, out = 1.0, np.empty(n)
    for i in range(n):
        if rng.random() < 1.0 / dwell:
            level = high if level == 1.0 else 1.0
        out[i] = level * x[i]
    return out


def test_calibration_spread_holds_the_false_alarm_rate_on_bursts():
    """On bursty NIS the lag-1 model sets the 50-sample threshold far too low (the window sums
    cross it again and again), the measured spread does not; on white chi2(3) samples the spread
    leaves the thresholds within a few per cent of the lag-1 model's."""
    rng = np.random.default_rng(21)
    n_cal, c = 2000, 50
    cal_x, run_x = _bursty(rng, n_cal), _bursty(rng, 200_000)
    lag1, spread = NisCalibration(0.0, 20.0), NisCalibration(0.0, 20.0, block=c)
    for i, v in enumerate(cal_x):
        lag1.add(i * 0.01, float(v))
        spread.add(i * 0.01, float(v))
    assert spread.block_factor() > 3.0 * 1.5                  # measured h against lag-1's ~1.x
    sums = np.convolve(run_x, np.ones(c), "valid")
    up_lag1 = window_thresholds(c, 1e-4, 0.0, *lag1.scale())[0][-1]
    up_spread = window_thresholds(c, 1e-4, 0.0, *spread.scale())[0][-1]
    assert up_spread > up_lag1
    assert np.mean(sums > up_lag1) > 2e-3                      # 20 times pfa and more (seeds 21-23: 29-80)
    assert np.mean(sums > up_spread) < 5e-4                    # (seeds 21-23: 0)
    # white samples: the spread changes little; without block no block state is kept
    white = NisCalibration(0.0, 20.0, block=c)
    plain = NisCalibration(0.0, 20.0)
    for i, v in enumerate(_chi2_3(rng, n_cal)):
        white.add(i * 0.01, float(v))
        plain.add(i * 0.01, float(v))
    u_w = window_thresholds(c, 1e-8, 0.0, *white.scale())[0][-1]
    u_p = window_thresholds(c, 1e-8, 0.0, *plain.scale())[0][-1]
    assert u_p <= u_w < 1.1 * u_p
    assert "nb" not in plain.get_state() and white.get_state()["nb"] == n_cal // c


def test_calibration_spread_state_round_trip_and_configs():
    from estimator_fmu.config import ConfigError
    rng = np.random.default_rng(4)
    cfg = DetectorConfig(arming_delay_s=1.0, calibration_s=5.0, calibration_spread=True)
    a, b = GyroFaultDetector(cfg), GyroFaultDetector(cfg)
    assert a.calibration.block == cfg.window
    _feed(a, rng, 0.0, 3.33, 0.2)                                   # mid-block, mid-calibration
    b.set_state(a.get_state())
    for det in (a, b):
        _feed(det, np.random.default_rng(1), 3.33, 20.0, 0.2)
    assert a.get_state() == b.get_state() and a.upper_threshold == b.upper_threshold
    assert a.calibration.nb > 0
    mon = SensorMonitor("mag", SensorTestConfig(window=40, calibration_s=20.0, calibration_spread=True), 5.0)
    assert mon.calibration.block == 40
    assert SensorMonitor("mag", SensorTestConfig(window=40, calibration_s=20.0), 5.0).calibration.block == 0
    with pytest.raises(ConfigError, match="calibration_spread: must be a bool"):
        SensorTestConfig(calibration_spread=1)


def test_calibration_spread_reaches_the_tests_from_the_slave_and_a_campaign():
    s = make_slave(noise_profile="realistic", nis_calibration_spread=True)
    assert s.core.detector.calibration.block == s.core.detector.config.window
    assert all(s.core.monitors[n].calibration.block == s.core.monitors[n].config.window
               for n in ("mag", "gps_pos", "gps_vel"))
    assert make_slave(noise_profile="realistic").core.detector.calibration.block == 0
    from cosim.studies.campaign.params import make_params, params_hash
    p = make_params({"noise": "realistic", "nis_calibration_spread": True})
    assert p.detector().calibration_spread and p.fault_tolerance_config().mag.calibration_spread
    assert p.scenario().parameters["FTCEKF"]["nis_calibration_spread"] is True
    assert "nis_calibration_spread" not in make_params({}).scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"nis_calibration_spread": False}))

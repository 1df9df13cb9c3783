"""Fault tests that stay valid on real sensors: window thresholds calibrated over an
interval after arming, and a stuck check that knows the quantization.

Used by the gyro detector (:mod:`estimator_fmu.detector`) and the per-sensor
monitors (:mod:`estimator_fmu.monitor`); docs/fault-tolerance.md, "Real sensors".

Window thresholds
-----------------
A healthy sensor on a consistent filter gives NIS ~ chi2(3) per sample, and the
sum of c independent samples is chi2(3c).  With an R that is not the true noise
(a bias counted as noise, a correlated GPS error, model mismatch) neither holds:
the mean is off 3, the spread off 6, and successive samples are correlated.  The
calibration measures, over ``calibration_s`` after arming, the NIS mean m, its
variance v and its lag-1 autocorrelation r, and models one sample and the window sum
of c samples by moment-matched scaled chi-squares (Satterthwaite):

    NIS ~ a chi2(k1),           a = v / (2 m),   k1 = 2 m^2 / v,
    W_c ~ a h_c chi2(k1 c / h_c),   h_c = (1 + r) / (1 - r) - 2 r (1 - r^c) / (c (1 - r)^2),

whose mean c m and variance c v h_c are exactly those of a sum of c successive samples of
an AR(1) sequence with that mean, variance and correlation (:func:`ar1_sum_factor`; h_1 = 1,
h_c -> (1 + r) / (1 - r) for c >> 1 / (1 - r)).  The short sums matter: a test restarted
after a re-admission starts at c = 1, and a per-sample test (window 1, the GPS position of a
receiver whose error is correlated over a minute) is c = 1 throughout; the asymptotic factor
there counted one sample's spread (1 + r) / (1 - r) times, 20 times for the realistic GPS
position, and set its one-sample threshold at 4 times the chi-square one.  The uncalibrated
test is the case m = 3, v = 6, r = 0 (a = 1, k1 = 3, h_c = 1): bit for bit the plain chi2(3c)
quantiles.  The correlation is taken in [0, r_max], (1 + r_max) / (1 - r_max) =
:data:`MAX_CORRELATION_FACTOR`.
The calibrated mean is clamped to [3 / MAX_SCALE, 3 MAX_SCALE]: a sensor that
is already far off during the calibration is not calibrated into health.  And a
calibration only ever relaxes a test (:func:`window_thresholds`): the upper
threshold is never below the plain chi-square one, the lower never above.

The degrees of freedom per sample are capped at 3, k1 <= :data:`MAX_DOF_PER_SAMPLE`
(then a = m / k1).  The NIS of a zero-mean Gaussian 3-vector e ~ N(0, C) against any
S is sum_i l_i chi2(1), l_i the eigenvalues of S^-1 C: mean sum l_i, variance
2 sum l_i^2, so 2 m^2 / v = (sum l_i)^2 / sum l_i^2 <= 3 (Cauchy-Schwarz) for every R.
A calibration that measures more (v < 2 m^2 / 3) is seeing a *bias* in the innovation,
NIS = |b + e|^2, whose |b|^2 adds to the mean and little to the variance: a filter's
systematic error (in the ``realistic`` hover, CEKF2's 0.8 m/s velocity error from the tilt
its magnetometer hard-iron offset gives it: gps_vel NIS mean 45 with variance 30, k1 ~ 100).
Such a bias drifts on the filter's own time scales (minutes), which a calibration of
20 s cannot see; with k1 ~ 100 the threshold at 1e-8 sat 12 % above the mean, and the
bias's drift crossed it first in all 8 nominal hovers of 60_realistic.toml.  With the cap
the calibration claims no more than "R is off by the factor m / 3": without correlation
W_c ~ (m / 3) chi2(3 c), whose threshold at 1e-8 over 50 samples is 1.79 m.

Stuck check
-----------
An unquantized sensor never repeats a float (stuck_count = 3 is then safe).  A
quantized one repeats codes: with white noise of std sigma on a constant signal
at offset u of an LSB L, n successive codes are all equal with probability

    p_n(u) = sum_j P_j(u)^n,   P_j(u) = Phi((j + 1/2 - u) L / sigma) - Phi((j - 1/2 - u) L / sigma).

The run length n that fails the test is the smallest with 3 max_u p_n(u) <= stuck_pfa
(three axes, the worst offset): a healthy sensor trips the check with at most that
probability per sample.  When p is so close to 1 that no run length works
(noise far below one LSB: a healthy sensor at rest shows one code for ever), the
stuck check is off and :func:`stuck_run_length` returns 0.

A total failure (a zero output, a frozen sensor) repeats **every** axis at once, and the
axes' noises are independent: all three repeat n codes together with probability at most
(max_u p_n(u))^3, so the joint run length, the smallest n with (max_u p_n(u))^3 <= stuck_pfa
(:func:`joint_stuck_run_length`), is a third or so of the per-axis one (the ``realistic``
gyro, 6.6 LSB of noise: 4 codes against 9).  Both checks run; the joint one declares a
total failure sooner, and it needs no NIS calibration: before the calibration's end (20 s
after arming) the stuck checks are a quantized sensor's only fast test.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.special import chdtri, gammaincinv, ndtr

#: Bound on the calibrated NIS scale m / 3 (and its inverse).
MAX_SCALE = 30.0
#: Bound on the correlation factor f = (1 + r) / (1 - r) of the calibration (a long sum's
#: variance over that of independent samples).
MAX_CORRELATION_FACTOR = 50.0
_R_MAX = (MAX_CORRELATION_FACTOR - 1.0) / (MAX_CORRELATION_FACTOR + 1.0)
#: Bound on the calibrated degrees of freedom per NIS sample, k1 (module docstring): the
#: most a zero-mean 3-vector innovation can have, whatever its covariance.
MAX_DOF_PER_SAMPLE = 3.0
#: Largest stuck run length (beyond it the check is off: a stuck sensor would take too long).
MAX_STUCK_RUN = 10_000

_NAN = float("nan")


def ar1_sum_factor(c: int, r: float) -> float:
    """h_c = Var(sum of c successive samples) / (c Var(one sample)) of a stationary AR(1)
    sequence with lag-1 correlation r in [0, 1): 1 + 2 sum_{k=1}^{c-1} (1 - k / c) r^k."""
    if r == 0.0 or c <= 1:
        return 1.0
    return (1.0 + r) / (1.0 - r) - 2.0 * r * (1.0 - r ** c) / (c * (1.0 - r) ** 2)


#: (a, k1, r) of a consistent filter's NIS: chi2(3) per sample, uncorrelated (no calibration)
PLAIN_MODEL: tuple[float, float, float] = (1.0, 3.0, 0.0)


def sum_model(c: int, a: float = PLAIN_MODEL[0], k1: float = PLAIN_MODEL[1], r: float = PLAIN_MODEL[2]) -> tuple[float, float]:
    """(a_c, k_c) of the window sum of c samples, W_c ~ a_c chi2(k_c), for the per-sample
    model NIS ~ a chi2(k1) with lag-1 correlation r (module docstring)."""
    h = ar1_sum_factor(c, r)
    return a * h, k1 * c / h


def window_thresholds(n: int, pfa_upper: float, pfa_lower: float, a: float = PLAIN_MODEL[0],
                      k1: float = PLAIN_MODEL[1], r: float = PLAIN_MODEL[2]) -> tuple[list[float], list[float]]:
    """Thresholds on the window sum of c = 1..n NIS samples, W_c ~ a_c chi2(k_c)
    (:func:`sum_model` of the per-sample model (a, k1, r)): (upper, lower) lists of n values;
    the lower ones are -inf when pfa_lower = 0.

    A calibrated model (a, k1, r) != (1, 3, 0) only ever relaxes a test: the upper
    threshold is the larger of the calibrated and the plain chi2(3c) one, the lower
    the smaller.  A sensor quieter than its R (a bias counted as noise and absorbed by
    the state) keeps the plain upper test, so an error the size of its R is not a
    fault; one noisier than its R keeps the plain lower test."""
    if (a, k1, r) == PLAIN_MODEL:
        up = [float(chdtri(3.0 * c, pfa_upper)) for c in range(1, n + 1)]
        lo = ([float(2.0 * gammaincinv(1.5 * c, pfa_lower)) for c in range(1, n + 1)]
              if pfa_lower > 0.0 else [-math.inf] * n)
        return up, lo
    models = [sum_model(c, a, k1, r) for c in range(1, n + 1)]
    up = [ac * float(chdtri(kc, pfa_upper)) for ac, kc in models]
    lo = ([ac * float(2.0 * gammaincinv(0.5 * kc, pfa_lower)) for ac, kc in models]
          if pfa_lower > 0.0 else [-math.inf] * n)
    pu, pl = window_thresholds(n, pfa_upper, pfa_lower)
    up = [max(x, y) for x, y in zip(up, pu)]
    lo = [min(x, y) for x, y in zip(lo, pl)]
    return up, lo


def noise_floor_lower(S, noise_var: float, c: int, pfa_lower: float) -> float:
    """Lower ``pfa_lower`` quantile of the sum of c NIS samples of the sensor's noise alone
    against the innovation covariance ``S`` (3x3 nested sequence), noise variance ``noise_var``
    per axis [the sensor's unit squared]: the least a healthy sensor gives.

    The innovation nu = z - h(X_bar) holds the reading's noise and the prediction error, which
    depends on earlier readings only: Var(nu) >= noise_var I, and the NIS of the noise alone is
    sum_i l_i chi2(1), l_i = noise_var eig(S^-1), white from sample to sample.  Moment-matched
    (a chi2(k) per sample, a = noise_var tr(S^-2) / tr(S^-1), k = tr(S^-1)^2 / tr(S^-2)), c
    samples give a chi2(k c).  A calibrated lower test (:func:`window_thresholds`) is set at the
    NIS level of the calibration interval, which holds the prediction error of its flight phase;
    where the model predicts better (smoother flight, while the filter's S keeps its process
    noise) a healthy sensor's NIS falls towards this floor, so the lower test fails only below
    both.  NaN if S is not positive definite."""
    a, b, cc = float(S[0][0]), float(S[0][1]), float(S[0][2])
    d, e, f = float(S[1][1]), float(S[1][2]), float(S[2][2])
    # adjugate of the symmetric S; S^-1 = adj / det
    A, B, C = d * f - e * e, cc * e - b * f, b * e - cc * d
    D, E, F = a * f - cc * cc, b * cc - a * e, a * d - b * b
    det = a * A + b * B + cc * C
    if not (det > 0.0 and a > 0.0 and A > 0.0):
        return _NAN
    t1 = (A + D + F) / det
    t2 = (A * A + D * D + F * F + 2.0 * (B * B + C * C + E * E)) / (det * det)
    k = t1 * t1 / t2
    return noise_var * t2 / t1 * float(2.0 * gammaincinv(0.5 * k * c, pfa_lower))


#: Noise-to-LSB ratio above which :func:`run_probability` takes the closed form of the sum
#: (the codes then sample the normal density finely: sum_j P_j^n = (s sqrt(2 pi))^(1-n) / sqrt(n),
#: whatever the offset; at s = 60 it is above the sum by 1e-5 relative for n = 2 and 2e-4 for
#: n = 20: a run length at most one code longer, never shorter).  The sum itself would need
#: arrays of 16 s codes per offset.
_FINE_RATIO = 50.0


def _run_probability_fn(noise_std: float, lsb: float):
    """n -> max over the offset u of sum_j P_j(u)^n (module docstring), for lsb > 0 < noise_std."""
    s = noise_std / lsb                               # noise in LSBs
    if s > _FINE_RATIO:
        c = s * math.sqrt(2.0 * math.pi)
        return lambda n: min(1.0, c ** (1 - n) / math.sqrt(n))
    half = int(math.ceil(8.0 * s)) + 2
    u = np.arange(64)[:, None] / 64.0
    j = np.arange(-half, half + 1)[None, :]
    P = ndtr((j + 0.5 - u) / s) - ndtr((j - 0.5 - u) / s)
    return lambda n: min(1.0, float(np.max(np.sum(P ** n, axis=1))))


def run_probability(noise_std: float, lsb: float, n: int) -> float:
    """Worst case over the signal's offset within an LSB of the probability that ``n``
    successive codes of a quantized reading with white noise ``noise_std`` are all equal:
    max over u of sum_j P_j(u)^n (a constant signal: the hover, the worst case)."""
    if lsb <= 0.0:
        return 0.0
    if noise_std <= 0.0:
        return 1.0
    return _run_probability_fn(noise_std, lsb)(n)


def repeat_probability(noise_std: float, lsb: float) -> float:
    """:func:`run_probability` of two codes: two successive codes equal."""
    return run_probability(noise_std, lsb, 2)


def stuck_run_length(noise_std: float, lsb: float, stuck_pfa: float, axes: int = 3) -> int:
    """Smallest run n of identical codes with ``axes`` x :func:`run_probability` <= ``stuck_pfa``:
    a healthy sensor fails the stuck check with at most that probability per sample; 0 (no
    stuck check) when none up to :data:`MAX_STUCK_RUN` (noise far below one LSB)."""
    if lsb <= 0.0:
        return 2
    if noise_std <= 0.0:
        return 0
    prob = _run_probability_fn(noise_std, lsb)
    if axes * prob(MAX_STUCK_RUN) > stuck_pfa:
        return 0
    lo, hi = 1, MAX_STUCK_RUN              # prob(lo) > pfa/axes >= prob(hi): bisect (prob falls with n)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if axes * prob(mid) <= stuck_pfa:
            hi = mid
        else:
            lo = mid
    return max(2, hi)


def joint_stuck_run_length(noise_std: float, lsb: float, stuck_pfa: float) -> int:
    """Smallest run n of identical codes on all three axes at once with
    :func:`run_probability` ** 3 <= ``stuck_pfa`` (module docstring): independent noise per
    axis, each at its worst offset; 0 when none up to :data:`MAX_STUCK_RUN`."""
    if lsb <= 0.0:
        return 2
    if noise_std <= 0.0:
        return 0
    prob = _run_probability_fn(noise_std, lsb)
    if prob(MAX_STUCK_RUN) ** 3 > stuck_pfa:
        return 0
    lo, hi = 1, MAX_STUCK_RUN
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if prob(mid) ** 3 <= stuck_pfa:
            hi = mid
        else:
            lo = mid
    return max(2, hi)


def effective_joint_stuck_count(cfg) -> int:
    """The joint (all three axes) stuck run length a test config flies, 0 when it adds nothing
    to :func:`effective_stuck_count`: the check off, the readings unquantized (a float never
    repeats, the per-axis run is already the shortest) or the joint run no shorter.  Never
    below the config's ``stuck_count`` (a lower bound, as for the per-axis run)."""
    per_axis = effective_stuck_count(cfg)
    if per_axis == 0 or not cfg.lsb:
        return 0
    n = joint_stuck_run_length(cfg.noise_std, cfg.lsb, cfg.stuck_pfa)
    n = 0 if n == 0 else max(cfg.stuck_count, n)
    return n if 0 < n < per_axis else 0


def effective_stuck_count(cfg) -> int:
    """The stuck run length a windowed test config (DetectorConfig / SensorTestConfig) flies:
    its ``stuck_count``, raised to :func:`stuck_run_length` when its readings are quantized
    (``lsb`` > 0); 0 (off) if the check is off or cannot tell a stuck sensor from a quiet one."""
    if cfg.stuck_count == 0 or not cfg.lsb:          # off, unquantized (0) or not resolved (None)
        return cfg.stuck_count
    n = stuck_run_length(cfg.noise_std, cfg.lsb, cfg.stuck_pfa)
    return 0 if n == 0 else max(cfg.stuck_count, n)


#: Fewest complete blocks of ``block`` samples from which NisCalibration measures the window
#: sums' spread (fewer: the AR(1) model alone; 40 blocks estimate a variance to about 23 %).
MIN_SPREAD_BLOCKS = 20


def ar1_correlation_for_factor(c: int, h: float, r_min: float = 0.0) -> float:
    """The lag-1 correlation r in [r_min, r_max] whose :func:`ar1_sum_factor` over ``c``
    samples is ``h`` (r_max: :data:`MAX_CORRELATION_FACTOR`'s bound; r_min if h is at most
    its factor, r_max if h is beyond r_max's).  Bisection: the factor rises with r."""
    lo, hi = max(0.0, r_min), _R_MAX
    if c <= 1 or h <= ar1_sum_factor(c, lo):
        return lo
    if h >= ar1_sum_factor(c, hi):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ar1_sum_factor(c, mid) < h:
            lo = mid
        else:
            hi = mid
    return hi


class NisCalibration:
    """Running moments of the NIS over [start_s, start_s + length_s) (module docstring).

    :meth:`add` takes each finite NIS sample; once a sample at or after the end
    arrives, :attr:`done` is set and :meth:`scale` gives (a, k1, r).

    ``block`` > 0 (the test's window, ``calibration_spread``): the sums of successive
    blocks of that many samples are measured too, and when their variance is larger than
    the AR(1) model's (c v h_c), r is raised until h_c matches it (:meth:`scale`).  The
    lag-1 correlation sees one step; an innovation whose error comes in bursts of seconds
    (a model mismatch that the manoeuvre drives, a gust) has window sums far more spread
    than that predicts: 8 times on a mismatched helix (docs/fault-tolerance.md)."""

    def __init__(self, start_s: float, length_s: float, block: int = 0) -> None:
        self.start_s = float(start_s)
        self.end_s = float(start_s) + float(length_s)
        self.block = int(block)
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.s1 = self.s2 = self.s12 = 0.0
        self.first = self.last = _NAN
        self.done = False
        # blocks of ``block`` samples: the running block sum and its count, and the number,
        # sum and sum of squares of the complete block sums
        self.b_sum, self.b_n = 0.0, 0
        self.nb, self.bs1, self.bs2 = 0, 0.0, 0.0

    def add(self, t_s: float, nis: float) -> bool:
        """Take one sample; True exactly once: when the interval has just ended."""
        if self.done:
            return False
        if t_s >= self.end_s - 1e-9:
            self.done = True
            return True
        if t_s >= self.start_s - 1e-9 and nis == nis:
            if self.n:
                self.s12 += nis * self.last
            else:
                self.first = nis
            self.n += 1
            self.s1 += nis
            self.s2 += nis * nis
            self.last = nis
            if self.block:
                self.b_sum += nis
                self.b_n += 1
                if self.b_n == self.block:
                    self.nb += 1
                    self.bs1 += self.b_sum
                    self.bs2 += self.b_sum * self.b_sum
                    self.b_sum, self.b_n = 0.0, 0
        return False

    def block_factor(self) -> float:
        """Measured h = Var(block sum) / (block Var(one sample)) over the complete blocks
        (unbiased block variance); NaN without ``block`` or with fewer than
        :data:`MIN_SPREAD_BLOCKS` blocks or no sample variance."""
        nb = self.nb
        if not self.block or nb < MIN_SPREAD_BLOCKS:
            return _NAN
        m, v, _ = self.moments()
        if v <= 0.0:
            return _NAN
        bm = self.bs1 / nb
        bv = max(self.bs2 - nb * bm * bm, 0.0) / (nb - 1)
        return bv / (self.block * v)

    def moments(self) -> tuple[float, float, float]:
        """(mean, variance, lag-1 autocorrelation) of the samples taken (3, 6, 0 with fewer than 3)."""
        n = self.n
        if n < 3:
            return 3.0, 6.0, 0.0
        m = self.s1 / n
        v = max(self.s2 / n - m * m, 0.0)
        if v <= 0.0:
            return m, v, 0.0
        c1 = (self.s12 - m * (self.s1 - self.first) - m * (self.s1 - self.last) + (n - 1) * m * m) / (n - 1)
        return m, v, max(-0.99, min(0.99, c1 / v))

    def scale(self) -> tuple[float, float, float]:
        """(a, k1, r) of the per-sample model NIS ~ a chi2(k1) with lag-1 correlation r, from
        the moments, clamped (module docstring): k1 at most :data:`MAX_DOF_PER_SAMPLE` (the
        mean a k1 = m kept), r in [0, r_max]."""
        m, v, r = self.moments()
        m = min(max(m, 3.0 / MAX_SCALE), 3.0 * MAX_SCALE)
        r = min(max(r, 0.0), _R_MAX)
        h = self.block_factor()
        if h == h:                  # the window sums' measured spread, if larger than AR(1)'s
            r = ar1_correlation_for_factor(self.block, h, r)
        k1 = 2.0 * m * m / max(v, 1e-3 * m * m)
        if k1 > MAX_DOF_PER_SAMPLE:
            k1 = MAX_DOF_PER_SAMPLE
        return m / k1, k1, r

    def model(self) -> tuple[float, float, float]:
        """:meth:`scale` once :attr:`done`, else :data:`PLAIN_MODEL` (the thresholds' model)."""
        return self.scale() if self.done else PLAIN_MODEL

    def get_state(self) -> dict:
        enc = (lambda v: v if math.isfinite(v) else repr(v))
        d = {"n": self.n, "s1": self.s1, "s2": self.s2, "s12": self.s12, "first": enc(self.first),
             "last": enc(self.last), "done": self.done}
        if self.block:
            d.update(b_sum=self.b_sum, b_n=self.b_n, nb=self.nb, bs1=self.bs1, bs2=self.bs2)
        return d

    def set_state(self, s: dict) -> None:
        vals = (int(s["n"]), float(s["s1"]), float(s["s2"]), float(s["s12"]), float(s["first"]),
                float(s["last"]), bool(s["done"]))
        blocks = ((float(s["b_sum"]), int(s["b_n"]), int(s["nb"]), float(s["bs1"]), float(s["bs2"]))
                  if self.block else None)          # every field read before any is set
        self.n, self.s1, self.s2, self.s12, self.first, self.last, self.done = vals
        if blocks is not None:
            self.b_sum, self.b_n, self.nb, self.bs1, self.bs2 = blocks

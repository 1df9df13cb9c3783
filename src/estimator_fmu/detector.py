"""Gyroscope fault detector: the paper's likelihood test (eqs. (45)-(48)) and a
chi-square NIS test (default).

Both work on quantities of CEKF1 computed *before* its update at step k: the
gyro block S_g (3, 3) of the innovation covariance S = H_k1 P_bar H_k1^T + R_k1
(eq. (45)), the gyro innovation nu_g = G_k^m - h_gyro(X_bar) (3,), the
predicted gyro output h_gyro(X_bar) (3,) and the raw reading G_k^m (3,).

"paper" mode, as printed
------------------------
Per gyro axis i, with the scalar S_i = S_g[i, i] ("||S||" of eq. (46) for one
axis) and w_i the selected rate:

    L_i = 1 / sqrt(2 pi S_i) * exp(-rho / 2 * w_i^2 / S_i)        eq. (46)
    NL  = ||(L_1, L_2, L_3)||_2                                    eq. (47)
    fault indicator lambda = 1 if NL >= mu                          eq. (48)

with rho = 0.011 and mu = 3.08125.  w is either the gyro reading
("measurement", default) or the predicted rate h_gyro(X_bar) ("predicted", as
the text says).  A likelihood that *rises* on a fault makes sense only for w =
the reading: NL is largest when every reading is 0, i.e. a dead gyro.  Its
maximum is reached at w = 0 and S_i = R2:

    NL_max = sqrt(3) / sqrt(2 pi R2) = 3.0902   for R2 = 0.05 (rad/s)^2,

just above mu = 3.08125.  The printed mu is thus consistent with this reading
(and with R2 = 0.05): the test fires only when all three readings are nearly
exactly zero *and* P's share of S_g is small (H P_bar H^T below 2.9e-4 on each
axis, 0.6 % of R2).  The same fact makes it fragile: it is tied to R2, it cannot
fire at all once H P_bar H^T exceeds that, and with the paper's gyro noise
(std 0.22 rad/s) healthy readings are often small enough to reach mu: measured
on the Table 3 helix, about 1 healthy sample in 5 has NL >= mu, so the printed
rule false-alarms within a second of arming.  With "predicted" w it can only
see the *estimate* of the rate being near 0, which a healthy slow flight also
gives.  It is kept as a faithful option; "nis" is the default.

"nis" mode (default)
--------------------
The normalized innovation squared of the gyro channels,

    NIS_k = nu_g^T S_g^-1 nu_g  ~  chi2(3)     (consistent filter, healthy gyro),

is summed over a sliding window of N samples (sum ~ chi2(3N)) and tested on
both tails with chi-square quantiles computed once (``scipy.special.chdtri`` and
``gammaincinv``: the functions behind ``scipy.stats.chi2.isf``/``ppf``, which
give the same values without the second of import time ``scipy.stats`` costs
every process that loads the FMU):

* upper tail (P = pfa_upper): bias, garbage, a noise increase, or a dead gyro
  whose true rates are large compared with the noise;
* lower tail (P = pfa_lower), "variance collapse": a dead gyro outputs exact
  zeros with no noise, so with a large gyro noise (R2 = 0.05) the innovation
  shrinks to -h_gyro(X_bar) (|omega| ~ 0.17 rad/s on the helix), NIS collapses
  far below its mean 3.  Requires R2 to be the true noise variance; with a calibrated
  test (real sensors, estimator_fmu.calibration) the NIS must also fall below the
  noise's own floor (:func:`~estimator_fmu.calibration.noise_floor_lower`), the
  least a healthy gyro gives against the current S;

plus a stuck-output check: a dead sensor repeats bit-identical values, so
``stuck_count`` consecutive identical readings on any axis fail the test (on a quantized
gyro a longer run, and a shorter one on all three axes at once: estimator_fmu.calibration;
readings at the gyro's range, ``saturation``, excepted: a rate past the range repeats the clip value;
in a realistic figure-8 the SMC's roll rate passed 250 deg/s for 0.11 s).  A
non-finite reading on any axis fails the test too, and so does a NIS that cannot
be computed (S_g not positive definite or holding a NaN: "nis_undefined").  Tests start after
``arming_delay_s`` (start-up convergence from X0) and with a full window; a
fault is declared after ``persistence`` consecutive failing tests and then
latches.

Defaults (chosen on campaigns, docs/campaigns.md): pfa 1e-8 on both tails
(no false alarm in 1000 nominal 200 s helix flights; 1e-6 gave 4) and
stuck_count 3 with persistence 3 (a zero or stuck gyro declared 0.04 / 0.03 s
after the onset).  The simulated gyro is not quantized, so a healthy one never
repeats a value; a real gyro whose noise spans a few LSB does, and
``stuck_count`` must then be chosen against its quantization (or 0, leaving the
chi-square tails, which detect a dead gyro in flight within ~0.3 s).

Detectability (PAPER-NOTES): in a steady hover the true rates are 0, so a
zero-output gyro has exactly the mean of a healthy one and a mean (upper-tail)
test cannot see it (tested); only the vanished noise (lower tail, when R2 is
the true noise) or the exact repeats (stuck check) reveal it, and with a
noise-free gyro nothing could.  In flight (|omega| ~ 0.17 rad/s on the helix,
far more with the closed-loop controller chatter) the innovation itself shows it.
"""
from __future__ import annotations

import math

from estimator_fmu.calibration import (PLAIN_MODEL, NisCalibration, effective_joint_stuck_count, effective_stuck_count,
                                       noise_floor_lower,
                                       window_thresholds)
from estimator_fmu.config import DetectorConfig

_NAN = float("nan")
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _enc(v: float):
    return v if math.isfinite(v) else repr(v)


def nis3(nu, S) -> float:
    """nu^T S^-1 nu for a 3-vector ``nu`` and a symmetric PD (3, 3) ``S`` (Cholesky on floats).

    Returns NaN if S is not positive definite.
    """
    a, b, c = float(S[0][0]), float(S[0][1]), float(S[0][2])
    d, e, f = float(S[1][1]), float(S[1][2]), float(S[2][2])
    n1, n2, n3 = float(nu[0]), float(nu[1]), float(nu[2])
    if a <= 0.0:
        return _NAN
    l11 = math.sqrt(a)
    l21, l31 = b / l11, c / l11
    t = d - l21 * l21
    if t <= 0.0:
        return _NAN
    l22 = math.sqrt(t)
    l32 = (e - l31 * l21) / l22
    t = f - l31 * l31 - l32 * l32
    if t <= 0.0:
        return _NAN
    l33 = math.sqrt(t)
    # forward substitution L y = nu; NIS = |y|^2
    y1 = n1 / l11
    y2 = (n2 - l21 * y1) / l22
    y3 = (n3 - l31 * y1 - l32 * y2) / l33
    return y1 * y1 + y2 * y2 + y3 * y3


def stuck_runs(z, last: list, run: list, sat: float) -> bool:
    """Advance the stuck-output run lengths by one gyro reading; True if a value is not finite.

    ``run[i]`` counts the bit-identical consecutive readings of axis i ending with ``z[i]``
    (``last`` holds the previous reading; both are updated in place).  A non-finite value
    ends its run (0); so does a reading at the clip (|z| >= ``sat`` [rad/s], 0 = no clip): a
    rate past the range repeats the clip value, which is the gyro's saturation, not a stuck
    output.  One implementation for :class:`GyroFaultDetector` and the arrival-time watch of
    :class:`estimator_fmu.delay.DelayedFusion`."""
    bad = False
    for i in (0, 1, 2):
        v = z[i]
        if not math.isfinite(v):
            run[i] = 0
            bad = True
        elif sat and abs(v) >= sat:
            run[i] = 0
        elif v == last[i]:
            run[i] += 1
        else:
            run[i] = 1
        last[i] = v
    return bad


def stuck_failing(run: list, stuck_count: int, joint_stuck_count: int) -> bool:
    """The stuck check: a run of ``stuck_count`` identical readings on any axis, or of
    ``joint_stuck_count`` on all three at once (0 = that check off)."""
    return bool((stuck_count and (run[0] >= stuck_count or run[1] >= stuck_count or run[2] >= stuck_count))
                or (joint_stuck_count and min(run) >= joint_stuck_count))


def paper_likelihood(w, S, rho: float) -> tuple[float, tuple[float, float, float]]:
    """NL of eq. (47) and the per-axis L_i of eq. (46).

    Parameters
    ----------
    w : sequence of 3 float
        Rate entering eq. (46) [rad/s] (reading or prediction).
    S : array_like, shape (3, 3)
        Gyro block of S = H_k1 P_bar H_k1^T + R_k1 (eq. (45)) [(rad/s)^2];
        only its diagonal is used.
    rho : float
        Penalty of eq. (46).
    """
    L = []
    for i in range(3):
        s = float(S[i][i])
        wi = float(w[i])
        # eq. (46): L = 1 / sqrt(2 pi ||S||) exp(-rho / 2 S^-1 w^2), per axis
        L.append(_INV_SQRT_2PI / math.sqrt(s) * math.exp(-0.5 * rho * wi * wi / s))
    # eq. (47): NL = ||L||
    return math.sqrt(L[0] * L[0] + L[1] * L[1] + L[2] * L[2]), (L[0], L[1], L[2])


class GyroFaultDetector:
    """Gyroscope fault detector (see the module docstring).

    Parameters
    ----------
    config : DetectorConfig
        Mode and thresholds.

    Attributes
    ----------
    statistic : float
        "nis": the window mean of NIS (expected 3 on a healthy gyro);
        "paper": NL of eq. (47).  NaN before the first finite sample.
    nis : float
        NIS of the last sample (NaN if its reading was not finite; "nis" mode).
    likelihood : tuple of 3 float
        L_i of eq. (46) of the last sample ("paper" mode).
    failing : bool
        Result of the last test (True = failing), False while not armed.
    fault_flag : bool
        Latched fault declaration (lambda of eq. (48) after persistence).
    detection_time_s : float or None
        Time of the declaration [s].
    reason : str
        Why the declaring test failed: comma-separated subset of
        "nis_upper", "nis_lower", "nis_undefined", "stuck", "nan", "likelihood".
    upper_mean, lower_mean : float
        The NIS window thresholds divided by N (same scale as ``statistic``);
        ``lower_mean`` is -inf when the lower test is disabled.
    healthy_mean : float
        The mean of ``statistic`` on a healthy gyro: 3, or the calibrated per-sample mean.
    """

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        if not isinstance(config, DetectorConfig):
            raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
        self.config = config
        self._paper = config.mode == "paper"
        self._w_meas = config.paper_w_source == "measurement"
        n = config.window
        self._n = n
        # thresholds on the window sum of NIS ~ chi2(3N), computed once (and again at the end
        # of the NIS calibration, estimator_fmu.calibration):
        # upper: chi2.isf(pfa_upper, 3N); lower: chi2.ppf(pfa_lower, 3N) = 2 P^-1(3N/2, pfa_lower)
        self._set_thresholds(*PLAIN_MODEL)
        # the stuck run length, raised for a quantized gyro (config.lsb > 0); 0 = off
        self.stuck_count = effective_stuck_count(config)
        self._stuck = self.stuck_count
        # the shorter run that fails when all three axes repeat at once (a total failure); 0 = none
        self.joint_stuck_count = effective_joint_stuck_count(config)
        self._joint = self.joint_stuck_count
        # gyro readings at its range (|z| >= saturation) start no stuck run; 0 = no clip
        self._sat = config.saturation or 0.0
        self._persist = config.persistence
        self._arm_s = config.arming_delay_s
        # NIS calibration over [arming, arming + calibration_s): the NIS tests wait for its end;
        # it is kept through reset() (a re-admitted gyro is the same sensor on the same filter)
        self.calibration = (NisCalibration(config.arming_delay_s, config.calibration_s,
                                           config.window if config.calibration_spread else 0)
                            if config.mode == "nis" and config.calibration_s else None)
        # a calibrated lower test fails only below the gyro noise's own floor too
        # (calibration.noise_floor_lower): white noise and quantization [(rad/s)^2]
        self._floor_var = ((config.noise_std or 0.0) ** 2 + (config.lsb or 0.0) ** 2 / 12.0
                           if self.calibration is not None and config.pfa_lower > 0.0 else 0.0)
        self.reset()

    def _set_thresholds(self, a: float, k1: float, r: float = 0.0) -> None:
        cfg = self.config
        up, lo = window_thresholds(self._n, cfg.pfa_upper, cfg.pfa_lower, a, k1, r)
        self.upper_threshold, self.lower_threshold = up[-1], lo[-1]
        self.upper_mean = self.upper_threshold / self._n
        self.lower_mean = self.lower_threshold / self._n
        self.healthy_mean = a * k1         # the per-sample NIS mean of the (calibrated) model

    def reset(self) -> None:
        """Back to the state before the first sample."""
        self._buf = [0.0] * self._n      # NIS ring buffer
        self._head = 0                    # next slot to write
        self._count = 0                   # samples in the buffer (<= N)
        self._last = [_NAN, _NAN, _NAN]   # previous gyro reading [rad/s]
        self._run = [0, 0, 0]             # length of the current run of identical readings
        self._consec = 0                  # consecutive failing armed tests
        self.statistic = _NAN
        self.nis = _NAN
        self.likelihood = (_NAN, _NAN, _NAN)
        self.failing = False
        self.fault_flag = False
        self.detection_time_s: float | None = None
        self.reason = ""

    # ------------------------------------------------------------------ step
    def step(self, t_s: float, z_gyro, nu_gyro, S_gyro, h_gyro) -> bool:
        """Test one sample; returns the (latched) fault flag.

        Parameters
        ----------
        t_s : float
            Time of the measurement [s].
        z_gyro : sequence of 3 float
            Raw gyro reading [rad/s] (may be non-finite).
        nu_gyro : sequence of 3 float
            Innovation z_gyro - h_gyro(X_bar) of CEKF1 [rad/s] (used only if z is finite).
        S_gyro : array_like, shape (3, 3)
            Gyro block of CEKF1's S before the update [(rad/s)^2] (eq. (45)).
        h_gyro : sequence of 3 float
            Predicted gyro output h_gyro(X_bar) [rad/s].
        """
        z = [float(z_gyro[0]), float(z_gyro[1]), float(z_gyro[2])]
        # stuck-output run lengths (bit-identical consecutive readings per axis)
        run = self._run
        bad = stuck_runs(z, self._last, run, self._sat)
        reasons = ["nan"] if bad else []
        if self._paper:
            w = z if self._w_meas else h_gyro
            nl, self.likelihood = paper_likelihood(w, S_gyro, self.config.rho)
            self.statistic = nl
            # eq. (48): lambda = 1 if NL >= mu (a NaN NL fails too)
            if not nl < self.config.mu:
                reasons.append("likelihood")
        else:
            if bad:
                self.nis = _NAN
            else:
                self.nis = v = nis3(nu_gyro, S_gyro)
                if v == v:
                    self._buf[self._head] = v
                    self._head = (self._head + 1) % self._n
                    if self._count < self._n:
                        self._count += 1
                    wsum = math.fsum(self._buf)       # exact, independent of the ring order
                    self.statistic = wsum / self._count
                    cal = self.calibration
                    if cal is not None and not cal.done and cal.add(t_s, v):
                        self._set_thresholds(*cal.scale())
                    if self._count == self._n and (cal is None or cal.done):
                        # window sum ~ chi2(3N) under a healthy gyro
                        if wsum > self.upper_threshold:
                            reasons.append("nis_upper")
                        elif wsum < self.lower_threshold and not (
                                self._floor_var > 0.0 and wsum >= noise_floor_lower(
                                    S_gyro, self._floor_var, self._n, self.config.pfa_lower)):
                            # (a calibrated test: and below the noise's own floor, calibration.py)
                            reasons.append("nis_lower")
                else:
                    # S_g not positive definite (or a NaN in it): a test that cannot be
                    # evaluated fails; it is never a pass
                    reasons.append("nis_undefined")
            if stuck_failing(run, self._stuck, self._joint):
                reasons.append("stuck")
        armed = t_s >= self._arm_s - 1e-9
        self.failing = armed and bool(reasons)
        if armed and not self.fault_flag:
            self._consec = self._consec + 1 if reasons else 0
            if self._consec >= self._persist:
                self.fault_flag = True
                self.detection_time_s = float(t_s)
                self.reason = ",".join(reasons)
        return self.fault_flag

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """Complete state (window buffer, counters, latch, last readings), strict JSON."""
        return {
            "buf": [_enc(v) for v in self._buf], "head": self._head, "count": self._count,
            "last": [_enc(v) for v in self._last], "run": list(self._run), "consec": self._consec,
            "statistic": _enc(self.statistic), "nis": _enc(self.nis),
            "likelihood": [_enc(v) for v in self.likelihood], "failing": bool(self.failing),
            "fault_flag": bool(self.fault_flag), "detection_time_s": self.detection_time_s,
            "reason": self.reason,
            "calibration": None if self.calibration is None else self.calibration.get_state(),
        }

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result."""
        buf = [float(v) for v in state["buf"]]
        if len(buf) != self._n:
            raise ValueError(f"detector state: window of {len(buf)} samples, this detector has {self._n}")
        self._buf = buf
        self._head = int(state["head"])
        self._count = int(state["count"])
        self._last = [float(v) for v in state["last"]]
        self._run = [int(v) for v in state["run"]]
        self._consec = int(state["consec"])
        self.statistic = float(state["statistic"])
        self.nis = float(state["nis"])
        self.likelihood = tuple(float(v) for v in state["likelihood"])
        self.failing = bool(state["failing"])
        self.fault_flag = bool(state["fault_flag"])
        d = state["detection_time_s"]
        self.detection_time_s = None if d is None else float(d)
        self.reason = str(state["reason"])
        cal = state.get("calibration")
        if (cal is None) != (self.calibration is None):
            raise ValueError("detector state: NIS calibration "
                             f"{'absent' if cal is None else 'present'}, this detector has "
                             f"{'none' if self.calibration is None else 'one'} (calibration_s)")
        if cal is not None:
            self.calibration.set_state(cal)
            self._set_thresholds(*self.calibration.model())

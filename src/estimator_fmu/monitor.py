"""Per-sensor fault test: windowed chi-square NIS, stuck and non-finite checks,
persistence, and re-admission with hysteresis (docs/fault-tolerance.md).

One :class:`SensorMonitor` watches one sensor's 3-vector.  Each sample it is
given the raw reading and the NIS of the sensor's innovation block on the
active filter *before* the update,

    NIS = nu_s^T S_s^-1 nu_s,   nu_s = z_s - h_s(X_bar),   S_s = H_s P_bar H_s^T + R_s,

chi2(3) when the sensor is healthy and the filter consistent.  A test fails
(returns a code of :data:`FAULT_TESTS`) when

* the reading is not finite ("nonfinite");
* the statistic cannot be computed (S_s not positive definite, a NaN): a test
  that cannot be evaluated is a failing test, never a pass ("undefined");
* an axis repeated a bit-identical value ``stuck_count`` times ("stuck"; a reading at
  the sensor's clip, ``saturation``, starts no run);
* the sum of the last c <= N NIS values is above chi2.isf(pfa_upper, 3c)
  ("nis_upper") or below chi2.ppf(pfa_lower, 3c) ("nis_lower").  The window
  quantiles are precomputed for every fill c, so a restarted window tests from
  its first sample.

``persistence`` consecutive failing tests declare the fault (latched, with the
code of the first failing test of the declaring run), or one reading whose NIS is
``gross_factor`` one-sample thresholds out or that is not finite (off by default); a declared sensor whose
tests pass for ``readmit_s`` without a failure is cleared (hysteresis: one
failure restarts the clock).  A sensor declared again after a re-admission
must pass twice as long as the time before (``readmit_s * 2^(n - 1)`` at its
n-th declaration, at most x :data:`MAX_BACKOFF`): an intermittent sensor is
re-admitted ever more rarely instead of flapping.  The monitor keeps testing a declared sensor: the
caller feeds it the NIS against the filter that no longer uses it.
"""
from __future__ import annotations

import math

from scipy.special import chdtri

from estimator_fmu.calibration import (NisCalibration, effective_joint_stuck_count, effective_stuck_count, sum_model,
                                       window_thresholds)
from estimator_fmu.config import SensorTestConfig

#: Which test declared a fault: index = the ``fault_test_<sensor>`` FMU code.
#: "likelihood" is the paper detector's eq. (48); "filter" is not a sensor test
#: (see ftcekf.HANDOVER_REASONS).
FAULT_TESTS: tuple[str, ...] = ("none", "nis_upper", "nis_lower", "stuck", "nonfinite", "undefined",
                                "likelihood")
TEST_CODE = {name: i for i, name in enumerate(FAULT_TESTS)}

#: Largest factor on ``readmit_s`` for a sensor declared again and again.
MAX_BACKOFF = 64.0

_NAN = float("nan")
_NONE, _UPPER, _LOWER, _STUCK, _NONFINITE, _UNDEFINED = range(6)


def _enc(v: float):
    return v if math.isfinite(v) else repr(v)


def nis3_flat(S, b: int, nu, o: int) -> float:
    """nu[o:o+3]^T B^-1 nu[o:o+3] for the symmetric 3x3 block B = S[b:b+9] (row-major,
    flat list) and the innovation list ``nu`` (Cholesky on floats).

    NaN if B is not positive definite (or holds a NaN): the caller counts that as a
    failing test.
    """
    a, bb, c = S[b], S[b + 1], S[b + 2]
    d, e, f = S[b + 4], S[b + 5], S[b + 8]
    if not a > 0.0:
        return _NAN
    l11 = math.sqrt(a)
    l21, l31 = bb / l11, c / l11
    t = d - l21 * l21
    if not t > 0.0:
        return _NAN
    l22 = math.sqrt(t)
    l32 = (e - l31 * l21) / l22
    t = f - l31 * l31 - l32 * l32
    if not t > 0.0:
        return _NAN
    l33 = math.sqrt(t)
    y1 = nu[o] / l11
    y2 = (nu[o + 1] - l21 * y1) / l22
    y3 = (nu[o + 2] - l31 * y1 - l32 * y2) / l33
    return y1 * y1 + y2 * y2 + y3 * y3


class SensorMonitor:
    """Fault test of one sensor (module docstring).

    Parameters
    ----------
    name : str
        Sensor name ("mag", "gyro", "gps_pos", "gps_vel").
    config : SensorTestConfig
        Window, false-alarm probabilities, stuck count, persistence, re-admission time.
    arming_delay_s : float
        No test counts before this time [s] (start-up convergence from X0).

    Attributes
    ----------
    statistic : float
        Window mean of NIS (3 when healthy); NaN before the first computable sample.
    fault : bool
        Latched declaration (cleared on re-admission).
    test_code : int
        Code (:data:`FAULT_TESTS`) of the test that declared the current fault; 0 if none.
    first_fail_s : float or None
        Time of the first failing test of the run that declared the fault [s].
    gross : bool
        The last reading failed the upper test by ``config.gross_factor`` one-sample
        thresholds, or was not finite, with ``gross_factor`` > 0 (declared at once, without
        the persistence).
    """

    def __init__(self, name: str, config: SensorTestConfig, arming_delay_s: float) -> None:
        self.name = name
        self.config = config
        n = config.window
        self._n = n
        self._up, self._lo = window_thresholds(n, config.pfa_upper, config.pfa_lower)
        # the stuck run length, raised for a quantized sensor (config.lsb > 0); 0 = off
        self.stuck_count = effective_stuck_count(config)
        self._stuck = self.stuck_count
        # the shorter run that fails when all three axes repeat at once (a total failure); 0 = none
        self.joint_stuck_count = effective_joint_stuck_count(config)
        self._joint = self.joint_stuck_count
        # readings at the sensor's clip (|z| >= saturation) start no stuck run; 0 = no clip
        self._sat = config.saturation or 0.0
        # NIS calibration over [arming, arming + calibration_s) (estimator_fmu.calibration): the
        # NIS tests wait for its end; kept through reset() and restart_window()
        self.calibration = (NisCalibration(arming_delay_s, config.calibration_s,
                                           config.window if config.calibration_spread else 0)
                            if config.calibration_s else None)
        self._persist = config.persistence
        self._gross = config.gross_factor       # a reading this many one-sample thresholds out: at once
        self._readmit = config.readmit_s
        self._arm_s = arming_delay_s - 1e-9
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample (not declared)."""
        self._last = [_NAN, _NAN, _NAN]
        self._run = [0, 0, 0]
        self.fault = False
        self.test_code = 0
        self.first_fail_s: float | None = None
        self.pass_since_s: float | None = None
        self.n_declared = 0
        self.restart_window()

    def restart_window(self) -> None:
        """Empty the NIS window and the failure run (the filter it was computed on was replaced)."""
        self._buf = [0.0] * self._n
        self._head = 0
        self._count = 0
        self._sum = 0.0
        self._consec = 0
        self._run_start_s: float | None = None
        self._run_code = 0
        self.statistic = _NAN
        self.failing = 0
        self.gross = False

    # ------------------------------------------------------------------ test
    def test(self, t_s: float, z, nis: float) -> int:
        """Test one sample; returns its code (0 = pass).  Updates the window and run lengths.

        Parameters
        ----------
        t_s : float
            Time of the sample [s].
        z : sequence of 3 float
            Raw reading (may be non-finite).
        nis : float
            NIS of the sensor's block before the update (NaN if not computable;
            ignored when the reading is not finite).
        """
        z0, z1, z2 = z
        last, run = self._last, self._run
        code = _NONE
        gross = False
        if not math.isfinite(z0 + z1 + z2):
            run[0] = run[1] = run[2] = 0
            last[0] = last[1] = last[2] = _NAN
            self.failing = _NONFINITE
            self.gross = bool(self._gross)      # with gross errors on: the grossest of them
            return _NONFINITE
        run[0] = run[0] + 1 if z0 == last[0] else 1
        run[1] = run[1] + 1 if z1 == last[1] else 1
        run[2] = run[2] + 1 if z2 == last[2] else 1
        last[0], last[1], last[2] = z0, z1, z2
        sat = self._sat
        if sat:                        # a clipped axis repeats its clip value: no stuck run
            if abs(z0) >= sat:
                run[0] = 0
            if abs(z1) >= sat:
                run[1] = 0
            if abs(z2) >= sat:
                run[2] = 0
        if nis == nis:
            buf, h = self._buf, self._head
            self._sum += nis - buf[h]
            buf[h] = nis
            h += 1
            if h == self._n:
                h = 0
                self._sum = math.fsum(buf)       # exact once per window: no drift of the running sum
            self._head = h
            if self._count < self._n:
                self._count += 1
            c = self._count
            s = self._sum
            self.statistic = s / c
            cal = self.calibration
            if cal is not None and not cal.done:
                if cal.add(t_s, nis):
                    self._up, self._lo = window_thresholds(self._n, self.config.pfa_upper,
                                                           self.config.pfa_lower, *cal.scale())
            else:
                if s > self._up[c - 1]:
                    code = _UPPER
                elif s < self._lo[c - 1]:
                    code = _LOWER
                if self._gross and nis > self._gross * self._up[0]:
                    # on the sample alone: a long window's sum may still pass with it
                    code, gross = _UPPER, True
        else:
            code = _UNDEFINED
        st = self._stuck
        if code == _NONE and ((st and (run[0] >= st or run[1] >= st or run[2] >= st))
                              or (self._joint and min(run) >= self._joint)):
            code = _STUCK
        self.failing = code
        self.gross = gross
        return code

    def step(self, t_s: float, z, nis: float) -> int:
        """:meth:`test` plus the declaration / re-admission logic.

        Returns +1 when the fault is declared at this sample, -1 when it is
        cleared (re-admission), 0 otherwise.
        """
        code = self.test(t_s, z, nis)
        if not self.fault:
            if not code:
                self._consec = 0
                return 0
            if t_s < self._arm_s:
                return 0
            if code:
                if self._consec == 0:
                    self._run_start_s, self._run_code = float(t_s), code
                self._consec += 1
                if self._consec >= self._persist or self.gross:
                    self.fault = True
                    self.test_code = self._run_code
                    self.first_fail_s = self._run_start_s
                    self.pass_since_s = None
                    self.n_declared += 1
                    return 1
            return 0
        if t_s < self._arm_s:
            return 0
        # declared: re-admission after readmit_s of passing tests (one failure restarts the clock)
        if code or self._readmit <= 0.0:
            self.pass_since_s = None
            return 0
        if self.pass_since_s is None:
            self.pass_since_s = float(t_s)
        if t_s - self.pass_since_s >= self.readmit_time_s - 1e-9:
            self.fault = False
            self.test_code = 0
            self.first_fail_s = None
            self.pass_since_s = None
            self._consec = 0
            return -1
        return 0

    def withdraw(self) -> None:
        """Undo the declaration just made (isolation named another sensor)."""
        self.fault = False
        self.test_code = 0
        self.first_fail_s = None
        self.n_declared = max(self.n_declared - 1, 0)
        self.restart_window()

    def declare(self, t_s: float, code: int) -> None:
        """Declare the fault from outside (isolation named this sensor)."""
        self.fault = True
        self.test_code = code
        self.first_fail_s = float(t_s)
        self.pass_since_s = None
        self.n_declared += 1

    def sum_threshold(self, count: int) -> float:
        """Upper-tail threshold on a sum of ``count`` NIS samples (calibrated once the NIS
        calibration has ended): a chi2(k_c) quantile times a_c (calibration.sum_model)."""
        plain = float(chdtri(3 * count, self.config.pfa_upper))
        if self.calibration is None or not self.calibration.done:
            return plain
        ac, kc = sum_model(count, *self.calibration.scale())
        return max(plain, ac * float(chdtri(kc, self.config.pfa_upper)))   # (only relaxes)

    @property
    def readmit_time_s(self) -> float:
        """Passing time [s] the current declaration needs for re-admission (with the backoff)."""
        return self._readmit * min(2.0 ** max(self.n_declared - 1, 0), MAX_BACKOFF)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """Complete state, strict JSON."""
        return {"buf": [_enc(v) for v in self._buf], "head": self._head, "count": self._count,
                "sum": _enc(self._sum), "last": [_enc(v) for v in self._last], "run": list(self._run),
                "consec": self._consec, "run_start_s": self._run_start_s, "run_code": self._run_code,
                "statistic": _enc(self.statistic), "failing": self.failing, "fault": self.fault,
                "test_code": self.test_code, "first_fail_s": self.first_fail_s,
                "pass_since_s": self.pass_since_s, "n_declared": self.n_declared,
                "calibration": None if self.calibration is None else self.calibration.get_state()}

    def set_state(self, s: dict) -> None:
        """Restore :meth:`get_state`'s result."""
        buf = [float(v) for v in s["buf"]]
        if len(buf) != self._n:
            raise ValueError(f"{self.name} monitor state: window of {len(buf)}, this monitor has {self._n}")
        self._buf = buf
        self._head, self._count = int(s["head"]), int(s["count"])
        self._sum = float(s["sum"])
        self._last = [float(v) for v in s["last"]]
        self._run = [int(v) for v in s["run"]]
        self._consec = int(s["consec"])
        self._run_start_s = None if s["run_start_s"] is None else float(s["run_start_s"])
        self._run_code = int(s["run_code"])
        self.statistic = float(s["statistic"])
        self.failing = int(s["failing"])
        self.fault = bool(s["fault"])
        self.test_code = int(s["test_code"])
        self.first_fail_s = None if s["first_fail_s"] is None else float(s["first_fail_s"])
        self.pass_since_s = None if s["pass_since_s"] is None else float(s["pass_since_s"])
        self.n_declared = int(s["n_declared"])
        cal = s.get("calibration")
        if (cal is None) != (self.calibration is None):
            raise ValueError(f"{self.name} monitor state: NIS calibration "
                             f"{'absent' if cal is None else 'present'}, this monitor has "
                             f"{'none' if self.calibration is None else 'one'} (calibration_s)")
        if cal is not None:
            self.calibration.set_state(cal)
            self._up, self._lo = window_thresholds(self._n, self.config.pfa_upper, self.config.pfa_lower,
                                                   *self.calibration.model())

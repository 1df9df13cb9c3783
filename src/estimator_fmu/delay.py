"""Fusion of delayed readings at their time of validity: the filter on a delayed horizon.

A reading that arrives at step n with a latency of L steps was valid at n - L.
Fusing it as a reading of n (what the filter does without this module) puts the
motion over the latency into the innovation.  :class:`DelayedFusion` wraps an
:class:`estimator_fmu.ftcekf.FTCEKF` core and runs it ``D`` steps behind the
newest reading, D = the largest latency (PX4's EKF2 fuses on such a delayed
horizon):

* each step it buffers the readings (magnetometer and gyroscope with latency
  ``latency_imu_steps``, GPS with ``latency_gps_steps``) and the input u;
* the core steps to the horizon h = n - D with the input of h and the readings
  *valid at h* (received at h + latency), so each is fused at its time of validity;
* the output is the core's estimate at h propagated to n through the same process
  model (:meth:`estimator_fmu.ekf.CEKF.propagate`) with the inputs of h + 1 .. n
  (state only; the sigma outputs are the horizon's, so they are D steps old).

Everything the core reports (fault flags, statistics, detection times) is on its
own, delayed, time base: a detection time is the validity time of the reading
that showed the fault, which the core sees D - latency steps after it arrived.
Two things put the gyro's declaration back on the flight's time base:

* **the arrival watch**: the stuck check (a dead gyro repeats bit-identical codes,
  estimator_fmu.calibration's run lengths, the detector's persistence and arming) and the
  non-finite check need no filter, so they run on each gyro reading as it arrives.  A total
  failure (zero, stuck, nan) is then declared ``latency_gps_steps - latency_imu_steps`` steps before the
  core's own stuck check, on the same readings, would see it: :attr:`fault_flag` goes up
  at once.  The core's estimate is not changed (it has not reached those readings; its
  own test declares the fault when it does);
* **the output corrector** (``output_correction``, off by default): the readings
  that arrive ahead of the horizon (the magnetometer and the gyro when only the GPS is
  late) also correct the output as it is pushed to the present: after each model step
  of the push, x += K (z - h(x)) with the readings valid then (the magnetometer's and
  the gyro's) and K the active filter's gain of its last update
  without a GPS reading (with a GPS reading every period: of its last update; fixed over
  the push: no covariance is propagated), the
  augmented states held at the horizon's values.  PX4's EKF2 drives its output
  predictor with the IMU in the same way; here the gyro is a measurement, not the
  model's input, so it enters through the filter's own gain.  Only while the gyro is
  used, and from the detector's arming on (``arming_delay_s``: while the filters still
  converge from X0 their gains are large: corrected from take-off, 93 lost three of its
  50 flights 0.6-1.1 s after it):
  once the gyro is declared (or CEKF2 flies) the push is the model's alone.  It
  changes the output only, never the core;
* **known times**: :attr:`detection_known_s` and each event's ``known_s`` are the
  flight time at which the estimator knew (``time_s`` stays the reading's validity
  time).  Without a latency the two are equal.

With both latencies 0 the slave does not use this class (undelayed fusion, bit for
bit).  Before the first D steps there is no reading to fuse: the output is X0
propagated on the model.

Cost: D extra RK4 evaluations of the model per step (one for the one-step
latency of a Jacobi host, ten for a 0.1 s GPS latency at 100 Hz).
"""
from __future__ import annotations

import math
from collections import deque
from itertools import islice

import numpy as np

from estimator_fmu.delay_state import DelayedStateMixin
from estimator_fmu.detector import stuck_failing, stuck_runs
from estimator_fmu.measurement import screen_measurements
from plant_fmu.dynamics import wrap_angle

#: Largest latency [steps] the buffers take.
MAX_LATENCY_STEPS = 1000
#: The latency a host that steps every FMU at once (Jacobi: the project's ``algorithm =
#: "jacobi"``, libcosim's fixed-step master) gives every reading, in filter periods: at the
#: doStep from t_k to t_k+1 the estimator's inputs are the sensors' outputs at t_k, which the
#: sensors computed from the plant's state at t_k-1, and its estimate is for t_k+1.  Measured:
#: paper-s2 in Jacobi order over [3, 30] s, 1.68 / 1.23 / 4.77 deg RMSE without compensation,
#: 0.67 / 0.49 / 1.89 with 1 period, 0.355 / 0.114 / 0.619 with 2 (Gauss-Seidel 0.351 / 0.111 / 0.609).
JACOBI_LATENCY_STEPS = 2


class DelayedFusion(DelayedStateMixin):
    """An FTCEKF core run on a delayed horizon (module docstring).

    Parameters
    ----------
    core : estimator_fmu.ftcekf.FTCEKF
        The estimator (fresh: it must not have stepped).
    latency_imu_steps, latency_gps_steps : int
        Latency of the magnetometer and gyro readings, and of the GPS readings
        [steps of the filter period], >= 0, at most :data:`MAX_LATENCY_STEPS`.
    output_correction : bool
        Correct the output with the readings ahead of the horizon (module docstring).
    """

    def __init__(self, core, latency_imu_steps: int, latency_gps_steps: int,
                 output_correction: bool = False) -> None:
        for name, v in (("latency_imu_steps", latency_imu_steps), ("latency_gps_steps", latency_gps_steps)):
            if int(v) != v or not 0 <= v <= MAX_LATENCY_STEPS:
                raise ValueError(f"{name}: must be an integer in [0, {MAX_LATENCY_STEPS}], got {v!r}")
        self.core = core
        self.latency_imu_steps = int(latency_imu_steps)
        self.latency_gps_steps = int(latency_gps_steps)
        self.delay_steps = max(self.latency_imu_steps, self.latency_gps_steps)
        d = self.delay_steps
        # the last d + 1 steps' readings and inputs, newest last
        self._imu: deque = deque(maxlen=d + 1)     # (z_mag, z_gyro)
        self._gps: deque = deque(maxlen=d + 1)     # (z_pos, z_vel, gps_new)
        self._u: deque = deque(maxlen=d + 1)       # u over the step that ended there
        self._n = 0
        self._dt_s: float | None = None
        self._x_out = np.array(core.x_hat, dtype=float)
        self.skipped_names: tuple[str, ...] = ()
        # the arrival watch (module docstring): the detector's own stuck check, on readings the
        # core sees only d - latency_imu steps later; only where that is > 0
        det = core.detector
        cfg = det.config
        self._watch = bool(cfg.mode == "nis" and (det.stuck_count or det.joint_stuck_count)
                           and d > self.latency_imu_steps)
        self._w_counts = (det.stuck_count, det.joint_stuck_count)
        self._w_sat = cfg.saturation or 0.0
        self._w_persist = cfg.persistence
        self._w_arm_s = cfg.arming_delay_s - 1e-9
        self._reset_watch()
        self._w_events: list[dict] = []          # the watch's declarations (kept across its resets)
        # the output corrector: on only where readings arrive ahead of the horizon
        self.output_correction = bool(output_correction) and d > self.latency_imu_steps
        self._fix_bufs: dict = {}                # the corrector's work arrays, per filter (id)
        self._gain_T: np.ndarray | None = None   # K^T of the active filter's last update without GPS
        self._gain_mode = 0                      # the active_mode it came from
        self._gain_gps = False                   # and whether that update fused a GPS reading
        self._zs = np.zeros(12)
        self._vs = np.zeros(12)
        self._known: list[float] = []            # flight time [s] at which each core event came
        self._core_known_s: float | None = None  # flight time at which the core's detector latched

    def _reset_watch(self) -> None:
        self._w_last = [math.nan, math.nan, math.nan]
        self._w_run = [0, 0, 0]
        self._w_consec = 0
        self._early: tuple[float, float] | None = None     # (validity time, flight time) [s]

    # ------------------------------------------------------------------ step
    def step(self, z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new: bool, u, dt: float,
             n_predict: int = 1) -> None:
        """One filter period (the arguments of :meth:`FTCEKF.step`; ``n_predict`` must be 1
        and ``dt`` constant: the buffers count filter periods)."""
        dt = float(dt)
        if n_predict != 1:
            raise ValueError(f"n_predict: with a latency (delayed fusion) every communication step must be "
                             f"one filter period, got {n_predict!r}")
        if self._dt_s is not None and dt != self._dt_s:
            raise ValueError(f"dt: with a latency (delayed fusion) the filter period must stay {self._dt_s!r} s, "
                             f"got {dt!r}")
        u_t = tuple(float(v) for v in u)
        if len(u_t) != 4 or not all(map(math.isfinite, u_t)):
            raise ValueError(f"u: must be 4 finite values [N, N, N, N.m], got {u_t!r}")
        self._dt_s = dt
        self._n += 1
        self._imu.append((tuple(z_mag), tuple(z_gyro)))
        self._gps.append((tuple(z_gps_pos), tuple(z_gps_vel), bool(gps_new)))
        self._u.append(u_t)
        d = self.delay_steps
        core = self.core
        if self._watch and self._early is None and self._core_known_s is None:
            self._watch_step(z_gyro, dt)             # (until the watch or the core has declared)
        h = self._n - d                              # the core's step: valid time of its readings
        if h >= 1:
            # the readings valid at h were received at h + latency: index from the newest (n)
            z_mag, z_gyro = self._imu[-1 - (d - self.latency_imu_steps)]
            z_pos, z_vel, new = self._gps[-1 - (d - self.latency_gps_steps)]
            core.step(z_mag, z_gyro, z_pos, z_vel, new, self._u[-1 - d], dt)
            self.skipped_names = core.skipped_names
            us = islice(self._u, 1, None)            # the inputs of h + 1 .. n (the deque holds d + 1)
            if self.output_correction:
                kt = core.active.last_gain_T
                mode = core.active_mode
                # the last gain without a GPS reading; one with a GPS reading only until there is one
                # (a GPS every period leaves none without)
                if kt is not None and (not new or self._gain_gps or mode != self._gain_mode or self._gain_T is None):
                    self._gain_T = kt.copy()         # C order (dposv gives Fortran): the layout decides BLAS's rounding
                    self._gain_mode = mode
                    self._gain_gps = bool(new)
            ev = core.events
            if len(ev) > len(self._known):           # the core's events of this step: known now
                self._known.extend([self._n * dt] * (len(ev) - len(self._known)))
            latched = core.detector.fault_flag
            if latched and self._core_known_s is None:
                self._core_known_s = self._n * dt
            elif not latched and self._core_known_s is not None:
                self._core_known_s = None            # the core re-admitted the gyro: watch again
                self._reset_watch()
        else:
            us = self._u                             # no reading yet: X0 over every input so far
            self.skipped_names = ()
        s = core.x_hat.tolist()
        try:
            # the active filter's process model (the paper's, or with the airframe: its lag state too)
            fix = (self._corrector(h) if self.output_correction and h * dt >= self._w_arm_s
                   and self._gain_T is not None else None)
            s = core.active.propagate(s, us, dt, fix)
        except (ValueError, OverflowError):
            s = [math.nan] * len(s)
        if not -math.pi <= s[2] < math.pi and math.isfinite(s[2]):
            s[2] = wrap_angle(s[2])
        self._x_out[:] = s

    def _corrector(self, h: int):
        """The ``after_step`` of the push from the horizon h to the present (output corrector):
        after the step to h + 1 + i, x += K (z - h(x)) with the readings valid at h + 1 + i."""
        core = self.core
        if self.fault_flag or core.active_mode == 2:
            # without the gyro the push stays on the model: the magnetometer alone (CEKF2's gain)
            # made 93's output worse after the failure (docs/campaigns.md)
            return None
        f = core.active
        kt = self._gain_T
        if kt.shape != (f.z.size, f.x.size):
            return None                               # a gain of another layout (the filters differ)
        bufs = self._fix_bufs.get(id(f))
        if bufs is None:                              # once per filter, not per step
            bufs = self._fix_bufs[id(f)] = (np.empty(f.x.size), np.empty(f.z.size), np.empty(f.z.size),
                                            np.empty(f.z.size), np.empty(f.H.shape))
        x_aug, z, mask, hx, H = bufs
        stack = f.stack
        x_aug[:] = f.x                                # the augmented states at the horizon's values
        zs, vs = self._zs, self._vs
        imu, li, d = self._imu, self.latency_imu_steps, self.delay_steps
        no_mag = "mag" in core.excluded
        sat = core._gyro_sat
        nan3 = (math.nan,) * 3

        def fix(i: int, s1: list) -> list:
            # the readings valid at h + 1 + i arrived at h + 1 + i + li: (d - 1 - i - li) steps before
            # the newest; not yet arrived when that is < 0
            back = d - 1 - i - li
            if back < 0:
                return s1
            z_mag, z_gyro = imu[-1 - back]
            screen_measurements(z_mag, z_gyro, nan3, nan3, False, zs, vs)
            if no_mag:
                vs[0:3] = 0.0
            if sat and max(abs(zs[3]), abs(zs[4]), abs(zs[5])) >= sat:
                vs[3:6] = 0.0
            stack.gather(zs, vs, z, mask)
            x_aug[:12] = s1
            stack.evaluate(x_aug, hx, H)
            np.subtract(z, hx, z)
            np.multiply(z, mask, z)
            return (x_aug[:12] + np.dot(z, kt)[:12]).tolist()
        return fix

    def _watch_step(self, z_gyro, dt: float) -> None:
        """The stuck check on the gyro reading that has just arrived (valid latency_imu steps ago)."""
        run = self._w_run
        bad = stuck_runs([float(z_gyro[0]), float(z_gyro[1]), float(z_gyro[2])], self._w_last, run, self._w_sat)
        t_valid = (self._n - self.latency_imu_steps) * dt      # as the core's clock counts it
        if not t_valid >= self._w_arm_s:
            return
        # a non-finite reading fails as the core's detector fails it ("nan"); so does a stuck run
        self._w_consec = self._w_consec + 1 if bad or stuck_failing(run, *self._w_counts) else 0
        if self._w_consec >= self._w_persist:
            self._early = (t_valid, self._n * dt)
            self._w_events.append({"event": "declared", "sensor": "gyro", "time_s": t_valid,
                                   "test": "nonfinite" if bad else "stuck", "known_s": self._n * dt,
                                   "at": "arrival"})

    # ------------------------------------------------------------------ outputs
    @property
    def fault_flag(self) -> bool:
        """Gyro fault declared (latched): by the arrival watch or by the core."""
        return self._early is not None or self.core.fault_flag

    @property
    def detection_time_s(self) -> float | None:
        """Validity time [s] of the reading that showed the gyro fault (the earlier of the
        watch's and the core's), None if none."""
        times = [t for t in (self.core.detection_time_s, None if self._early is None else self._early[0])
                 if t is not None]
        return min(times) if times else None

    @property
    def detection_known_s(self) -> float | None:
        """Flight time [s] at which the gyro fault was declared (the flag went up), None if none."""
        times = [t for t in (self._core_known_s, None if self._early is None else self._early[1]) if t is not None]
        return min(times) if times else None

    @property
    def events(self) -> list[dict]:
        """The core's events, each with ``known_s`` (the flight time it came [s]), and the
        arrival watch's, in the order they came."""
        out = [dict(e, known_s=k) for e, k in zip(self.core.events, self._known)] + [dict(e) for e in self._w_events]
        out.sort(key=lambda e: e["known_s"])
        return out

    @property
    def x_hat(self) -> np.ndarray:
        """The horizon estimate propagated to the newest step [rad, rad/s, m, m/s]."""
        return self._x_out

    @property
    def finite(self) -> bool:
        return bool(self.core.finite and np.all(np.isfinite(self._x_out)))

    def __getattr__(self, name):
        # everything else (sigma, fault flags, statistics, detector, ...) is the core's
        if name == "core":
            raise AttributeError(name)
        return getattr(self.core, name)

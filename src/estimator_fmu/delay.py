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
that showed the fault.  With both latencies 0 the slave does not use this class
(undelayed fusion, bit for bit).  Before the first D steps there is no reading
to fuse: the output is X0 propagated on the model.

Cost: D extra RK4 evaluations of the model per step (one for the one-step
latency of a Jacobi host, ten for a 0.1 s GPS latency at 100 Hz).
"""
from __future__ import annotations

import math
from collections import deque
from itertools import islice

import numpy as np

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


class DelayedFusion:
    """An FTCEKF core run on a delayed horizon (module docstring).

    Parameters
    ----------
    core : estimator_fmu.ftcekf.FTCEKF
        The estimator (fresh: it must not have stepped).
    latency_imu_steps, latency_gps_steps : int
        Latency of the magnetometer and gyro readings, and of the GPS readings
        [steps of the filter period], >= 0, at most :data:`MAX_LATENCY_STEPS`.
    """

    def __init__(self, core, latency_imu_steps: int, latency_gps_steps: int) -> None:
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
        h = self._n - d                              # the core's step: valid time of its readings
        if h >= 1:
            # the readings valid at h were received at h + latency: index from the newest (n)
            z_mag, z_gyro = self._imu[-1 - (d - self.latency_imu_steps)]
            z_pos, z_vel, new = self._gps[-1 - (d - self.latency_gps_steps)]
            core.step(z_mag, z_gyro, z_pos, z_vel, new, self._u[-1 - d], dt)
            self.skipped_names = core.skipped_names
            us = islice(self._u, 1, None)            # the inputs of h + 1 .. n (the deque holds d + 1)
        else:
            us = self._u                             # no reading yet: X0 over every input so far
            self.skipped_names = ()
        s = core.x_hat.tolist()
        try:
            # the active filter's process model (the paper's, or with the airframe: its lag state too)
            s = core.active.propagate(s, us, dt)
        except (ValueError, OverflowError):
            s = [math.nan] * len(s)
        if not -math.pi <= s[2] < math.pi and math.isfinite(s[2]):
            s[2] = wrap_angle(s[2])
        self._x_out[:] = s

    # ------------------------------------------------------------------ outputs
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

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        enc = (lambda v: v if math.isfinite(v) else repr(v))
        return {"core": self.core.get_state(), "n": self._n, "dt_s": self._dt_s,
                "latency": [self.latency_imu_steps, self.latency_gps_steps],
                "imu": [[[enc(float(v)) for v in zm], [enc(float(v)) for v in zg]] for zm, zg in self._imu],
                "gps": [[[enc(float(v)) for v in zp], [enc(float(v)) for v in zv], new]
                        for zp, zv, new in self._gps],
                "u": [list(uk) for uk in self._u], "x_out": [enc(float(v)) for v in self._x_out],
                "skipped": list(self.skipped_names)}

    def set_state(self, s: dict) -> None:
        if list(s.get("latency", [])) != [self.latency_imu_steps, self.latency_gps_steps]:
            raise ValueError(f"delayed-fusion state: latencies {s.get('latency')!r} [steps], this estimator has "
                             f"{[self.latency_imu_steps, self.latency_gps_steps]!r}")
        self.core.set_state(s["core"])
        self._n = int(s["n"])
        self._dt_s = None if s["dt_s"] is None else float(s["dt_s"])
        self._imu.clear()
        self._imu.extend((tuple(float(v) for v in zm), tuple(float(v) for v in zg)) for zm, zg in s["imu"])
        self._gps.clear()
        self._gps.extend((tuple(float(v) for v in zp), tuple(float(v) for v in zv), bool(new))
                         for zp, zv, new in s["gps"])
        self._u.clear()
        self._u.extend(tuple(float(v) for v in uk) for uk in s["u"])
        self._x_out[:] = [float(v) for v in s["x_out"]]
        self.skipped_names = tuple(s["skipped"])

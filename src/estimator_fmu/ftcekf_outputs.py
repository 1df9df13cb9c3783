"""FTCEKF's outputs: the active estimate, its sigmas and augmented states, the fault flags,
statistics and test codes of every sensor, and the output codes (active sensors).  A part of
:class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

import math

import numpy as np

from estimator_fmu.config import MONITORED_SENSORS
from estimator_fmu.ekf import CEKF, N_X
from estimator_fmu.measurement import AXIS_NAMES
from estimator_fmu.monitor import TEST_CODE
from estimator_fmu.states import BLOCK_SIZES
from estimator_fmu.ftcekf_sensors import _NON_GYRO

#: Bit of each sensor in the ``active_sensors`` FMU output (sum of the sensors the output filter uses).
SENSOR_BITS: dict[str, int] = {s: 1 << i for i, s in enumerate(MONITORED_SENSORS)}


class OutputsMixin:
    """What the estimator reports (read-only)."""


    @property
    def active(self) -> CEKF:
        """The filter whose estimate is output (CEKF1 or CEKF2)."""
        return self.cekf1 if self.active_mode == 1 else self.cekf2

    @property
    def x_hat(self) -> np.ndarray:
        """Active estimate, shape (12,) [rad, rad/s, m, m/s] (read-only view)."""
        return self._x_views[self.active_mode - 1]

    @property
    def sigma(self) -> np.ndarray:
        """sqrt(diag P) of the active filter's 12 paper states, shape (12,) [rad, rad/s, m, m/s]."""
        return self.active.sigma[:N_X]

    def augmented_estimate(self) -> dict:
        """The active filter's augmented states by block (estimator_fmu.states.BLOCKS):
        ``{block: (estimates, sigmas)}`` (3 each, 1 for drag) in the block's unit; empty for
        12 states."""
        f = self.active
        x, sd = f.x.tolist(), f.sigma.tolist()
        out = {}
        for b in self.layout.blocks():
            o, k = self.layout.offset(b), BLOCK_SIZES[b]
            out[b] = (x[o:o + k], sd[o:o + k])
        return out

    @property
    def fault_flag(self) -> bool:
        """Latched gyro fault declaration."""
        return self.detector.fault_flag

    @property
    def statistic(self) -> float:
        """Detector statistic (window mean NIS, or NL of eq. (47) in paper mode)."""
        return self.detector.statistic

    @property
    def detection_time_s(self) -> float | None:
        """Time at which the fault was declared [s], None if none."""
        return self.detector.detection_time_s

    @property
    def detection_known_s(self) -> float | None:
        """Time at which the estimator knew of the fault [s], None if none: here
        :attr:`detection_time_s` (a reading's verdict comes at the reading's time; on a delayed
        horizon it does not, estimator_fmu.delay)."""
        return self.detector.detection_time_s

    @property
    def skipped_names(self) -> tuple[str, ...]:
        """Input axes skipped at the last step for a non-finite reading (FMU names)."""
        return tuple(n for n, s in zip(AXIS_NAMES, self.skipped) if s)

    def sensor_fault(self, sensor: str) -> bool:
        """Whether ``sensor`` (one of MONITORED_SENSORS) is declared faulty now
        (latched until re-admission; the gyro's is the gyro detector's flag)."""
        if sensor == "gyro":
            return self.detector.fault_flag
        return self.monitors[sensor].fault

    def sensor_statistic(self, sensor: str) -> float:
        """Window mean of ``sensor``'s NIS (3 when healthy; NaN before the first sample).

        mag, gps_pos, gps_vel: on CEKF2 (CEKF1 without CEKF2), before the update, also
        while excluded (then against the filter that does not use it).  gyro: the gyro
        detector's statistic on CEKF1 (NL of eq. (47) in paper mode); while the gyro
        is declared and re-admission is on, its NIS against CEKF2.
        """
        if sensor == "gyro":
            gm = self.monitors["gyro"]
            if gm.fault and self._ft and self.fault_tolerance.gyro_readmit_s > 0.0 and self.cekf2 is not None:
                return gm.statistic
            return self.detector.statistic
        return self.monitors[sensor].statistic

    def sensor_test_code(self, sensor: str) -> int:
        """Code (monitor.FAULT_TESTS) of the test that declared ``sensor``'s current fault; 0 if none."""
        if sensor == "gyro":
            return TEST_CODE.get(self._gyro_test(), 0) if self.detector.fault_flag else 0
        return self.monitors[sensor].test_code

    def sensor_outputs(self) -> list:
        """(fault 0/1, statistic, test code) of every sensor of MONITORED_SENSORS, flat, in
        that order: :meth:`sensor_fault`, :meth:`sensor_statistic` (a non-finite one as
        0.0) and :meth:`sensor_test_code` in one call (the FMU publishes them every step)."""
        out = []
        mons = self.monitors
        for sn in MONITORED_SENSORS:
            if sn == "gyro":
                out += (int(self.detector.fault_flag), self.sensor_statistic(sn), self.sensor_test_code(sn))
            else:
                m = mons[sn]
                out += (int(m.fault), m.statistic, m.test_code)
        for i in range(1, len(out), 3):
            if not math.isfinite(out[i]):
                out[i] = 0.0
        return out

    @property
    def active_sensors(self) -> int:
        """Sum of SENSOR_BITS of the sensors the output filter uses (mag 1, gyro 2, gps_pos 4, gps_vel 8)."""
        bits = 0 if self.active_mode == 2 else SENSOR_BITS["gyro"]
        for sname in _NON_GYRO:
            if sname not in self.excluded:
                bits += SENSOR_BITS[sname]
        return bits

    @property
    def finite(self) -> bool:
        """False if the active filter's estimate has become non-finite."""
        return self.active.healthy

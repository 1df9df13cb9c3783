"""FTCEKF's magnetometer: the plausibility of a reading (a field of the Earth's strength) and
the last attitude sensor kept once the gyro is out (FaultToleranceConfig.keep_last_attitude).
A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

from estimator_fmu.ftcekf_sensors import _WINDOW_CODES


class MagMixin:
    """The magnetometer's own checks."""

    def _keep_last_attitude(self, declared: list, t_k: float, z_mag) -> list:
        """``declared`` without the magnetometer when it is the last attitude sensor
        (FaultToleranceConfig.keep_last_attitude) and a windowed test named it."""
        mons = self.monitors
        if (self.fault_tolerance.keep_last_attitude and "mag" in declared and mons["gyro"].fault
                and mons["mag"].test_code in _WINDOW_CODES and self._mag_plausible(z_mag)):
            # the magnetometer is the last attitude sensor once the gyro is out: without it
            # the heading is unobservable and the tilt rests on the GPS alone; a windowed
            # test (a statistic) does not exclude one that still reads a field of the
            # Earth's strength (a dead one, zero or garbage, is excluded as before)
            mons["mag"].withdraw()
            declared = [s for s in declared if s != "mag"]
            self._event("kept", "mag", t_k, "last attitude sensor")
        return declared

    def _mag_plausible(self, z_mag) -> bool:
        """The reading's norm is within 0.5 .. 1.5 x the Earth field's the filter assumes."""
        try:
            n2 = sum(float(v) * float(v) for v in z_mag)
        except (TypeError, ValueError):
            return False
        e2 = sum(v * v for v in self._m_e)
        return 0.25 * e2 <= n2 <= 2.25 * e2

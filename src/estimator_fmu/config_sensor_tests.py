"""Fault test of one aiding sensor on the active filter's innovation
(:class:`SensorTestConfig`, the fault-tolerance layer's per-sensor settings)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator_fmu.config_checks import ConfigError, _check_windowed_test, _finite, _nonneg

#: Sensors the fault-tolerance layer monitors, in the order of measurement.CHANNELS.
MONITORED_SENSORS: tuple[str, ...] = ("mag", "gyro", "gps_pos", "gps_vel")


@dataclass(frozen=True)
class SensorTestConfig:
    """Fault test of one sensor on the active filter's innovation (fault-tolerance layer).

    The statistic is the normalized innovation squared of the sensor's 3-row block,
    NIS = nu_s^T S_s^-1 nu_s with nu_s, S_s taken *before* the update (chi2(3) on
    a healthy sensor and a consistent filter), summed over a sliding window of up
    to ``window`` samples; a window of c samples is tested against chi2(3c)
    quantiles, so the test runs from the first sample (after a restart too).

    Parameters
    ----------
    enabled : bool
        Monitor this sensor (declare, exclude, re-admit).  False: never declared.
    window : int
        Sliding window length N [samples of the sensor] (>= 1).
    pfa_upper : float
        Upper-tail false-alarm probability per test, in (0, 0.5).
    pfa_lower : float
        Lower-tail (variance collapse) false-alarm probability, [0, 0.5); 0 = off.
    stuck_count : int
        Bit-identical consecutive readings on an axis that fail the test; 0 = off, else >= 2.
    persistence : int
        Consecutive failing tests to declare the fault (>= 1).
    readmit_s : float
        A declared sensor is re-admitted after passing its test (run against the
        active filter, which does not use it) without a failure for this long [s];
        0 = never re-admit.
    lsb, noise_std, stuck_pfa, calibration_s, saturation, calibration_spread
        The real-sensor settings of the test, as in :class:`DetectorConfig` (the
        quantization-aware stuck check, the NIS calibration after arming, the clip that
        is no stuck output, the calibration of the window sums' spread).
    gross_factor : float
        A single reading whose NIS exceeds this many times the test's one-sample threshold
        (the chi-square quantile at ``pfa_upper``, calibrated once the NIS calibration has
        ended), or that is not finite, is declared at once, without waiting for
        ``persistence`` failing readings: a gross error.  The filters fuse each reading before the declaration, and a 5 Hz
        receiver's third reading is 0.4 s after its first; a whole receiver biased by 5 m
        and 5 m/s gave its velocity a NIS of 2600, and CEKF1's update on it raised the
        gyro's NIS past its threshold before the GPS velocity was declared.  0 = off
        (default); else > 1.
    """

    enabled: bool = True
    window: int = 50
    pfa_upper: float = 1.0e-8
    pfa_lower: float = 0.0
    stuck_count: int = 3
    persistence: int = 3
    readmit_s: float = 2.0
    lsb: float | None = None
    noise_std: float | None = None
    stuck_pfa: float = 1.0e-9
    calibration_s: float | None = None
    saturation: float | None = None
    calibration_spread: bool = False
    gross_factor: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, (bool, np.bool_)):
            raise ConfigError("enabled", f"must be a bool, got {self.enabled!r}")
        object.__setattr__(self, "enabled", bool(self.enabled))
        _check_windowed_test(self)
        object.__setattr__(self, "readmit_s", _nonneg("readmit_s", self.readmit_s))
        g = _finite("gross_factor", self.gross_factor)
        if g != 0.0 and not g > 1.0:
            raise ConfigError("gross_factor", f"must be 0 (off) or > 1, got {g!r}")
        object.__setattr__(self, "gross_factor", g)

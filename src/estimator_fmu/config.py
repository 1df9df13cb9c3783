"""Typed, frozen configuration of the FTCEKF estimator (Table 5, section 4).

One source for every tuning number of the filters and the gyro fault detector;
the FMU's parameter start values come from here.

Units
-----
* Q (process noise, eq. (37)) is the *discrete* covariance added at every
  prediction step of Ts = 0.01 s, per block of the state X = [eta, omega, q, xi]
  (eq. (31)): Q1 [rad^2] angles, Q2 [(rad/s)^2] angle rates, Q3 [m^2] position,
  Q4 [(m/s)^2] velocity.  Table 5 gives each block as Qi * I(3x3).
* R (measurement noise, eqs. (40), (43)): R1 [uT^2] magnetometer, R2 [(rad/s)^2]
  gyroscope, R3 [m^2] GPS position, R4 [(m/s)^2] GPS velocity, each Ri * I(3x3).
* X0 [rad, rad/s, m, m/s] and P0 (a variance in the unit of each state, squared).

Readings of the paper (PAPER-NOTES.md)
--------------------------------------
* The printed X0 = [0, 0, -pi i/3, 0, ...] is garbled; it is read as an initial
  yaw *estimate* of -pi/3 rad (the truth starts at psi = 0): a yaw estimate
  error of -60 deg, with every other state estimate 0.  The filter should
  converge from it in < 3 s (section 4.1).
* P0 = 0.1 * I(12x12).

Every validation error is a :class:`ConfigError` (a ``ValueError``) whose
message names the field and the allowed range and whose ``field`` attribute
holds the field name, so the FMU adapter can name its own variable.
"""
from __future__ import annotations

# The configuration is split by concern; this module re-exports every name it held.
from estimator_fmu.config_checks import (ConfigError, _check_windowed_test, _choice, _finite,
                                         _integer, _nonneg, _positive)
from estimator_fmu.config_noise import (MATCHED_ACCEL_RMS_M_S2, MATCHED_BODY_RATE_RMS_RAD_S,
                                        MATCHED_SPEED_RMS_M_S, R_NAMES, R_PRESETS, TABLE5_R, matched_r,
                                        resolve_r)
from estimator_fmu.config_tuning import (AUGMENTED_P0, AUGMENTED_Q, GYRO_MODELS, PROCESS_AIRFRAME,
                                         Q_PRESETS, X0_PAPER, FilterTuning)
from estimator_fmu.config_detector import (DETECTOR_MODES, PAPER_W_SOURCES, PROFILE_CALIBRATION_S,
                                           DetectorConfig, resolve_profile_tests)
from estimator_fmu.config_sensor_tests import MONITORED_SENSORS, SensorTestConfig
from estimator_fmu.config_fault_tolerance import FaultToleranceConfig

SCENARIOS = ("cekf1", "ftcekf")

__all__ = ["AUGMENTED_P0", "AUGMENTED_Q", "ConfigError", "DETECTOR_MODES", "DetectorConfig", "FaultToleranceConfig",
           "FilterTuning", "GYRO_MODELS", "MATCHED_ACCEL_RMS_M_S2", "MATCHED_BODY_RATE_RMS_RAD_S",
           "MATCHED_SPEED_RMS_M_S", "MONITORED_SENSORS", "PAPER_W_SOURCES", "PROCESS_AIRFRAME",
           "PROFILE_CALIBRATION_S", "Q_PRESETS", "R_NAMES", "R_PRESETS", "SCENARIOS", "SensorTestConfig", "TABLE5_R",
           "X0_PAPER", "_check_windowed_test", "_choice", "_finite", "_integer", "_nonneg", "_positive", "matched_r",
           "resolve_profile_tests", "resolve_r"]

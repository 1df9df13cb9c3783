"""Monitoring of every sensor, reconfiguration and recovery: the settings of the
fault-tolerance layer (:class:`FaultToleranceConfig`, docs/fault-tolerance.md)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator_fmu.config_checks import ConfigError, _integer, _nonneg, _positive
from estimator_fmu.config_sensor_tests import SensorTestConfig


@dataclass(frozen=True)
class FaultToleranceConfig:
    """Monitoring of every sensor, reconfiguration and recovery (docs/fault-tolerance.md).

    Parameters
    ----------
    enabled : bool
        Run the layer at all.  None (default) means: on in detector mode "nis",
        off in "paper" (the paper's gyro-only scheme as printed); resolved by
        :meth:`resolved`.
    gyro : bool
        Let the gyro detector (:class:`DetectorConfig`) declare and exclude the gyro;
        False: the detector does not run (the layer's other sensors still do).
    mag, gps_pos, gps_vel : SensorTestConfig
        Tests of the magnetometer, GPS position and GPS velocity.
    gyro_readmit_s : float
        Re-admission time of a declared gyro [s] (its declaration is the gyro
        detector's, :class:`DetectorConfig`); 0 = latched, as in the paper.
    history_s : float
        Length of the buffer of readings and filter states kept for rollback [s], > 0.
    snapshot_every : int
        Filter states are stored every this many steps (>= 1).
    dr_q3 : float
        Dead reckoning: extra process noise per step on the position while GPS
        position is excluded [m^2] (added to Q3; 1e-4 at Ts = 0.01 s is a velocity
        error density of 0.01 m^2/s).
    dr_q4 : float
        Extra process noise per step on the velocity while GPS position *and*
        velocity are excluded [(m/s)^2] (added to Q4; 1e-3 at Ts = 0.01 s is an
        acceleration error density of 0.1 m^2/s^3: sigma of the position ~30 m
        after 30 s).
    keep_last_attitude : bool
        Once the gyro is declared, a windowed (NIS) test does not exclude a magnetometer
        that still reads a field of the Earth's strength: it is the last attitude sensor
        (without it the heading is unobservable).  A dead one (zero, stuck, garbage) is
        excluded as before.  The price: a magnetometer with a soft fault after the gyro's
        loss stays in, and the GPS tests may then fire instead.  Off by default (issue 13's
        behaviour); the real-sensor campaigns switch it on, where the airframe's unmodelled
        forces make CEKF2's magnetometer test fire on a healthy sensor.
    handover_state : bool
        When the gyro is declared failed, CEKF2 restarts from CEKF1's stored state (x and P) at
        least ``FilterTuning.torque_gain_lookback_s`` old, from before the faulty readings the
        detector needed, and replays the stored magnetometer and GPS readings since then
        without the gyro.  CEKF2 runs without the gyro from the start (the paper's warm
        standby), and on a mismatched airframe its own attitude sits degrees off CEKF1's; it
        then starts where CEKF1 was.  The torque gains are flown as known, as with
        ``torque_gain_states`` alone.  It needs this layer's history (``enabled``); without
        it, or before the first snapshot that old, CEKF2 takes the torque gains alone.  Off by
        default (the paper's switch).
    track_torque_gain : bool
        Before any declaration of the gyro, CEKF2 takes CEKF1's torque gains
        (``FilterTuning.torque_gain_states``) from the newest snapshot at least
        ``torque_gain_lookback_s`` old at every snapshot, flown as known, as at the
        hand-over.  Without it CEKF2 flies the nominal inertia until the gyro fails, and on
        a vehicle whose inertia is off by 9 %, with the controller's chattering, its attitude
        sits 5-15 deg off and its magnetometer test (run on CEKF2) fires on a healthy sensor.
        A gyro fault reaches CEKF2 through the gains only after the look-back, by when the
        detector has declared a total failure.  Off by default.
    gyro_onset_lookback : bool
        The look-back snapshot (``handover_state``'s restart, ``track_torque_gain``'s gains) is
        also no newer than the last step at which the gyro detector's window mean of NIS was at
        or below its healthy mean (the calibrated per-sample mean, 3 uncalibrated; "nis" mode
        only; during the NIS calibration, which has not measured that mean yet, the plain
        look-back).  A soft fault that the window test declares seconds after its onset (a drift of
        0.02 rad/s^2: 4.5 s on the `realistic` gyro) has been fused by CEKF1 for all that time,
        and a restart from a snapshot ``torque_gain_lookback_s`` old starts CEKF2 from a
        contaminated state.  When no snapshot of the history (``history_s``) is that old, CEKF2
        keeps its own state (it never used the gyro) and takes CEKF1's current torque gains.
        Off by default.
    """

    enabled: bool | None = None
    gyro: bool = True
    mag: SensorTestConfig = SensorTestConfig()
    gps_pos: SensorTestConfig = SensorTestConfig()
    gps_vel: SensorTestConfig = SensorTestConfig()
    gyro_readmit_s: float = 2.0
    history_s: float = 2.0
    snapshot_every: int = 10
    dr_q3: float = 1.0e-4
    dr_q4: float = 1.0e-3
    keep_last_attitude: bool = False
    handover_state: bool = False
    track_torque_gain: bool = False
    gyro_onset_lookback: bool = False

    def __post_init__(self) -> None:
        for name in ("keep_last_attitude", "handover_state", "track_torque_gain", "gyro_onset_lookback"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(name, f"must be a bool, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.enabled is not None and not isinstance(self.enabled, (bool, np.bool_)):
            raise ConfigError("enabled", f"must be a bool or None, got {self.enabled!r}")
        if not isinstance(self.gyro, (bool, np.bool_)):
            raise ConfigError("gyro", f"must be a bool, got {self.gyro!r}")
        object.__setattr__(self, "gyro", bool(self.gyro))
        for name in ("mag", "gps_pos", "gps_vel"):
            if not isinstance(getattr(self, name), SensorTestConfig):
                raise ConfigError(name, f"must be a SensorTestConfig, got {getattr(self, name)!r}")
        object.__setattr__(self, "gyro_readmit_s", _nonneg("gyro_readmit_s", self.gyro_readmit_s))
        object.__setattr__(self, "history_s", _positive("history_s", self.history_s))
        object.__setattr__(self, "snapshot_every", _integer("snapshot_every", self.snapshot_every, 1))
        object.__setattr__(self, "dr_q3", _nonneg("dr_q3", self.dr_q3))
        object.__setattr__(self, "dr_q4", _nonneg("dr_q4", self.dr_q4))

    def resolved(self, detector_mode: str) -> "FaultToleranceConfig":
        """This configuration with ``enabled`` decided for ``detector_mode``."""
        if self.enabled is not None:
            return self
        return FaultToleranceConfig(**{**self.__dict__, "enabled": detector_mode != "paper"})

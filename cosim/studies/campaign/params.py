"""One campaign flight's parameters (:class:`RunParams`): every value a run depends on, flat
so that a run is one table row, with units in the names; their validation
(:func:`check_value`, :func:`make_params`); and what they become on each path: the core
loop's :class:`cosim.flight.coreloop.LoopConfig` and, for an FMU-expressible run, the
FMU system's :class:`cosim.flight.scenarios.Scenario`.

The campaign file that draws them is :mod:`cosim.studies.campaign.spec`.  Every error is
a :class:`SpecError` (a ``ValueError``) naming where the value came from.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Optional

import numpy as np

from controller_fmu.gains import TABLE2, SMCGains
from controller_fmu.smc import SMCConfig
from controller_fmu.reference import HelixReference, HoverReference, RefSample, TABLE3_HELIX
from estimator_fmu.config import (AUGMENTED_P0, AUGMENTED_Q, DETECTOR_MODES, GYRO_MODELS, PAPER_W_SOURCES, Q_PRESETS, R_NAMES, R_PRESETS,
                                  SCENARIOS, DetectorConfig, FaultToleranceConfig, FilterTuning, SensorTestConfig,
                                  resolve_r)
from plant_fmu.airframe import NO_AIRFRAME, RECOMMENDED, Airframe
from plant_fmu.params import TABLE4
from sensors_fmu.faults import AXES, FAULT_MODES, SENSORS, FaultSpec
from sensors_fmu.models import NOISE_PROFILES


class SpecError(ValueError):
    """A campaign specification is invalid (exit code 2); the message names the key."""


_DET = DetectorConfig()

#: Trajectories: helix/hover are the SMC FMU's; figure8 and line exist on the core path only.
TRAJECTORIES = ("helix", "hover", "figure8", "line")
FMU_TRAJECTORIES = ("helix", "hover")
FEEDBACKS = ("estimate", "truth")
#: "gps" is the whole receiver: gps_pos and gps_vel fail together with the same settings
FAULT_SENSORS = ("none",) + SENSORS + ("gps",)
#: the every-sensor monitoring layer (FTCEKF ``fault_tolerance``): auto = on with the NIS detector
FT_MODES = ("auto", "on", "off")
_FT = FaultToleranceConfig()
_ST = SensorTestConfig()
#: the sensors the ``ft_*`` thresholds apply to (the gyro's are the detector's keys)
FT_SENSORS = ("mag", "gps_pos", "gps_vel")
#: airframe presets of the true plant (docs/airframe.md): "off" = the paper's plant (every
#: effect 0), "recommended" = plant_fmu.airframe.RECOMMENDED
AIRFRAME_PRESETS = ("off", "recommended")
#: the Airframe coefficients a run can set over its preset (-1 = the preset's value)
AIRFRAME_OVERRIDES = ("rotor_drag_kd", "inflow_kz", "rotor_radius_m", "tau_motor_s")


@dataclass(frozen=True)
class Figure8Reference:
    """Gerono lemniscate ``x = A sin(a)``, ``y = (A/2) sin(2a)``, ``a = w t + p``, ``z = v_z t``,
    constant yaw ``psi_rad``; analytic derivatives (see controller_fmu.reference.Reference).

    ``amplitude_m`` A [m], ``omega_rad_s`` w [rad/s], ``climb_m_s`` v_z [m/s], ``phase_rad`` p [rad].
    """

    amplitude_m: float = 2.0
    omega_rad_s: float = 0.3 * math.pi
    climb_m_s: float = 0.0
    psi_rad: float = 0.1
    phase_rad: float = 0.0

    def evaluate(self, t_s: float) -> RefSample:
        A, w = self.amplitude_m, self.omega_rad_s
        a = w * t_s + self.phase_rad
        s1, c1 = math.sin(a), math.cos(a)
        s2, c2 = math.sin(2.0 * a), math.cos(2.0 * a)
        return ((A * s1, 0.5 * A * s2, self.climb_m_s * t_s),
                (A * w * c1, A * w * c2, self.climb_m_s),
                (-A * w * w * s1, -2.0 * A * w * w * s2, 0.0),
                self.psi_rad if t_s >= 0.0 else 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LineReference:
    """Straight cruise along earth x at ``speed_m_s`` [m/s] climbing at ``climb_m_s`` [m/s],
    constant yaw ``psi_rad`` [rad]: zero body rates once settled (like hover)."""

    speed_m_s: float = 1.0
    climb_m_s: float = 0.0
    psi_rad: float = 0.1

    def evaluate(self, t_s: float) -> RefSample:
        z = (0.0, 0.0, 0.0)
        return ((self.speed_m_s * t_s, 0.0, self.climb_m_s * t_s), (self.speed_m_s, 0.0, self.climb_m_s), z,
                self.psi_rad if t_s >= 0.0 else 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RunParams:
    """Everything one campaign flight depends on (flat, so a run is one table row).

    Units are in the names: s, m, m/s, rad, rad/s; ``*_factor`` are dimensionless.

    Model mismatch: the PLANT flies ``TABLE4.scaled(mass_factor, inertia_factor,
    drag_factor)`` while the estimator and the controller keep Table 4 (what
    they believe), i.e. a factor 1.1 is a vehicle 10 % heavier than its model.
    ``airframe`` adds the true plant's rotor drag, induced inflow, translational lift and
    motor lag (:meth:`airframe_config`, docs/airframe.md): a preset ("off", "recommended")
    and the coefficients ``rotor_drag_kd``, ``inflow_kz`` [kg/rad], ``rotor_radius_m`` [m],
    ``tau_motor_s`` [s] over it (-1 = the preset's); ``drag_factor`` scales every
    velocity-proportional drag of the plant: Table 4's Kfa*, Kfd* and the airframe's
    rotor_drag_kd and inflow_kz.
    Q1..Q4 = None take the ``q_preset`` values; R1..R4 are resolved from ``r_preset``,
    ``noise`` and the Ri given (not None) as FTCEKF.fmu resolves them
    (:func:`estimator_fmu.config.resolve_r`: auto = Table 5 for the paper profile,
    matched to the profile otherwise, custom when an Ri is given).
    ``stop_after_fault_s`` > 0 ends a faulty flight at min(duration_s,
    onset + stop_after_fault_s) (cheaper campaigns; 0 = off; with a second fault, its
    onset).  ``fault_sensor = "gps"`` is the whole receiver (gps_pos and gps_vel with the
    same settings); ``fault2_*`` a second fault (``fault2_sensor = "none"``: none), a
    scenario's second ``[[fault]]`` table.  ``fault_tolerance``, ``monitor_<sensor>`` and
    ``ft_*`` set the estimator's every-sensor layer (FTCEKF.fmu's ``fault_tolerance``,
    ``monitor_<s>``, and ``window_<s>`` ... ``persistence_<s>`` for mag, gps_pos, gps_vel).
    """

    seed: int = 1
    duration_s: float = 200.0
    stop_after_fault_s: float = 0.0
    step_size_s: float = 0.01
    noise: str = "paper"
    gyro_model: str = "body"
    gps_rate_hz: float = 0.0                  # 0: the noise profile's rate
    trajectory: str = "helix"
    helix_radius_m: float = TABLE3_HELIX.radius_m      # also the figure8 amplitude
    helix_omega_rad_s: float = TABLE3_HELIX.omega_rad_s
    helix_climb_m_s: float = TABLE3_HELIX.climb_m_s    # also the figure8 / line climb rate
    helix_phase_rad: float = TABLE3_HELIX.phase_rad
    psi_d_rad: float = TABLE3_HELIX.psi_rad
    hover_x_m: float = 0.0
    hover_y_m: float = 0.0
    hover_z_m: float = 1.0
    line_speed_m_s: float = 1.0
    fault_sensor: str = "gyro"
    fault_mode: str = "zero"
    fault_axes: str = "xyz"
    fault_time_s: float = 30.0
    fault_magnitude: float = 1.0
    fault_probability: float = 0.1
    #: a second fault (the campaign spelling of a scenario's second [[fault]] table)
    fault2_sensor: str = "none"
    fault2_mode: str = "zero"
    fault2_axes: str = "xyz"
    fault2_time_s: float = 60.0
    fault2_magnitude: float = 1.0
    fault2_probability: float = 0.1
    mass_factor: float = 1.0
    inertia_factor: float = 1.0
    drag_factor: float = 1.0
    wind_x_m_s: float = 0.0
    wind_y_m_s: float = 0.0
    wind_z_m_s: float = 0.0
    gust_sigma_m_s: float = 0.0
    gust_tau_s: float = 2.0
    estimator_mode: str = "ftcekf"
    feedback: str = "estimate"
    q_preset: str = "not_optimized"
    Q1: Optional[float] = None
    Q2: Optional[float] = None
    Q3: Optional[float] = None
    Q4: Optional[float] = None
    r_preset: str = "auto"
    R1: Optional[float] = None
    R2: Optional[float] = None
    R3: Optional[float] = None
    R4: Optional[float] = None
    detector_mode: str = _DET.mode
    window: int = _DET.window
    pfa_upper: float = _DET.pfa_upper
    pfa_lower: float = _DET.pfa_lower
    stuck_count: int = _DET.stuck_count
    persistence: int = _DET.persistence
    arming_delay_s: float = _DET.arming_delay_s
    mu: float = _DET.mu
    rho: float = _DET.rho
    paper_w_source: str = _DET.paper_w_source
    #: a passive second detector on the same CEKF1 innovations ("none", "nis" or "paper";
    #: the run's other detector settings): compares two detectors on the very same flights
    monitor_mode: str = "none"
    #: the every-sensor monitoring layer (docs/fault-tolerance.md): auto | on | off
    fault_tolerance: str = "auto"
    monitor_mag: bool = True
    monitor_gyro: bool = True
    monitor_gps_pos: bool = True
    monitor_gps_vel: bool = True
    #: thresholds of the magnetometer, GPS position and GPS velocity tests (one value for the three)
    ft_window: int = _ST.window
    ft_pfa_upper: float = _ST.pfa_upper
    ft_pfa_lower: float = _ST.pfa_lower
    ft_stuck_count: int = _ST.stuck_count
    ft_persistence: int = _ST.persistence
    #: window of the GPS position test alone [GPS samples]; 0 = ft_window.  1 (a per-sample test)
    #: for a receiver whose position error is correlated over far more than the window (the
    #: ``realistic`` receiver's Gauss-Markov error, tau = 60 s): the samples of a window are then
    #: not independent evidence, and a window sum counts one slow excursion 50 times
    ft_window_gps_pos: int = 0
    #: real-sensor tests (estimator_fmu.calibration) of every sensor: NIS calibration after arming
    #: [s] (-1 = the profile's default: off for "paper", 20 s otherwise; 0 = off) and the
    #: quantization-aware stuck check (the profile's LSB and noise; False = as if unquantized)
    nis_calibration_s: float = -1.0
    #: with a calibration, fit the window thresholds to the window sums' measured spread too
    #: (DetectorConfig / SensorTestConfig.calibration_spread; FTCEKF.fmu nis_calibration_spread)
    nis_calibration_spread: bool = False
    #: a magnetometer or GPS reading this many one-sample thresholds out is declared at once
    #: (SensorTestConfig.gross_factor; FTCEKF.fmu nis_gross_factor); 0 = off
    ft_gross_factor: float = 0.0
    quantized_stuck: bool = True
    #: GPS readings fused at their time of validity this many periods back (estimator_fmu.delay;
    #: the ``realistic`` receiver's latency is 10); 0 = fused as current readings
    latency_gps_steps: int = 0
    #: with a latency: the output corrected by the magnetometer and gyro readings ahead of the
    #: delayed horizon (estimator_fmu.delay's output corrector)
    output_correction: bool = False
    #: augmented filter states (estimator_fmu.states): gyro bias, magnetometer hard-iron offset,
    #: unmodelled angular / linear accelerations; their random-walk variances per step (None =
    #: FilterTuning's defaults) and the time before which the bias states are held [s]
    gyro_bias_states: bool = False
    mag_bias_states: bool = False
    disturbance_states: bool = False
    drag_state: bool = False
    #: horizontal wind states (with estimator_airframe = "nominal": the drag needs the wind)
    wind_states: bool = False
    #: gyroscope scale-factor states (matched R then leaves the scale-factor term out of R2)
    gyro_scale_states: bool = False
    #: torque-gain states (the inertia's error, learned with the gyro; CEKF2 takes CEKF1's at the
    #: gyro's declaration)
    torque_gain_states: bool = False
    #: torque gains on every inverse-inertia term of eq. (1), not only b u (FilterTuning.torque_gain_all_terms)
    torque_gain_all_terms: bool = False
    #: Gauss-Markov gust states on top of the wind states (needs wind_states)
    gust_states: bool = False
    #: a force-gain state in both filters (the mass's error; FilterTuning.force_gain_states)
    force_gain_states: bool = False
    #: once the gyro is declared, a windowed test does not exclude a magnetometer still reading
    #: an Earth-strength field (FaultToleranceConfig.keep_last_attitude)
    keep_last_attitude: bool = False
    #: CEKF2 restarts from CEKF1's state from before the gyro's faulty readings when the gyro is
    #: declared (FaultToleranceConfig.handover_state)
    handover_state: bool = False
    #: CEKF2 follows CEKF1's torque gains (from the look-back snapshot) before the gyro is
    #: declared (FaultToleranceConfig.track_torque_gain)
    track_torque_gain: bool = False
    #: the look-back snapshot also from before the gyro's NIS left its healthy mean
    #: (FaultToleranceConfig.gyro_onset_lookback)
    gyro_onset_lookback: bool = False
    Q_gyro_bias: Optional[float] = None
    Q_mag_bias: Optional[float] = None
    Q_dist_torque: Optional[float] = None
    Q_dist_force: Optional[float] = None
    Q_drag: Optional[float] = None
    Q_wind: Optional[float] = None
    Q_gyro_scale: Optional[float] = None
    bias_learning_start_s: Optional[float] = None
    #: initial variances of the scale-factor [1] and wind [(m/s)^2] states (None: FilterTuning's)
    P0_gyro_scale: Optional[float] = None
    P0_wind: Optional[float] = None
    #: CEKF2's rate process noise [(rad/s)^2 per step] from Q2_cekf2_from_s [s] on (None: FilterTuning's,
    #: 0 = Q2 throughout)
    Q2_cekf2: Optional[float] = None
    Q2_cekf2_from_s: Optional[float] = None
    #: the torque-gain states' per-step and initial variances [1] and CEKF2's look-back [s]
    #: (None: FilterTuning's)
    Q_torque_gain: Optional[float] = None
    P0_torque_gain: Optional[float] = None
    torque_gain_lookback_s: Optional[float] = None
    #: the gust states' per-step and initial variances [(m/s)^2] and correlation time [s] (None: FilterTuning's)
    Q_gust: Optional[float] = None
    P0_gust: Optional[float] = None
    gust_state_tau_s: Optional[float] = None
    #: the force-gain state's per-step and initial variances [1] (None: FilterTuning's)
    Q_force_gain: Optional[float] = None
    P0_force_gain: Optional[float] = None
    #: the true plant's airframe effects (docs/airframe.md): "off" (the paper's plant) or
    #: "recommended" (plant_fmu.airframe.RECOMMENDED); the four coefficients below override the
    #: preset's value when >= 0 (-1 = the preset's; 0 = that effect off)
    airframe: str = "off"
    rotor_drag_kd: float = -1.0      # kg/rad, rotor drag per rotor per (rad/s) per (m/s)
    inflow_kz: float = -1.0          # kg/rad, axial induced inflow per rotor per (rad/s) per (m/s)
    rotor_radius_m: float = -1.0     # m, rotor radius of the translational lift
    tau_motor_s: float = -1.0        # s, first-order motor lag time constant
    #: the filters' process model: "off" (the paper's eqs. (1)-(4)) or "nominal": the true
    #: plant's airframe coefficients above (motor lag included), as identified on the nominal
    #: vehicle (without drag_factor's mismatch), in FilterTuning.process_*
    estimator_airframe: str = "off"
    #: the SMC's attitude loops' boundary layers (controller_fmu.gains): k / sigma [1/s] of the
    #: roll, pitch and yaw loops, 50 = Table 2's defaults.  A 20 ms motor lag puts 50 1/s at the
    #: motors' own bandwidth (a limit cycle in roll when flown on the estimate); 20 keeps below it
    smc_attitude_k_over_sigma_1_s: float = 50.0
    #: the motors' lag time constant as the SMC knows it [s] (SMCConfig.motor_lag_s): 0 = the
    #: paper's law; > 0: the controller commands what brings the lagged motors to its law's
    #: input by the end of each step; -1 = the true airframe's tau_motor_s (its preset's value)
    smc_motor_lag_s: float = 0.0
    #: FTCEKF.fmu options of the schema that have no field here, as sorted (name, value) pairs
    #: (a spec's keys by their FMU names, cosim.studies.campaign.presets): both paths fly them,
    #: the core loop building its estimator from the schema's values (estimator_fmu.build)
    estimator_options: tuple = ()

    # ------------------------------------------------------------ derived
    @property
    def fault_active(self) -> bool:
        return self.fault_sensor != "none" and self.fault_mode != "none"

    @property
    def fault2_active(self) -> bool:
        return self.fault2_sensor != "none" and self.fault2_mode != "none"

    def _onset(self, t_s: float) -> float:
        h = self.step_size_s
        return max(0, math.ceil(t_s / h - 1e-9)) * h

    @property
    def fault_time(self) -> Optional[float]:
        """Fault onset [s]: the first sample time at or after ``fault_time_s`` (the sensors'
        onset rule, k = ceil(fault_time_s / step_size_s)); None for a nominal flight."""
        if not self.fault_active:
            return None
        return self._onset(self.fault_time_s)

    @property
    def fault2_time(self) -> Optional[float]:
        """Onset of the second fault [s] (same rule), None without one."""
        return self._onset(self.fault2_time_s) if self.fault2_active else None

    @property
    def failed_sensors(self) -> tuple[str, ...]:
        """The estimator's sensors the first fault fails (``gps``: gps_pos and gps_vel)."""
        if not self.fault_active:
            return ()
        return ("gps_pos", "gps_vel") if self.fault_sensor == "gps" else (self.fault_sensor,)

    @property
    def stop_time_s(self) -> float:
        """Flight length [s], a whole number of steps."""
        h = self.step_size_s
        n = round(float(self.duration_s) / h)
        if self.fault_active and self.stop_after_fault_s > 0.0:
            last = max(self.fault_time, self.fault2_time or 0.0)     # after the last onset
            n = min(n, round(last / h) + round(self.stop_after_fault_s / h))
        return n * h

    def fault_specs(self) -> tuple:
        """The Sensors core's FaultSpecs: the first fault, then the second; ``gps`` is two specs
        (gps_pos, gps_vel) with the same settings."""
        out = []
        for on, pre in ((self.fault_active, "fault_"), (self.fault2_active, "fault2_")):
            if not on:
                continue
            sensor = getattr(self, pre + "sensor")
            for sn in (("gps_pos", "gps_vel") if sensor == "gps" else (sensor,)):
                out.append(FaultSpec(sn, getattr(self, pre + "mode"), getattr(self, pre + "axes"),
                                     float(getattr(self, pre + "time_s")), float(getattr(self, pre + "magnitude")),
                                     float(getattr(self, pre + "probability"))))
        return tuple(out)

    def fault_configs(self) -> tuple:
        """The scenario's [[fault]] tables (cosim.flight.scenarios.FaultConfig), first fault first."""
        from cosim.flight.scenarios import FaultConfig
        out = []
        for on, pre in ((self.fault_active, "fault_"), (self.fault2_active, "fault2_")):
            if on:
                out.append(FaultConfig(*(getattr(self, pre + k) for k in ("sensor", "mode", "axes")),
                                       *(float(getattr(self, pre + k)) for k in ("time_s", "magnitude", "probability"))))
        return tuple(out)

    def _ft_window(self, sensor: str) -> int:
        """The window [samples] of ``sensor``'s test: ft_window, or ft_window_gps_pos (if > 0)."""
        return self.ft_window_gps_pos if sensor == "gps_pos" and self.ft_window_gps_pos > 0 else self.ft_window

    def fault_tolerance_config(self) -> FaultToleranceConfig:
        """The estimator's every-sensor layer of this run."""
        tests = {sn: SensorTestConfig(enabled=bool(getattr(self, f"monitor_{sn}")), window=self._ft_window(sn),
                                      pfa_upper=self.ft_pfa_upper, pfa_lower=self.ft_pfa_lower,
                                      stuck_count=self.ft_stuck_count, persistence=self.ft_persistence,
                                      **self._real_sensor_settings(), **self._gross())
                 for sn in FT_SENSORS}
        return FaultToleranceConfig(enabled={"auto": None, "on": True, "off": False}[self.fault_tolerance],
                                    gyro=bool(self.monitor_gyro), keep_last_attitude=self.keep_last_attitude,
                                    handover_state=self.handover_state, track_torque_gain=self.track_torque_gain,
                                    gyro_onset_lookback=self.gyro_onset_lookback, **tests)

    def q_values(self) -> tuple[float, float, float, float]:
        base = Q_PRESETS[self.q_preset]
        return tuple(float(b if v is None else v) for b, v in zip(base, (self.Q1, self.Q2, self.Q3, self.Q4)))

    def tuning(self) -> FilterTuning:
        q = self.q_values()
        r, _ = resolve_r(self.r_preset, self.noise,
                         {n: float(getattr(self, n)) for n in R_NAMES if getattr(self, n) is not None},
                         gps_latency_fused_s=self.latency_gps_steps * self.step_size_s,
                         gyro_bias_states=self.gyro_bias_states, mag_bias_states=self.mag_bias_states,
                         gyro_scale_states=self.gyro_scale_states)
        aug = {n: float(getattr(self, n)) for n in _AUG_OPTIONAL if getattr(self, n) is not None}
        aug.update(self.process_airframe_values())
        return FilterTuning(Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3], R1=r[0], R2=r[1], R3=r[2], R4=r[3],
                            gyro_model=self.gyro_model, gyro_bias_states=self.gyro_bias_states,
                            mag_bias_states=self.mag_bias_states, disturbance_states=self.disturbance_states,
                            drag_state=self.drag_state, wind_states=self.wind_states,
                            gyro_scale_states=self.gyro_scale_states,
                            torque_gain_states=self.torque_gain_states, gust_states=self.gust_states,
                            torque_gain_all_terms=self.torque_gain_all_terms,
                            force_gain_states=self.force_gain_states, **aug)

    def _real_sensor_settings(self) -> dict:
        """lsb / calibration_s of the tests (None: the estimator fills them from the profile)."""
        return {"lsb": None if self.quantized_stuck else 0.0,
                "calibration_s": None if self.nis_calibration_s == -1.0 else self.nis_calibration_s,
                "calibration_spread": self.nis_calibration_spread}

    def _gross(self) -> dict:
        return {"gross_factor": self.ft_gross_factor} if self.ft_gross_factor else {}

    def detector(self) -> DetectorConfig:
        return DetectorConfig(mode=self.detector_mode, window=self.window, pfa_upper=self.pfa_upper,
                              pfa_lower=self.pfa_lower, stuck_count=self.stuck_count,
                              persistence=self.persistence, arming_delay_s=self.arming_delay_s,
                              rho=self.rho, mu=self.mu, paper_w_source=self.paper_w_source,
                              **self._real_sensor_settings())

    def monitor(self) -> Optional[DetectorConfig]:
        """The passive monitor detector of ``monitor_mode`` (None for "none")."""
        if self.monitor_mode == "none":
            return None
        return replace(self.detector(), mode=self.monitor_mode)

    def reference(self):
        if self.trajectory == "helix":
            return HelixReference(self.helix_radius_m, self.helix_omega_rad_s, self.helix_climb_m_s,
                                  self.psi_d_rad, self.helix_phase_rad, (0.0, 0.0, 0.0))
        if self.trajectory == "hover":
            return HoverReference((self.hover_x_m, self.hover_y_m, self.hover_z_m), self.psi_d_rad)
        if self.trajectory == "figure8":
            return Figure8Reference(self.helix_radius_m, self.helix_omega_rad_s, self.helix_climb_m_s,
                                    self.psi_d_rad, self.helix_phase_rad)
        return LineReference(self.line_speed_m_s, self.helix_climb_m_s, self.psi_d_rad)

    def truth_params(self):
        return TABLE4.scaled(mass=self.mass_factor, inertia=self.inertia_factor, drag=self.drag_factor)

    def airframe_config(self) -> Airframe:
        """The true plant's :class:`plant_fmu.airframe.Airframe`: the ``airframe`` preset, the
        coefficients given (>= 0) over it, rotor_drag_kd and inflow_kz times ``drag_factor``
        (the same mismatch factor as Table 4's drag).  "off" without overrides: NO_AIRFRAME."""
        base = RECOMMENDED if self.airframe == "recommended" else {}
        vals = {n: float(base.get(n, 0.0) if getattr(self, n) == -1.0 else getattr(self, n))
                for n in AIRFRAME_OVERRIDES}
        if not any(vals.values()):
            return NO_AIRFRAME
        vals["rotor_drag_kd"] *= self.drag_factor
        vals["inflow_kz"] *= self.drag_factor
        return replace(NO_AIRFRAME, **vals)

    def smc_gains(self) -> SMCGains:
        """The controller's gains: Table 2 with the attitude boundary layers of
        ``smc_attitude_k_over_sigma_1_s`` (eq. (23): sigma = k / (k / sigma))."""
        v = self.smc_attitude_k_over_sigma_1_s
        if v == _DEFAULTS.smc_attitude_k_over_sigma_1_s:
            return TABLE2
        return replace(TABLE2, sigma_phi=TABLE2.k_phi / v, sigma_theta=TABLE2.k_theta / v, sigma_psi=TABLE2.k_psi / v)

    def smc_config(self) -> SMCConfig:
        """The controller's step and guards: SMCConfig's defaults at this run's step, with
        ``smc_motor_lag_s`` (-1: the true airframe's motor lag)."""
        lag = self.smc_motor_lag_s
        if lag == -1.0:
            lag = self.airframe_config().tau_motor_s
        return SMCConfig(dt_s=self.step_size_s, motor_lag_s=float(lag))

    def process_airframe_values(self) -> dict:
        """FilterTuning.process_* of ``estimator_airframe`` ({} for "off"): the nominal
        vehicle's rotor drag, inflow, rotor radius and motor lag (no drag_factor)."""
        if self.estimator_airframe == "off":
            return {}
        nominal = replace(self, drag_factor=1.0).airframe_config()
        return {"process_" + n: float(getattr(nominal, n))
                for n in ("rotor_drag_kd", "inflow_kz", "rotor_radius_m", "tau_motor_s", "rotor_k_eta")}

    def loop_config(self):
        """The :class:`cosim.flight.coreloop.LoopConfig` of this run (validates every value)."""
        from cosim.flight.coreloop import LoopConfig, WindConfig
        return LoopConfig(
            stop_time_s=self.stop_time_s, step_size_s=self.step_size_s, seed=int(self.seed),
            noise=self.noise, gyro_model=self.gyro_model,
            gps_rate_hz=(None if self.gps_rate_hz == 0.0 else float(self.gps_rate_hz)),
            faults=self.fault_specs(), reference=self.reference(), truth_params=self.truth_params(),
            model_params=TABLE4, tuning=self.tuning(), detector=self.detector(), monitor=self.monitor(),
            fault_tolerance=self.fault_tolerance_config(),
            estimator_mode=self.estimator_mode, feedback=self.feedback, latency_gps_steps=self.latency_gps_steps,
            output_correction=self.output_correction, airframe=self.airframe_config(), gains=self.smc_gains(),
            smc=self.smc_config(),
            estimator_values=self._estimator_values(),
            wind=WindConfig((float(self.wind_x_m_s), float(self.wind_y_m_s), float(self.wind_z_m_s)),
                            float(self.gust_sigma_m_s), float(self.gust_tau_s)))

    def _estimator_values(self) -> Optional[dict]:
        """The FTCEKF parameters the core loop builds its estimator from when the run has
        ``estimator_options`` (every value as the FMU path sets it; the scenario's base keys
        first); None otherwise (the estimator is built from tuning(), detector(), ...)."""
        if not self.estimator_options:
            return None
        if self.monitor_mode != "none":
            raise SpecError("estimator options given by their FMU names do not go with monitor_mode "
                            "(a passive second detector exists on the core loop only)")
        return {"mode": self.estimator_mode, "q_preset": self.q_preset, "r_preset": self.r_preset,
                "noise_profile": self.noise, "detector_mode": self.detector_mode, "gyro_model": self.gyro_model,
                "step_size_s": float(self.step_size_s), **self.estimator_parameters(), "preset": "paper"}

    def estimator_parameters(self) -> dict:
        """FTCEKF.fmu's parameters of this run (by the schema's names), with its
        ``estimator_options`` over them: what the FMU path sets and, for a run with options the
        campaign has no field of, what the core loop builds its estimator from."""
        tun, det = self.tuning(), self.detector()
        est = {"window": det.window, "pfa_upper": det.pfa_upper, "pfa_lower": det.pfa_lower,
               "stuck_count": det.stuck_count, "persistence": det.persistence,
               "arming_delay_s": det.arming_delay_s, "rho": det.rho, "mu": det.mu,
               "paper_w_source": det.paper_w_source,
               "r_preset": "custom", "R1": tun.R1, "R2": tun.R2, "R3": tun.R3, "R4": tun.R4}
        if any(getattr(self, n) is not None for n in ("Q1", "Q2", "Q3", "Q4")):
            est.update(q_preset="custom", Q1=tun.Q1, Q2=tun.Q2, Q3=tun.Q3, Q4=tun.Q4)
        if self.keep_last_attitude:
            est.update(keep_last_attitude=True)
        if self.handover_state:
            est.update(handover_state=True)
        if self.track_torque_gain:
            est.update(track_torque_gain=True)
        if self.gyro_onset_lookback:
            est.update(gyro_onset_lookback=True)
        est.update(fault_tolerance=self.fault_tolerance,
                   **{f"monitor_{sn}": bool(getattr(self, f"monitor_{sn}")) for sn in ("gyro",) + FT_SENSORS})
        for sn in FT_SENSORS:
            est.update({f"window_{sn}": self._ft_window(sn), f"pfa_upper_{sn}": self.ft_pfa_upper,
                        f"pfa_lower_{sn}": self.ft_pfa_lower, f"stuck_count_{sn}": self.ft_stuck_count,
                        f"persistence_{sn}": self.ft_persistence})
        if self.nis_calibration_spread:
            est.update(nis_calibration_spread=True)
        if self.ft_gross_factor:
            est.update(nis_gross_factor=float(self.ft_gross_factor))
        est.update(noise_profile=self.noise, nis_calibration_s=float(self.nis_calibration_s),
                   latency_gps_steps=int(self.latency_gps_steps))
        if self.output_correction:
            est.update(output_correction=True)
        if not self.quantized_stuck:
            est.update(lsb_gyro_rad_s=0.0, lsb_mag_uT=0.0)
        est.update(self.process_airframe_values())
        if tun.layout().augmented:
            est.update(gyro_bias_states=tun.gyro_bias_states, mag_bias_states=tun.mag_bias_states,
                       disturbance_states=tun.disturbance_states, drag_state=tun.drag_state,
                       wind_states=tun.wind_states, gyro_scale_states=tun.gyro_scale_states,
                       torque_gain_states=tun.torque_gain_states,
                       torque_gain_lookback_s=tun.torque_gain_lookback_s,
                       torque_gain_all_terms=tun.torque_gain_all_terms, gust_states=tun.gust_states,
                       gust_state_tau_s=tun.gust_state_tau_s, force_gain_states=tun.force_gain_states,
                       bias_learning_start_s=tun.bias_learning_start_s,
                       **{n: getattr(tun, n) for n in AUGMENTED_Q + AUGMENTED_P0})
        if tun.Q2_cekf2 > 0.0:
            est.update(Q2_cekf2=tun.Q2_cekf2, Q2_cekf2_from_s=tun.Q2_cekf2_from_s)
        est.update(dict(self.estimator_options))
        return est

    # ------------------------------------------------------------ FMU path
    def fmu_expressible(self) -> tuple[bool, str]:
        """Whether this run can be flown through the four FMUs with the same numbers, and why not."""
        if self.trajectory not in FMU_TRAJECTORIES:
            return False, f"trajectory {self.trajectory!r} exists on the core path only (FMU: helix, hover)"
        if self.gust_sigma_m_s > 0.0:
            return False, "wind gusts are generated by the core loop (the FMU system takes constant wind only)"
        return True, ""

    def scenario(self):
        """The equivalent :class:`cosim.flight.scenarios.Scenario` (FMU parameters) of an FMU-expressible run."""
        from cosim.flight.scenarios import FaultConfig, Scenario
        ok, why = self.fmu_expressible()
        if not ok:
            raise SpecError(f"run is not expressible as FMU parameters: {why}")
        truth = self.truth_params()
        quad = {f.name: float(getattr(truth, f.name)) for f in fields(truth)}
        quad.update(wind_x=float(self.wind_x_m_s), wind_y=float(self.wind_y_m_s), wind_z=float(self.wind_z_m_s))
        af = self.airframe_config()
        if af.active:                  # Quadrotor.fmu's parameters carry the Airframe field names
            quad.update({f.name: float(getattr(af, f.name)) for f in fields(af)})
        smc = {"psi_d_rad": float(self.psi_d_rad)}
        g = self.smc_gains()
        if g is not TABLE2:
            smc.update(sigma_phi=g.sigma_phi, sigma_theta=g.sigma_theta, sigma_psi=g.sigma_psi)
        lag = self.smc_config().motor_lag_s
        if lag > 0.0:
            smc.update(motor_lag=lag)
        if self.trajectory == "helix":
            smc.update(helix_radius=float(self.helix_radius_m), helix_omega=float(self.helix_omega_rad_s),
                       helix_climb_rate=float(self.helix_climb_m_s), helix_phase=float(self.helix_phase_rad))
        else:
            smc.update(hover_x=float(self.hover_x_m), hover_y=float(self.hover_y_m), hover_z=float(self.hover_z_m))
        est = self.estimator_parameters()
        faults = self.fault_configs()
        if not faults:
            faults = (FaultConfig(sensor="none", mode="none"),)
        fault, extra = faults[0], tuple(faults[1:])
        return Scenario(name="campaign-run", stop_time_s=self.stop_time_s, step_size_s=self.step_size_s,
                        seed=int(self.seed), noise_profile=self.noise, gyro_model=self.gyro_model,
                        gps_rate_hz=float(self.gps_rate_hz), trajectory=self.trajectory, feedback=self.feedback,
                        estimator_mode=self.estimator_mode, q_preset=self.q_preset,
                        # every estimator value is in the parameters: the FMU flies them as they are
                        estimator_preset="paper",
                        detector_mode=self.detector_mode, fault=fault, extra_faults=extra,
                        parameters={"Quadrotor": quad, "SMC": smc, "FTCEKF": est}).validate()

    def to_dict(self) -> dict:
        return asdict(self)


#: RunParams fields whose None means FilterTuning's default
_AUG_OPTIONAL = ("Q_gyro_bias", "Q_mag_bias", "Q_dist_torque", "Q_dist_force", "Q_drag", "Q_wind",
                 "Q_gyro_scale", "bias_learning_start_s", "P0_gyro_scale", "P0_wind", "Q2_cekf2",
                 "Q2_cekf2_from_s", "Q_torque_gain", "P0_torque_gain", "torque_gain_lookback_s",
                 "Q_gust", "P0_gust", "gust_state_tau_s", "Q_force_gain", "P0_force_gain")
PARAM_FIELDS = {f.name: f for f in fields(RunParams)}
_DEFAULTS = RunParams()
_CHOICES: dict[str, tuple] = {
    "noise": tuple(NOISE_PROFILES), "gyro_model": GYRO_MODELS, "trajectory": TRAJECTORIES,
    "fault_sensor": FAULT_SENSORS, "fault_mode": FAULT_MODES, "estimator_mode": SCENARIOS,
    "fault2_sensor": FAULT_SENSORS, "fault2_mode": FAULT_MODES, "fault_tolerance": FT_MODES,
    "feedback": FEEDBACKS, "q_preset": tuple(Q_PRESETS), "r_preset": R_PRESETS, "detector_mode": DETECTOR_MODES,
    "paper_w_source": PAPER_W_SOURCES, "monitor_mode": ("none",) + tuple(DETECTOR_MODES),
    "airframe": AIRFRAME_PRESETS, "estimator_airframe": ("off", "nominal"),
}
_POSITIVE = {"smc_attitude_k_over_sigma_1_s", "duration_s", "step_size_s", "mass_factor", "inertia_factor", "gust_tau_s",
             "Q1", "Q2", "Q3", "Q4", "R1", "R2", "R3", "R4", "mu", "rho", "P0_gyro_scale", "P0_wind",
             "P0_torque_gain", "P0_gust", "gust_state_tau_s", "P0_force_gain"}
_NONNEG = {"Q_gyro_bias", "Q_mag_bias", "Q_dist_torque", "Q_dist_force", "Q_drag", "Q_wind", "Q_gyro_scale",
           "bias_learning_start_s", "Q2_cekf2", "Q2_cekf2_from_s", "Q_torque_gain", "torque_gain_lookback_s", "Q_gust", "Q_force_gain",
           "stop_after_fault_s", "gps_rate_hz", "fault_time_s", "fault2_time_s", "drag_factor", "gust_sigma_m_s",
           "arming_delay_s", "helix_radius_m", "line_speed_m_s", "pfa_lower", "ft_pfa_lower"}


def param_kind(name: str) -> type:
    d = getattr(_DEFAULTS, name)
    if name in ("Q1", "Q2", "Q3", "Q4", "R1", "R2", "R3", "R4") + _AUG_OPTIONAL:
        return float
    return type(d)


def check_value(name: str, value: Any, where: str) -> Any:
    """Validate and normalise one run parameter; raises SpecError naming ``where``."""
    if name not in PARAM_FIELDS:
        raise SpecError(f"{where}: unknown key {name!r}; allowed: {', '.join(PARAM_FIELDS)}")
    kind = param_kind(name)
    if isinstance(value, np.generic):
        value = value.item()
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SpecError(f"{where}: {name} = {value!r}, expected a finite number")
        value = float(value)
        if name in _POSITIVE and value <= 0.0:
            raise SpecError(f"{where}: {name} = {value!r}, must be > 0")
        if name in _NONNEG and value < 0.0:
            raise SpecError(f"{where}: {name} = {value!r}, must be >= 0")
        if name in ("pfa_upper", "ft_pfa_upper") and not 0.0 < value < 0.5:
            raise SpecError(f"{where}: {name} = {value!r}, must be in (0, 0.5)")
        if name in ("pfa_lower", "ft_pfa_lower") and not value < 0.5:
            raise SpecError(f"{where}: {name} = {value!r}, must be in [0, 0.5)")
        if name == "nis_calibration_s" and not (value >= 0.0 or value == -1.0):
            raise SpecError(f"{where}: {name} = {value!r}, must be >= 0 s, or -1 (the profile's default)")
        if name == "smc_motor_lag_s" and not (value >= 0.0 or value == -1.0):
            raise SpecError(f"{where}: {name} = {value!r}, must be >= 0 s (0 = the paper's law), "
                            "or -1 (the true airframe's tau_motor_s)")
        if name in AIRFRAME_OVERRIDES and not (value >= 0.0 or value == -1.0):
            raise SpecError(f"{where}: {name} = {value!r}, must be >= 0 (0 = that effect off), "
                            "or -1 (the airframe preset's value)")
    elif kind is bool:
        if not isinstance(value, bool):
            raise SpecError(f"{where}: {name} = {value!r}, expected true or false")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SpecError(f"{where}: {name} = {value!r}, expected an integer")
        lo = {"seed": 0, "window": 1, "persistence": 1, "stuck_count": 0,
              "ft_window": 1, "ft_persistence": 1, "ft_stuck_count": 0, "latency_gps_steps": 0,
              "ft_window_gps_pos": 0}[name]
        if value < lo or (name in ("stuck_count", "ft_stuck_count") and value == 1):
            extra = " (0 disables, else >= 2)" if name.endswith("stuck_count") else ""
            raise SpecError(f"{where}: {name} = {value!r}, must be an integer >= {lo}{extra}")
    else:
        if not isinstance(value, str):
            raise SpecError(f"{where}: {name} = {value!r}, expected a string")
        if name in _CHOICES and value not in _CHOICES[name]:
            raise SpecError(f"{where}: {name} = {value!r}, allowed: {', '.join(_CHOICES[name])}")
        if name in ("fault_axes", "fault2_axes") and (not value or any(c not in AXES for c in value)
                                                      or len(set(value)) != len(value)):
            raise SpecError(f"{where}: {name} = {value!r}, must be a non-empty subset of 'xyz'")
    return value



#: keys added after campaign folders were first written, left out of the hash while at their
#: default: a run of a folder that predates them is the same run (airframe off, 12 states), so the folder
#: still resumes and --verify-fmu still compares its records.  to_dict keeps every key.
_HASH_OMIT_AT_DEFAULT = (("airframe",) + AIRFRAME_OVERRIDES
                         + ("gyro_bias_states", "mag_bias_states", "disturbance_states", "drag_state", "wind_states",
                            "gyro_scale_states", "torque_gain_states", "gust_states", "torque_gain_all_terms",
                            "force_gain_states", "keep_last_attitude", "handover_state", "output_correction", "estimator_airframe",
                            "smc_attitude_k_over_sigma_1_s", "smc_motor_lag_s", "nis_calibration_spread", "track_torque_gain",
                            "gyro_onset_lookback", "ft_gross_factor",
                            "ft_window_gps_pos", "estimator_options")
                         + _AUG_OPTIONAL)


def params_hash(p: RunParams) -> str:
    d = p.to_dict()
    for k in _HASH_OMIT_AT_DEFAULT:
        if d[k] == getattr(_DEFAULTS, k):
            del d[k]
    raw = json.dumps(d, sort_keys=True, allow_nan=False).encode()
    return hashlib.sha256(raw).hexdigest()[:16]


def make_params(values: dict, where: str = "run") -> RunParams:
    """RunParams from a dict of (already checked) values; validates the whole run."""
    if "estimator_options" in values:       # (name, value) pairs, as JSON gives them back: lists
        values = {**values, "estimator_options": tuple(sorted((str(k), v) for k, v in values["estimator_options"]))}
    p = replace(_DEFAULTS, **values)
    try:
        p.loop_config()
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None
    if p.monitor_mode == p.detector_mode:
        raise SpecError(f"{where}: monitor_mode = {p.monitor_mode!r} is the acting detector's own mode; "
                        "a monitor compares another mode (or \"none\")")
    if p.fault_active and p.fault_time_s >= p.duration_s:
        raise SpecError(f"{where}: fault_time_s = {p.fault_time_s} s is not before duration_s = {p.duration_s} s")
    if p.fault2_active and not p.fault_active:
        raise SpecError(f"{where}: fault2_sensor = {p.fault2_sensor!r} without a first fault "
                        "(fault_sensor / fault_mode \"none\"): put it in fault_*")
    return p

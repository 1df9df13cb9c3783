"""FTCEKF estimator FMU: thin FMI adapter over :class:`estimator_fmu.ftcekf.FTCEKF`.

Per doStep(t, h), in the project's Gauss-Seidel order plant -> sensors ->
estimator -> controller: the sensor inputs are the readings of the state at
t + h and the command inputs u1..u4 are the controller's output held over
[t, t + h].  The core projects ahead over [t, t + h] with that command and
updates with the readings, so the outputs at t + h are the estimate of the
state at t + h (see ftcekf.py), which the controller then uses.  h must be an
integer multiple n of ``step_size_s`` (n predictions, one update).  At
initialization the outputs are X0 and sqrt(P0).
"""
from __future__ import annotations

import math

from fmi_support.slave_base import ProjectSlave, SlaveError
from plant_fmu.slave import check_declared
from plant_fmu.params import STATE_DESCRIPTIONS, STATE_NAMES, STATE_UNITS, QuadrotorParams, TABLE4
from estimator_fmu.config import (DETECTOR_MODES, GYRO_MODELS, MONITORED_SENSORS, PAPER_W_SOURCES,
                                  PROCESS_AIRFRAME, Q_PRESETS, R_NAMES, SCENARIOS, ConfigError,
                                  DetectorConfig, FaultToleranceConfig, FilterTuning, SensorTestConfig, resolve_r)
from estimator_fmu.delay import MAX_LATENCY_STEPS, DelayedFusion
from estimator_fmu.ftcekf import HANDOVER_REASONS, SENSOR_BITS, FTCEKF as FTCEKFCore
from estimator_fmu.monitor import FAULT_TESTS
from estimator_fmu.options import (AUG_PARAMS as _AUG_PARAMS, OPTIONS, PRESET_NAMES, SENSOR_PARAMS as _SENSOR_PARAMS,
                                   SENSOR_WORDS, START_VALUES, preset_values)
from estimator_fmu.states import BLOCKS

_Q_CHOICES = tuple(Q_PRESETS) + ("custom",)
#: upper bound on h / step_size_s (filter predictions in one doStep): a bound on the work per call
MAX_PREDICTIONS_PER_STEP = 10_000
_TUNING = FilterTuning()


def _auto(v) -> float | None:
    """An FMU parameter whose -1 means "from the sensor profile" (None in the configuration)."""
    v = float(v)
    return None if v == -1.0 else v
_HAT_NAMES = tuple(n + "_hat" for n in STATE_NAMES)
#: augmented states (estimator_fmu.states): block -> (output names, unit, words); 0 when the block is off
_AUG_OUT = {
    "gyro_bias": (("gyro_bias_x_hat", "gyro_bias_y_hat", "gyro_bias_z_hat"), "rad/s", "gyroscope bias b_g"),
    "gyro_scale": (("gyro_scale_x_hat", "gyro_scale_y_hat", "gyro_scale_z_hat"), "1",
                   "gyroscope scale-factor error k_g"),
    "mag_bias": (("mag_bias_x_hat", "mag_bias_y_hat", "mag_bias_z_hat"), "uT", "magnetometer hard-iron offset b_m"),
    "dist_torque": (("dist_phi_ddot_hat", "dist_theta_ddot_hat", "dist_psi_ddot_hat"), "rad/s2",
                    "unmodelled angular acceleration d_eta"),
    "dist_force": (("dist_ax_hat", "dist_ay_hat", "dist_az_hat"), "m/s2",
                   "unmodelled acceleration d_xi (earth frame)"),
    "drag": (("drag_hat",), "1/s", "horizontal drag per unit mass c_d"),
    "wind": (("wind_x_hat", "wind_y_hat"), "m/s", "horizontal wind (earth frame) w"),
    "torque_gain": (("torque_gain_x_hat", "torque_gain_y_hat", "torque_gain_z_hat"), "1",
                    "torque-gain error k_tau (true inertia I / (1 + k_tau))"),
    "gust": (("gust_x_hat", "gust_y_hat"), "m/s", "horizontal gust g (earth frame), on top of the wind w"),
    "force_gain": (("force_gain_hat",), "1", "force gain k_F: every translational force per unit mass times "
                   "1 + k_F (true mass m / (1 + k_F))"),
}
_SIGMA_NAMES = tuple("sigma_" + n for n in STATE_NAMES)
_DETECTOR = DetectorConfig()
_FT = FaultToleranceConfig()
_ST = SensorTestConfig()
_FT_MODES = ("auto", "on", "off")
_SENSOR_WORDS = SENSOR_WORDS
_FT_OUT = {sn: (f"fault_{sn}", f"fault_stat_{sn}", f"fault_test_{sn}") for sn in MONITORED_SENSORS}
_FT_OUT_NAMES = tuple(n for names in _FT_OUT.values() for n in names)   # the order of core.sensor_outputs()
_TEST_TABLE = ", ".join(f"{i} = {n}" for i, n in enumerate(FAULT_TESTS))
_HANDOVER_TABLE = ", ".join(f"{i} = {n}" for i, n in enumerate(HANDOVER_REASONS))
_BITS_TABLE = ", ".join(f"{b} = {s}" for s, b in SENSOR_BITS.items())
#: FMU variable of each configuration field whose name differs.
_FIELD_TO_VARIABLE = {"mode": "detector_mode", "scenario": "mode", "lsb": "lsb_gyro_rad_s",
                      "calibration_spread": "nis_calibration_spread",
                      "noise_std": "noise_std_gyro_rad_s", "calibration_s": "nis_calibration_s",
                      "saturation": "saturation_gyro_rad_s"}
#: the same for the tests of mag, gps_pos, gps_vel (None: <field>_<sensor>)
_SENSOR_FIELD_TO_VARIABLE = {"readmit_s": "readmit_{}_s", "lsb": "lsb_{}_uT", "noise_std": "noise_std_{}_uT",
                             "calibration_s": "nis_calibration_s", "stuck_pfa": "stuck_pfa",
                             "calibration_spread": "nis_calibration_spread", "gross_factor": "nis_gross_factor"}
_FIELD_TO_VARIABLE.update({f"X0[{i}]": f"{n}0_hat" for i, n in enumerate(STATE_NAMES)})

_SENSOR_INPUTS = (
    ("mag_x", "uT", "magnetometer reading, body x"),
    ("mag_y", "uT", "magnetometer reading, body y"),
    ("mag_z", "uT", "magnetometer reading, body z"),
    ("gyro_x", "rad/s", "gyroscope reading, x (body rate p for gyro_model=body, phi_dot for euler)"),
    ("gyro_y", "rad/s", "gyroscope reading, y (body rate q, or theta_dot)"),
    ("gyro_z", "rad/s", "gyroscope reading, z (body rate r, or psi_dot)"),
    ("gps_x", "m", "GPS position x, earth frame"),
    ("gps_y", "m", "GPS position y, earth frame"),
    ("gps_z", "m", "GPS position z (up), earth frame"),
    ("gps_vx", "m/s", "GPS velocity x, earth frame"),
    ("gps_vy", "m/s", "GPS velocity y, earth frame"),
    ("gps_vz", "m/s", "GPS velocity z (up), earth frame"),
)


class FTCEKF(ProjectSlave):
    """Fault-tolerant CEKF attitude/state estimator (section 3.2), one filter period per step."""

    description = ("Fault-tolerant CEKF of Nasri et al. (section 3.2): CEKF1 (magnetometer, gyro, GPS) "
                   "and CEKF2 (no gyro) on the plant's own model, with a gyro fault detector (chi-square "
                   "NIS or the paper's likelihood, eqs. 45-48) that switches to CEKF2. Outputs the active "
                   "filter's estimate at t+h, its standard deviations, the fault flag and mode.")

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # ---------------------------------------------------------------- inputs
        for name, unit, desc in _SENSOR_INPUTS:
            self.real(name, "input", unit=unit, description=desc)
        self.boolean("gps_new", "input", description="True when the GPS inputs are a new sample "
                     "(otherwise the GPS rows are not used this step)", start=True)
        self.real("u1", "input", unit="N", description="total thrust command held over the step",
                  start=TABLE4.m * TABLE4.g)
        self.real("u2", "input", unit="N",
                  description="roll differential thrust command held over the step (torque d*u2)")
        self.real("u3", "input", unit="N",
                  description="pitch differential thrust command held over the step (torque d*u3)")
        self.real("u4", "input", unit="N.m", description="yaw torque command held over the step")
        # --------------------------------------------------------------- outputs
        for name, unit, desc in zip(STATE_NAMES, STATE_UNITS, STATE_DESCRIPTIONS):
            self.real(name + "_hat", "output", unit=unit, description="estimated " + desc)
        for name, unit, desc in zip(STATE_NAMES, STATE_UNITS, STATE_DESCRIPTIONS):
            self.real("sigma_" + name, "output", unit=unit, min=0.0,
                      description=f"standard deviation of the {desc} estimate, sqrt(P_ii) of the active filter")
        self.boolean("fault_flag", "output", description="gyro fault declared (latched)")
        self.real("detector_statistic", "output", unit="1",
                  description="detector statistic: window mean of the gyro NIS (nis mode, 3 when "
                              "healthy) or NL of eq. 47 (paper mode); 0 before the first step")
        self.real("detector_threshold_upper", "output", unit="1", variability="discrete",
                  description="fault when the statistic is above this: chi-square upper threshold / N "
                              "(nis mode) or mu (paper mode)")
        self.real("detector_threshold_lower", "output", unit="1", variability="discrete",
                  description="nis mode: fault when the statistic is below this (variance collapse; "
                              "0 when disabled); paper mode: 0 (unused)")
        self.integer("active_mode", "output", start=1, min=1, max=2,
                     description="active filter: 1 = CEKF1 (gyro + the admitted sensors), 2 = CEKF2 (no gyro; "
                                 "the admitted magnetometer/GPS); active_sensors says which")
        self.real("detection_time_s", "output", unit="s",
                  description="time the gyro fault was declared; -1 if none (yet). With a latency "
                              "(latency_*_steps) the validity time of the reading that showed it", start=-1.0)
        self.real("detection_known_s", "output", unit="s",
                  description="time at which fault_flag went up; -1 if none (yet). Equal to detection_time_s "
                              "without a latency; with one, later (the delayed horizon sees a reading late; a "
                              "stuck gyro is caught as its readings arrive)", start=-1.0)
        # ------------------------------------------------ fault tolerance (every sensor)
        for sn in MONITORED_SENSORS:
            unit, words = _SENSOR_WORDS[sn]
            self.integer(f"fault_{sn}", "output", start=0, min=0, max=1,
                         description=f"{words} declared faulty and excluded: 1 (latched), back to 0 on "
                                     f"re-admission")
            stat = ("gyro detector statistic on CEKF1 (window mean of the gyro NIS, 3 when healthy; NL of eq. 47 "
                    "in paper mode); while the gyro is declared, the window mean of its NIS against CEKF2"
                    if sn == "gyro" else
                    f"window mean of the {words} NIS nu^T S^-1 nu on CEKF2 (CEKF1 in mode cekf1) before the "
                    f"update, 3 when healthy; also while excluded (then against the filter not using it)")
            self.real(f"fault_stat_{sn}", "output", unit="1", description=stat + "; 0 before the first sample")
            self.integer(f"fault_test_{sn}", "output", start=0, min=0, max=len(FAULT_TESTS) - 1,
                         description=f"test that declared the {words} fault: {_TEST_TABLE}")
        self.integer("active_sensors", "output", start=sum(SENSOR_BITS.values()), min=0,
                     max=sum(SENSOR_BITS.values()),
                     description=f"sensors the output filter uses, sum of {_BITS_TABLE}")
        self.integer("handover_reason", "output", start=0, min=0, max=len(HANDOVER_REASONS) - 1,
                     description=f"why active_mode last changed: {_HANDOVER_TABLE}")
        for block in BLOCKS:
            names, unit, words = _AUG_OUT[block]
            for axis, name in zip("xyz", names):
                where = f", {axis}" if len(names) > 1 else ""
                self.real(name, "output", unit=unit,
                          description=f"estimated {words}{where} (active filter; 0 when its states are off)")
        # ------------------------------------------------------------ parameters
        # every parameter from the option schema, in its order (estimator_fmu.options)
        for opt in OPTIONS:
            getattr(self, opt.kind)(opt.name, "parameter", **opt.fmi_kwargs())
        self.core: FTCEKFCore | None = None
        self._aug_names: list[str] = []
        self._logged: set[str] = set()
        self._t_origin_s: float | None = None
        #: the parameters the preset moved at the last initialization (name -> value)
        self.preset_changes: dict = {}
        #: the parameters the host wrote before initialization (they keep their value)
        self._explicit: set[str] = set()
        self._vr_names: dict | None = None
        self._restoring = False

    # ------------------------------------------------------------------ build
    def _note_set(self, vrs) -> None:
        """Record the parameters a host writes (fmi2Set*) before initialization: set explicitly,
        they override their preset entry even at their start value."""
        names = self._vr_names
        if names is None:
            names = self._vr_names = {vr: v.name for vr, v in self.vars.items()}
        self._explicit.update(names[vr] for vr in vrs if vr in names)

    def set_real(self, vrs, values):
        if not self._initialized:
            self._note_set(vrs)
        return super().set_real(vrs, values)

    def set_integer(self, vrs, values):
        if not self._initialized:
            self._note_set(vrs)
        return super().set_integer(vrs, values)

    def set_boolean(self, vrs, values):
        if not self._initialized:
            self._note_set(vrs)
        return super().set_boolean(vrs, values)

    def set_string(self, vrs, values):
        if not self._initialized:
            self._note_set(vrs)
        return super().set_string(vrs, values)

    def _apply_preset(self) -> None:
        """Give every parameter neither written by the host (fmi2Set*) nor moved from its start
        value its ``preset`` entry (estimator_fmu.options): the FMU's variables then read back
        the values the estimator flies."""
        if self.preset not in PRESET_NAMES:
            raise SlaveError(f"preset = {self.preset!r}: must be one of {', '.join(PRESET_NAMES)}")
        if self._restoring:          # a saved state holds the values it flew, the preset's included
            return
        given = {n: getattr(self, n) for n in START_VALUES}
        changes, notes = preset_values(self.preset, given, explicit=self._explicit)
        self.__dict__.update(changes)
        self.preset_changes = dict(changes)
        for note in notes:
            if note not in self._logged:
                self._logged.add(note)
                self.log_warning(note)

    def _build(self) -> FTCEKFCore:
        self._apply_preset()
        # before the core allocates the window and history buffers
        check_declared(self, ("window", "window_mag", "window_gps_pos", "window_gps_vel", "history_s",
                              "latency_imu_steps", "latency_gps_steps"))
        for name in ("m", "Ix", "Iy", "Iz"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise SlaveError(f"{name} = {v!r}: must be finite and > 0")
        drag = float(self.drag)
        if not (math.isfinite(drag) and drag >= 0.0):
            raise SlaveError(f"drag = {drag!r}: must be finite and >= 0 (a factor, 1 = Table 4)")
        ts = float(self.step_size_s)
        if not (math.isfinite(ts) and ts > 0.0):
            raise SlaveError(f"step_size_s = {ts!r}: must be finite and > 0 s")
        for name, allowed in (("mode", SCENARIOS), ("q_preset", _Q_CHOICES), ("gyro_model", GYRO_MODELS),
                              ("fault_tolerance", _FT_MODES),
                              ("detector_mode", DETECTOR_MODES), ("paper_w_source", PAPER_W_SOURCES)):
            if getattr(self, name) not in allowed:
                raise SlaveError(f"{name} = {getattr(self, name)!r}: must be one of {', '.join(allowed)}")
        if self.q_preset != "custom":
            # Q1..Q4 are used only with q_preset = custom: a value set beside a preset would be
            # ignored without a word, so it is refused (a value equal to its start value cannot
            # be told from an untouched one and passes)
            moved = [n for n in ("Q1", "Q2", "Q3", "Q4") if float(getattr(self, n)) != getattr(_TUNING, n)
                     and math.isfinite(float(getattr(self, n))) and float(getattr(self, n)) >= 0.0]
            # (an invalid value is reported with its range by check_declared below, as before)
            if moved:
                raise SlaveError(f"{', '.join(f'{n} = {float(getattr(self, n))!r}' for n in moved)}: "
                                 f"Q1..Q4 are used only with q_preset = custom, but q_preset = "
                                 f"{self.q_preset!r} (Table 5's values); set q_preset = custom to fly them")
        try:
            params = QuadrotorParams(m=float(self.m), Ix=float(self.Ix), Iy=float(self.Iy),
                                     Iz=float(self.Iz)).scaled(drag=drag)
            q = (tuple(float(getattr(self, n)) for n in ("Q1", "Q2", "Q3", "Q4"))
                 if self.q_preset == "custom" else Q_PRESETS[self.q_preset])
            # resolve_r counts an Ri as set when it differs from Table 5's (the start value), refuses
            # it beside table5 / matched; FilterTuning checks the values
            given = {n: float(getattr(self, n)) for n in R_NAMES}
            # the GPS latency beyond the magnetometer's and gyro's is the receiver's own (in a
            # Jacobi host both carry the co-simulation's lag on top)
            fused = max(0, int(self.latency_gps_steps) - int(self.latency_imu_steps)) * float(self.step_size_s)
            r, _r_from = resolve_r(self.r_preset, self.noise_profile, given, gps_latency_fused_s=fused,
                                   gyro_bias_states=bool(self.gyro_bias_states),
                                   mag_bias_states=bool(self.mag_bias_states),
                                   gyro_scale_states=bool(self.gyro_scale_states))
            aug = {"bias_learning_start_s": float(self.bias_learning_start_s), "Q2_cekf2": float(self.Q2_cekf2),
                   "Q2_cekf2_from_s": float(self.Q2_cekf2_from_s),
                   "torque_gain_lookback_s": float(self.torque_gain_lookback_s),
                   "torque_gain_all_terms": bool(self.torque_gain_all_terms),
                   "gust_state_tau_s": float(self.gust_state_tau_s)}
            aug.update({n: float(getattr(self, n)) for n in PROCESS_AIRFRAME})
            for switch, _words, blocks in _AUG_PARAMS:
                aug[switch] = bool(getattr(self, switch))
                for qn, pn, _unit, _what, _kind in blocks:
                    aug[qn], aug[pn] = float(getattr(self, qn)), float(getattr(self, pn))
            tuning = FilterTuning(Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3], R1=r[0], R2=r[1], R3=r[2], R4=r[3],
                                  X0=tuple(float(getattr(self, n + "0_hat")) for n in STATE_NAMES),
                                  P0=float(self.P0), gyro_model=self.gyro_model, **aug)
            detector = DetectorConfig(mode=self.detector_mode, window=int(self.window),
                                      pfa_upper=float(self.pfa_upper), pfa_lower=float(self.pfa_lower),
                                      stuck_count=int(self.stuck_count), persistence=int(self.persistence),
                                      arming_delay_s=float(self.arming_delay_s), rho=float(self.rho),
                                      lsb=_auto(self.lsb_gyro_rad_s), noise_std=_auto(self.noise_std_gyro_rad_s),
                                      stuck_pfa=float(self.stuck_pfa), calibration_s=_auto(self.nis_calibration_s),
                                      saturation=_auto(self.saturation_gyro_rad_s),
                                      calibration_spread=bool(self.nis_calibration_spread),
                                      mu=float(self.mu), paper_w_source=self.paper_w_source)
            ft = self._fault_tolerance()
            core = FTCEKFCore(tuning, detector, self.mode, params, fault_tolerance=ft,
                              noise_profile=self.noise_profile)
            li, lg = int(self.latency_imu_steps), int(self.latency_gps_steps)
            if li or lg:
                if li < 0 or lg < 0 or max(li, lg) > MAX_LATENCY_STEPS:
                    raise SlaveError(f"latency_imu_steps = {li}, latency_gps_steps = {lg}: each must be in "
                                     f"[0, {MAX_LATENCY_STEPS}]")
                core = DelayedFusion(core, li, lg, bool(self.output_correction))
        except ConfigError as exc:
            var = _FIELD_TO_VARIABLE.get(exc.field, exc.field)
            raise SlaveError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc
        except ValueError as exc:
            raise SlaveError(f"parameter: {exc}") from exc
        # the parameters the configuration did not use (Q1..Q4 with a preset) must be valid too
        check_declared(self)
        return core

    def _fault_tolerance(self) -> FaultToleranceConfig:
        if self.fault_tolerance not in _FT_MODES:
            raise SlaveError(f"fault_tolerance = {self.fault_tolerance!r}: must be one of {', '.join(_FT_MODES)}")
        tests = {}
        for sn in ("mag", "gps_pos", "gps_vel"):
            kw = {"enabled": bool(getattr(self, f"monitor_{sn}")), "stuck_pfa": float(self.stuck_pfa),
                  "calibration_s": _auto(self.nis_calibration_s),
                  "calibration_spread": bool(self.nis_calibration_spread),
                  "gross_factor": float(self.nis_gross_factor)}
            if sn == "mag":
                kw.update(lsb=_auto(self.lsb_mag_uT), noise_std=_auto(self.noise_std_mag_uT))
            for suffix, kind, _unit, _desc in _SENSOR_PARAMS:
                name = f"{suffix}_{sn}" if suffix != "readmit_s" else f"readmit_{sn}_s"
                v = getattr(self, name)
                kw[suffix] = int(v) if kind == "integer" else float(v)
            try:
                tests[sn] = SensorTestConfig(**kw)
            except ConfigError as exc:
                var = _SENSOR_FIELD_TO_VARIABLE.get(exc.field, "{}_" + sn).format(
                    sn if exc.field in _SENSOR_FIELD_TO_VARIABLE else exc.field)
                raise SlaveError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc
        enabled = {"auto": None, "on": True, "off": False}[self.fault_tolerance]
        try:
            return FaultToleranceConfig(enabled=enabled, gyro=bool(self.monitor_gyro),
                                        gyro_readmit_s=float(self.readmit_gyro_s), history_s=float(self.history_s),
                                        dr_q3=float(self.dr_q3), dr_q4=float(self.dr_q4),
                                        keep_last_attitude=bool(self.keep_last_attitude),
                                        handover_state=bool(self.handover_state),
                                        track_torque_gain=bool(self.track_torque_gain),
                                        gyro_onset_lookback=bool(self.gyro_onset_lookback), **tests)
        except ConfigError as exc:
            var = {"gyro_readmit_s": "readmit_gyro_s"}.get(exc.field, exc.field)
            raise SlaveError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc

    def on_initialize(self) -> None:
        self._logged = set()
        self.core = self._build()
        # from here on the host's writes are inputs: the base class's setters, without the
        # look-up of set_* above in every step (instance attributes win over the class's)
        for name in ("set_real", "set_integer", "set_boolean", "set_string"):
            self.__dict__[name] = getattr(ProjectSlave, name).__get__(self)
        self._aug_names = self.core.layout.state_names({b: v[0] for b, v in _AUG_OUT.items()})
        self._t_origin_s = None
        self._publish()

    def _publish(self) -> None:
        core = self.core
        # the outputs are plain instance attributes: one dict update each, no setattr per name
        d = self.__dict__
        d.update(zip(_HAT_NAMES, core.x_hat.tolist()))
        d.update(zip(_SIGMA_NAMES, core.sigma.tolist()))
        self.fault_flag = bool(core.fault_flag)
        st = core.statistic
        self.detector_statistic = st if math.isfinite(st) else 0.0
        self.active_mode = int(core.active_mode)
        det = core.detector
        if det.config.mode == "paper":
            self.detector_threshold_upper, self.detector_threshold_lower = float(det.config.mu), 0.0
        else:
            self.detector_threshold_upper = float(det.upper_mean)
            self.detector_threshold_lower = float(det.lower_mean) if math.isfinite(det.lower_mean) else 0.0
        dt = core.detection_time_s
        self.detection_time_s = -1.0 if dt is None else dt + (self._t_origin_s or 0.0)
        dk = core.detection_known_s
        self.detection_known_s = -1.0 if dk is None else dk + (self._t_origin_s or 0.0)
        d.update(zip(_FT_OUT_NAMES, core.sensor_outputs()))
        self.active_sensors = core.active_sensors
        self.handover_reason = int(core.handover_reason)
        if self._aug_names:          # the augmented states, in state order after the 12
            d.update(zip(self._aug_names, core.active.x.tolist()[12:]))

    # ------------------------------------------------------------------ step
    def on_step(self, t_s: float, h_s: float) -> bool:
        ts = float(self.step_size_s)
        ratio = h_s / ts
        if not ratio <= MAX_PREDICTIONS_PER_STEP + 0.5:
            self.log_discard(f"t = {t_s:.6g} s: communication step h = {h_s!r} s is {ratio:.6g} filter periods "
                             f"of step_size_s = {ts!r} s; at most {MAX_PREDICTIONS_PER_STEP} allowed")
            return False
        n = round(ratio)
        if n < 1 or abs(n * ts - h_s) > 1e-9 * max(h_s, ts):
            self.log_discard(f"t = {t_s:.6g} s: communication step h = {h_s!r} s is not an integer "
                             f"multiple of step_size_s = {ts!r} s")
            return False
        if self._t_origin_s is None:
            self._t_origin_s = float(t_s)
        core = self.core
        try:
            core.step((self.mag_x, self.mag_y, self.mag_z), (self.gyro_x, self.gyro_y, self.gyro_z),
                      (self.gps_x, self.gps_y, self.gps_z), (self.gps_vx, self.gps_vy, self.gps_vz),
                      bool(self.gps_new), (self.u1, self.u2, self.u3, self.u4), ts, n_predict=n)
        except ValueError as exc:
            self.log_discard(f"t = {t_s:.6g} s: {exc}")
            return False
        for name in core.skipped_names:
            if name not in self._logged:
                self._logged.add(name)
                self.log_warning(f"t = {t_s:.6g} s: non-finite {name} reading skipped (this and any later "
                                 f"non-finite {name} readings are not used; logged once)")
        if not core.finite:
            self.log_discard(f"t = {t_s + h_s:.6g} s: the active filter's estimate became non-finite")
            return False
        self._publish()
        return True

    # ------------------------------------------------------------------ state
    def _set_fmu_state(self, state: dict) -> None:
        # a state saved by a version without the preset parameter (0.1.0, main 0070013) flew the
        # start values: it is restored as preset = paper, not as today's auto (= robust)
        if "preset" not in state.get("variables", {"preset": None}):
            state = {**state, "variables": {**state["variables"], "preset": "paper"}}
        self._restoring = True
        try:
            super()._set_fmu_state(state)
        finally:
            self._restoring = False

    def get_internal_state(self) -> dict:
        return {"core": self.core.get_state(), "logged": sorted(self._logged),
                "t_origin_s": self._t_origin_s}

    def set_internal_state(self, state: dict) -> None:
        # all or nothing: the slave's own fields are read first, and the core's set_state leaves
        # the core as it was when it fails
        try:
            logged = {str(v) for v in state["logged"]}
            t_origin_s = state["t_origin_s"]
            t_origin_s = None if t_origin_s is None else float(t_origin_s)
            self.core.set_state(state["core"])
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise SlaveError(f"FMU state: {type(exc).__name__}: {exc}; the estimator keeps its state") from exc
        self._logged = logged
        self._t_origin_s = t_origin_s
        self._publish()

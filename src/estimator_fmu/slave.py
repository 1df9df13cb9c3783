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
from plant_fmu.params import STATE_DESCRIPTIONS, STATE_NAMES, STATE_UNITS, TABLE4
from estimator_fmu.config import MONITORED_SENSORS
from estimator_fmu.ftcekf import HANDOVER_REASONS, SENSOR_BITS, FTCEKF as FTCEKFCore
from estimator_fmu.build import BuildError, build_core
from estimator_fmu.monitor import FAULT_TESTS
from estimator_fmu.options import OPTIONS, PRESET_NAMES, SENSOR_WORDS, START_VALUES
from estimator_fmu.presets import preset_values
from estimator_fmu.states import BLOCKS

#: upper bound on h / step_size_s (filter predictions in one doStep): a bound on the work per call
MAX_PREDICTIONS_PER_STEP = 10_000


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
_SENSOR_WORDS = SENSOR_WORDS
_FT_OUT = {sn: (f"fault_{sn}", f"fault_stat_{sn}", f"fault_test_{sn}") for sn in MONITORED_SENSORS}
_FT_OUT_NAMES = tuple(n for names in _FT_OUT.values() for n in names)   # the order of core.sensor_outputs()
_TEST_TABLE = ", ".join(f"{i} = {n}" for i, n in enumerate(FAULT_TESTS))
_HANDOVER_TABLE = ", ".join(f"{i} = {n}" for i, n in enumerate(HANDOVER_REASONS))
_BITS_TABLE = ", ".join(f"{b} = {s}" for s, b in SENSOR_BITS.items())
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
        try:
            return build_core({n: getattr(self, n) for n in START_VALUES})
        except BuildError as exc:
            raise SlaveError(str(exc)) from exc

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

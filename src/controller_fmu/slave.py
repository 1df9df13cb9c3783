"""SMC FMU: thin FMI adapter over :class:`controller_fmu.smc.SMCController`.

Timing: ``on_initialize`` computes U(t0) from the inputs present at
initialization; ``do_step(t, h)`` computes U(t + h) from the inputs present at the
call (the master sets them to the feedback at t + h, e.g. the plant's outputs
after its own step), and U is held by the plant over [t + h, t + 2h).  The time
given to the core is t0 + n * step_size_s from the slave's integer counter n;
doStep must use h = step_size_s (the command filter is discretised for it).
"""
from __future__ import annotations

import math
import sys
from dataclasses import fields
from operator import attrgetter

from fmi_support.slave_base import UNIT_BASES, ProjectSlave, SlaveError
from plant_fmu.slave import check_declared, variable_message
from plant_fmu.params import (PARAM_DESCRIPTIONS, PARAM_UNITS, STATE_DESCRIPTIONS, STATE_NAMES,
                              STATE_UNITS, QuadrotorParams, TABLE4)

from controller_fmu.gains import GAIN_UNITS, LOOPS, SMCGains, TABLE2
from controller_fmu.reference import TABLE3_HELIX, TRAJECTORY_CHOICES, make_reference
from controller_fmu.smc import HoldReason, SMCConfig, SMCController

_DEFAULT_CONFIG = SMCConfig()
#: the state feedback inputs, in STATE_NAMES order, in one call
_GET_STATE = attrgetter(*STATE_NAMES)


def _unit(u: str):
    """``u`` if the base class knows it (UNIT_BASES lacks "rad/s2" at the time of writing:
    the unit is then carried by the description only)."""
    return u if u in UNIT_BASES else None

#: FMU variable of each core configuration field whose name differs
_FIELD_TO_VARIABLE = {
    "SMCConfig.dt_s": "step_size_s", "SMCConfig.filter_omega_rad_s": "filter_omega",
    "SMCConfig.max_tilt_rad": "max_tilt", "SMCConfig.motor_lag_s": "motor_lag",
    "HelixReference.radius_m": "helix_radius", "HelixReference.omega_rad_s": "helix_omega",
    "HelixReference.climb_m_s": "helix_climb_rate", "HelixReference.phase_rad": "helix_phase",
    "HelixReference.psi_rad": "psi_d_rad",
    "HelixReference.center_m[0]": "helix_center_x", "HelixReference.center_m[1]": "helix_center_y",
    "HelixReference.center_m[2]": "helix_center_z",
    "HoverReference.position_m[0]": "hover_x", "HoverReference.position_m[1]": "hover_y",
    "HoverReference.position_m[2]": "hover_z",
}


def _message(exc: Exception) -> str:
    """A core validation message in terms of this FMU's variable names."""
    msg = str(exc)
    for field, var in _FIELD_TO_VARIABLE.items():
        msg = msg.replace(field, var)
    for prefix in ("SMCGains.", "SMCConfig.", "QuadrotorParams.", "HelixReference.", "HoverReference."):
        msg = msg.replace(prefix, "")
    return variable_message(msg)


_LOOP_DESC = {"phi": "roll", "theta": "pitch", "psi": "yaw", "x": "x position",
              "y": "y position", "z": "altitude"}


class SMC(ProjectSlave):
    """Sliding-mode position/attitude controller, eqs. (5)-(23), Table 2 gains."""

    description = ("Sliding-mode controller of Nasri et al., eqs. (5)-(23) with the corrected laws "
                   "(PAPER-NOTES), Table 2 gains, sat boundary layer (eq. 23), Table 3 helix or hover "
                   "reference; phi_d/theta_d from eq. (6) through an exactly discretised critically "
                   "damped command filter. Holds the last command on a non-finite feedback.")

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # feedback (true state now, the estimator's output later)
        for name, unit, desc in zip(STATE_NAMES, STATE_UNITS, STATE_DESCRIPTIONS):
            self.real(name, "input", unit=unit, description="feedback: " + desc)
        # commands
        mg = TABLE4.m * TABLE4.g
        self.real("u1", "output", unit="N", description="total thrust", start=mg)
        self.real("u2", "output", unit="N", description="roll differential thrust (roll torque = d*u2)")
        self.real("u3", "output", unit="N", description="pitch differential thrust (pitch torque = d*u3)")
        self.real("u4", "output", unit="N.m", description="yaw torque")
        # reference, for plotting
        self.real("x_d", "output", unit="m", description="reference x, earth frame")
        self.real("y_d", "output", unit="m", description="reference y, earth frame")
        self.real("z_d", "output", unit="m", description="reference z (up), earth frame")
        self.real("phi_d", "output", unit="rad", description="desired roll from eq. (6), before the command filter")
        self.real("theta_d", "output", unit="rad", description="desired pitch from eq. (6), before the command filter")
        self.real("psi_d", "output", unit="rad", description="desired yaw (reference)")
        self.boolean("hold_flag", "output",
                     description="true if the last command was held because the feedback (or the "
                                 "computed command) was non-finite")
        # gains (Table 2) and boundary layers (eq. 23)
        for n in LOOPS:
            for g, what in (("lambda", "sliding-surface slope lambda (Table 2)"),
                            ("k", "reaching gain k (Table 2)"),
                            ("sigma", "boundary-layer thickness sigma (eq. 23)")):
                name = f"{g}_{n}"
                self.real(name, "parameter", unit=_unit(GAIN_UNITS[name]), min=0.0,
                          start=getattr(TABLE2, name),
                          description=f"{_LOOP_DESC[n]} {what} [{GAIN_UNITS[name]}], > 0")
        self.string("switching", "parameter", start="sat",
                     description="switching function, one of: sat (eq. 23), sign (eq. 9)")
        # reference
        self.string("trajectory", "parameter", start="helix",
                    description="reference, one of: helix (Table 3 by default), hover")
        self.real("helix_radius", "parameter", unit="m", min=0.0, start=TABLE3_HELIX.radius_m,
                  description="helix radius R: x_d = cx + R sin(w t + p), y_d = cy + R cos(w t + p)")
        self.real("helix_omega", "parameter", unit="rad/s", start=TABLE3_HELIX.omega_rad_s,
                  description="helix angular frequency w (Table 3: 0.3 pi)")
        self.real("helix_climb_rate", "parameter", unit="m/s", start=TABLE3_HELIX.climb_m_s,
                  description="helix climb rate: z_d = cz + v t")
        self.real("helix_phase", "parameter", unit="rad", start=TABLE3_HELIX.phase_rad,
                  description="helix phase p")
        for ax in ("x", "y", "z"):
            self.real(f"helix_center_{ax}", "parameter", unit="m", start=0.0,
                      description=f"helix centre {ax} (c{ax})")
        for ax, v in zip(("x", "y", "z"), (0.0, 0.0, 1.0)):
            self.real(f"hover_{ax}", "parameter", unit="m", start=v,
                      description=f"hover point {ax} (trajectory = hover)")
        self.real("psi_d_rad", "parameter", unit="rad", start=TABLE3_HELIX.psi_rad,
                  description="desired yaw for t >= 0 (Table 3: 0.1 u_d(t))")
        # controller settings
        self.real("filter_omega", "parameter", unit="rad/s", min=0.0, start=_DEFAULT_CONFIG.filter_omega_rad_s,
                  description="natural frequency of the critically damped phi_d/theta_d command filter")
        self.real("max_tilt", "parameter", unit="rad", min=0.0, max=0.5 * math.pi,
                  start=_DEFAULT_CONFIG.max_tilt_rad, description="limit of the desired tilt, in (0, pi/2)")
        self.real("u1_min_factor", "parameter", unit="1", min=0.0, start=_DEFAULT_CONFIG.u1_min_factor,
                  description="u1 clipped to >= u1_min_factor * m * g")
        self.real("u1_max_factor", "parameter", unit="1", min=0.0, start=_DEFAULT_CONFIG.u1_max_factor,
                  description="u1 clipped to <= u1_max_factor * m * g")
        self.real("motor_lag", "parameter", unit="s", min=0.0, start=_DEFAULT_CONFIG.motor_lag_s,
                  description="the motors' first-order lag time constant as the controller knows it: "
                              "0 = the paper's law; > 0 = U is the command that brings the lagged "
                              "motors to the law's input by the end of each step")
        self.real("step_size_s", "parameter", unit="s", min=0.0, start=_DEFAULT_CONFIG.dt_s,
                  description="fixed controller step; doStep must use this communication step")
        # model parameters used by the control law (Table 4 defaults; change for mismatch studies)
        for f in fields(QuadrotorParams):
            self.real(f.name, "parameter", unit=PARAM_UNITS[f.name], min=0.0,
                      start=getattr(TABLE4, f.name),
                      description=PARAM_DESCRIPTIONS[f.name] + " (control-law model)")
        self.core: SMCController | None = None
        self._was_held = False
        self._t0 = 0.0        # s, start time
        self._n = 0           # integer step counter: U is computed at t0 + n * step_size_s

    # ------------------------------------------------------------------ build
    def _build(self) -> SMCController:
        try:
            gains = SMCGains(**{f.name: (str(self.switching) if f.name == "switching"
                                         else float(getattr(self, f.name)))
                                for f in fields(SMCGains)})
        except ValueError as exc:
            raise SlaveError(_message(exc)) from exc
        if self.trajectory not in TRAJECTORY_CHOICES:
            raise SlaveError(f"trajectory = {self.trajectory!r}: must be one of {TRAJECTORY_CHOICES}")
        try:
            ref = make_reference(
                str(self.trajectory), radius_m=float(self.helix_radius), omega_rad_s=float(self.helix_omega),
                climb_m_s=float(self.helix_climb_rate), psi_rad=float(self.psi_d_rad),
                phase_rad=float(self.helix_phase),
                center_m=(float(self.helix_center_x), float(self.helix_center_y), float(self.helix_center_z)),
                hover_position_m=(float(self.hover_x), float(self.hover_y), float(self.hover_z)))
        except ValueError as exc:
            raise SlaveError(_message(exc)) from exc
        try:
            params = QuadrotorParams(**{f.name: float(getattr(self, f.name)) for f in fields(QuadrotorParams)})
        except ValueError as exc:
            raise SlaveError(_message(exc)) from exc
        try:
            cfg = SMCConfig(dt_s=float(self.step_size_s), filter_omega_rad_s=float(self.filter_omega),
                            max_tilt_rad=float(self.max_tilt), min_cos_tilt=_DEFAULT_CONFIG.min_cos_tilt,
                            u1_min_factor=float(self.u1_min_factor), u1_max_factor=float(self.u1_max_factor),
                            motor_lag_s=float(self.motor_lag))
        except ValueError as exc:
            raise SlaveError(_message(exc)) from exc
        # the thrust bounds u1_min/max_factor * m * g divide the law: normal positive numbers
        mg = params.m * params.g
        lo, hi = cfg.u1_min_factor * mg, cfg.u1_max_factor * mg
        if not (lo >= sys.float_info.min and math.isfinite(hi)):
            raise SlaveError(f"u1_min_factor * m * g = {lo!r} N, u1_max_factor * m * g = {hi!r} N "
                             f"(m = {params.m!r} kg, g = {params.g!r} m/s2): the thrust bounds must be "
                             f"finite and > 0")
        check_declared(self)
        return SMCController(gains, params, ref, cfg)

    def _feedback(self) -> list:
        return list(map(float, _GET_STATE(self)))

    def _compute(self, t_s: float) -> None:
        u, reason = self.core.step_tuple(self._feedback(), t_s)
        held = reason is not HoldReason.NONE
        if held and not self._was_held:
            self.log_warning(f"t = {t_s:.6g} s: {reason.value} ({self.core.last_detail}); "
                             f"holding the last command")
        self._was_held = held
        self._publish()

    def _publish(self) -> None:
        c = self.core
        self.u1, self.u2, self.u3, self.u4 = c.last_u
        self.x_d, self.y_d, self.z_d = c.pos_d_m
        self.phi_d, self.theta_d, self.psi_d = c.phi_d_rad, c.theta_d_rad, c.psi_d_rad
        self.hold_flag = c.last_reason is not HoldReason.NONE

    # ------------------------------------------------------------------ hooks
    def on_initialize(self) -> None:
        self.core = self._build()
        self._was_held = False
        self._t0 = float(self._t0_s)
        self._n = 0
        self._compute(self._t0)

    def on_step(self, t_s: float, h_s: float) -> bool:
        dt = self.core.config.dt_s
        if abs(h_s - dt) > 1e-9 * dt:
            raise SlaveError(f"communicationStepSize = {h_s!r} s: the controller is discretised at "
                             f"step_size_s = {dt!r} s; use that step")
        t_next = self._t0 + (self._n + 1) * dt        # from the integer counter, not t += h
        if abs(t_s + h_s - t_next) > 1e-6 * dt + 1e-12 * abs(t_next):
            raise SlaveError(f"doStep ends at {t_s + h_s!r} s, the controller expected {t_next!r} s "
                             f"(t0 + n*step_size_s with n = {self._n + 1})")
        try:
            self._compute(t_next)
        except ValueError as exc:
            raise SlaveError(str(exc)) from exc
        self._n += 1
        return True

    def get_internal_state(self) -> dict:
        return {"core": self.core.get_state(), "was_held": self._was_held, "t0_s": self._t0,
                "n": self._n}

    def set_internal_state(self, state: dict) -> None:
        self.core.set_state(state["core"])
        self._was_held = bool(state["was_held"])
        self._t0 = float(state["t0_s"])
        self._n = int(state["n"])
        self._publish()

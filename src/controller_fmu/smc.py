"""Sliding-mode controller core, eqs. (5)-(23) of Nasri et al. with the corrected
readings of PAPER-NOTES.md.

No FMI here: the SMC FMU (controller_fmu.slave) copies its inputs into
:meth:`SMCController.step_tuple` and its result into its outputs.

Every loop uses the surface s = e_dot + lambda e, e = Y_d - Y (eqs. (7), (11)) and
the law obtained from s_dot = -k sw(s) (eqs. (8), (13)) on the model (1)-(2):

    u = (1/b) [ k sw(s) - (drift terms) + Yd_ddot + lambda (Yd_dot - Y_dot) ]

(the paper's (15) and (16) misplace the bracket and (15) has the wrong sign on the
gyroscopic term; both corrected here).  ``sw`` is sat(s/sigma) (eq. (23)) or
sign(s) (eq. (9)).

Order of one step (fixed step dt_s, zero-order hold of the output):
 1. altitude law u1, eq. (17), with the *actual* phi, theta;
 2. position laws u_vx, u_vy, eqs. (18)-(19), divided by that u1;
 3. nonholonomic constraints, eq. (6) -> phi_d, theta_d (with psi_d, as printed, not the
    measured psi: the two agree once the yaw loop has converged);
 4. command filter -> (phi_c, phi_c_dot, phi_c_ddot), (theta_c, ...);
 5. attitude laws u2, u3, u4, eqs. (14)-(16), tracking the filtered command and
    psi_d of the reference, Omega_bar from the previous command.

Guards (all stated, all parameters of :class:`SMCConfig`):
 * cos(phi) cos(theta) in (17) is taken as max(cos(phi) cos(theta), min_cos_tilt)
   (default 0.1: |tilt| up to 84 deg before the guard acts);
 * u1 is clipped to [u1_min_factor m g, u1_max_factor m g] (default 0.05 .. 4 m g), so
   u1 > 0 and m/u1 in (18)-(19) is always defined;
 * the desired tilt is limited to max_tilt_rad (default 0.5 rad): the horizontal
   virtual control (u_vx, u_vy), which is sin(tilt) times the horizontal thrust
   direction, is scaled (direction kept) to norm <= sin(max_tilt_rad); the arcsin
   arguments of (6) are then inside [-1, 1] and are clipped there anyway;
 * a non-finite state estimate, or a non-finite computed command, holds the last
   valid command and reports the reason (:class:`HoldReason`).

Motor lag (``SMCConfig.motor_lag_s`` = tau > 0, off by default; docs/airframe.md): the law
above assumes its input acts at once, but motors with a first-order lag (the plant's
``tau_motor_s``) deliver u_a(t) = u_cmd + (u_a0 - u_cmd) exp(-t / tau) under a held command.
The controller keeps the same lag model (plant_fmu.airframe.lagged_input, one implementation)
and sends the command that brings the applied input to the law's u by the end of the step,

    u_cmd = (u - a u_a0) / (1 - a),   a = exp(-dt_s / tau)

(gain 1 / (1 - a) = 2.5 on a change at tau = 20 ms, dt_s = 10 ms; the thrust command is kept
within the u1 bounds).  Omega_bar is then taken at the applied input.  Without it the Table 2
roll loop (lambda_phi = 89 1/s) sits at the motors' bandwidth and falls into a limit cycle.

Command filter (desired roll / pitch derivatives, PAPER-NOTES "compute them
consistently, not by raw differencing"): phi_d and theta_d from (6) drive the
critically damped second-order filter

    phi_c_ddot = omega_n^2 (phi_d - phi_c) - 2 omega_n phi_c_dot,

whose states give (phi_c, phi_c_dot) and whose right-hand side gives phi_c_ddot at
the start of the step (direct feed-through of the new phi_d: no extra delay).  The
filter is discretised exactly for the zero-order-held input: x[n+1] = Ad x[n] +
Bd phi_d[n] with Ad = expm(A dt_s), Bd = (I - Ad) [1, 0]^T, computed once at
construction from the closed form of the critically damped 2x2 exponential
(:func:`critically_damped_zoh`).  The filter states start at the measured attitude
and attitude rate of the first valid estimate.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np

from plant_fmu.airframe import lagged_input
from plant_fmu.dynamics import QuadrotorModel, wrap_angle
from plant_fmu.params import QuadrotorParams, STATE_NAMES, TABLE4

from controller_fmu.gains import SMCGains, TABLE2
from controller_fmu.reference import Reference, TABLE3_HELIX

HALF_PI = 0.5 * math.pi


class HoldReason(str, Enum):
    """Why the last valid command was held instead of a new one computed."""

    NONE = ""
    NON_FINITE_ESTIMATE = "non-finite state estimate"
    NON_FINITE_COMMAND = "computed command non-finite"


@dataclass(frozen=True)
class SMCConfig:
    """Fixed-step and guard settings of the controller (see the module doc)."""

    dt_s: float = 0.01                 # s, fixed controller step (= co-simulation step)
    # rad/s, natural frequency of the phi_d/theta_d command filter.  25 rather
    # than a faster 50: the filter's second derivative feeds the attitude laws,
    # and it amplifies (by omega^2) the jitter that GPS-velocity noise puts on
    # phi_d/theta_d through the position loop when the controller flies on the
    # estimate.  On the true state 25 rad/s still tracks the Table 3 helix to
    # 7.7 mm RMS (50 rad/s: 3.5 mm); on the estimate the roll-rate jitter drops
    # from 0.59 to 0.45 rad/s RMS (measured, paper noise profile).
    filter_omega_rad_s: float = 25.0
    max_tilt_rad: float = 0.5          # rad, limit of the desired tilt (angle thrust-vertical)
    min_cos_tilt: float = 0.1          # 1, lower guard on cos(phi) cos(theta) in eq. (17)
    u1_min_factor: float = 0.05        # 1, u1 >= u1_min_factor * m g
    u1_max_factor: float = 4.0         # 1, u1 <= u1_max_factor * m g
    # s, time constant of the motors' first-order lag as the controller knows it (0: no lag
    # compensation, the paper's law).  > 0: the law's u is what the motors should deliver by the
    # end of the step, and the command sent is the one that gets them there (module doc).
    motor_lag_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dt_s", "filter_omega_rad_s", "u1_min_factor", "u1_max_factor"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SMCConfig.{name} must be a finite number > 0, got {v!r}")
        v = self.motor_lag_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"SMCConfig.motor_lag_s must be a finite number >= 0 s, got {v!r}")
        if not (isinstance(self.max_tilt_rad, (int, float)) and 0.0 < self.max_tilt_rad < HALF_PI):
            raise ValueError(f"SMCConfig.max_tilt_rad must be in (0, pi/2) rad, got {self.max_tilt_rad!r}")
        if not (isinstance(self.min_cos_tilt, (int, float)) and 0.0 < self.min_cos_tilt <= 1.0):
            raise ValueError(f"SMCConfig.min_cos_tilt must be in (0, 1], got {self.min_cos_tilt!r}")
        if not self.u1_min_factor < self.u1_max_factor:
            raise ValueError(
                f"SMCConfig.u1_min_factor ({self.u1_min_factor}) must be < u1_max_factor ({self.u1_max_factor})")


def critically_damped_zoh(omega_n_rad_s: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """Exact ZOH discretisation of x_ddot = w^2 (u - x) - 2 w x_dot over ``dt_s``.

    With A = [[0, 1], [-w^2, -2w]] (a double pole at -w),
    expm(A T) = exp(-w T) [[1 + w T, T], [-w^2 T, 1 - w T]] and, because (u, 0) is the
    equilibrium for a constant input u, Bd = (I - expm(A T)) [1, 0]^T.

    Returns
    -------
    (ad11, ad12, ad21, ad22, bd1, bd2) : tuple of 6 floats
        x[n+1] = Ad x[n] + Bd u[n] with x = (position, rate).
    """
    w, T = float(omega_n_rad_s), float(dt_s)
    e = math.exp(-w * T)
    ad11, ad12 = e * (1.0 + w * T), e * T
    ad21, ad22 = -e * w * w * T, e * (1.0 - w * T)
    return ad11, ad12, ad21, ad22, 1.0 - ad11, -ad21


class SMCController:
    """Sliding-mode position/attitude controller at a fixed step.

    Parameters
    ----------
    gains : SMCGains
        Table 2 gains, boundary layers, switching function.
    params : QuadrotorParams
        Model parameters used *by the control law* (a_i, b_i, m, g, and Kp, C_D for
        the rotor speeds behind Omega_bar); Table 4 by default, change them for
        mismatch studies.
    reference : Reference
        Desired trajectory (Table 3 helix by default).
    config : SMCConfig
        Step size, command filter, guards.

    Notes
    -----
    Call :meth:`step` (or :meth:`step_tuple`) once per ``config.dt_s`` with
    t_s = t0 + n dt_s; the result is held over [t_s, t_s + dt_s).
    """

    def __init__(self, gains: SMCGains = TABLE2, params: QuadrotorParams = TABLE4,
                 reference: Reference = TABLE3_HELIX, config: SMCConfig = SMCConfig()) -> None:
        if not isinstance(gains, SMCGains):
            raise ValueError(f"gains must be an SMCGains, got {type(gains).__name__}")
        if not isinstance(params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {type(params).__name__}")
        if not callable(getattr(reference, "evaluate", None)):
            raise ValueError("reference must provide evaluate(t_s)")
        self.gains = gains
        self.params = params
        self.reference = reference
        self.config = config
        self.model = QuadrotorModel(params)   # for omega_bar only (the plant's own mixer)
        self._c = params.coefficients()
        self._m = params.m
        self._g = params.g
        self._inv_b = (1.0 / params.b1, 1.0 / params.b2, 1.0 / params.b3)
        self._lam = gains.lambdas()
        self._k = gains.ks()
        self._inv_sigma = tuple(1.0 / s for s in gains.sigmas())
        self._use_sat = gains.switching == "sat"
        mg = params.m * params.g
        self._u1_min = config.u1_min_factor * mg
        self._u1_max = config.u1_max_factor * mg
        self._sin_tilt_max = math.sin(config.max_tilt_rad)
        self._min_cos = config.min_cos_tilt
        self._dt = config.dt_s
        self._t_tol = 1.0e-6 * config.dt_s
        w = config.filter_omega_rad_s
        self._w2, self._2w = w * w, 2.0 * w
        self._fd = critically_damped_zoh(w, config.dt_s)
        self._lag_s = float(config.motor_lag_s)
        # end-of-step weight of the motors' start value under a held command: exp(-dt / tau)
        self._lag_a = math.exp(-config.dt_s / self._lag_s) if self._lag_s > 0.0 else 0.0
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Back to the state before the first step (hover command held, filter not started)."""
        self.n_steps = 0                  # steps taken (valid or held)
        self.n_held = 0                   # steps whose command was held
        self.t_prev_s = 0.0               # time of the last step [s]
        self.filter_started = False
        # command filter states [rad, rad/s] and its last input [rad]
        self.phi_c, self.phi_c_dot, self.theta_c, self.theta_c_dot = 0.0, 0.0, 0.0, 0.0
        self.phi_d_in, self.theta_d_in = 0.0, 0.0
        # last valid command [N, N, N, N.m]; before the first step: hover thrust
        self.last_u: tuple[float, float, float, float] = (self._m * self._g, 0.0, 0.0, 0.0)
        self.last_reason: HoldReason = HoldReason.NONE
        self.last_detail: str = ""
        # diagnostics of the last step (not needed to continue)
        self.surfaces: tuple[float, ...] = (0.0,) * 6     # s_phi..s_z [rad/s x3, m/s x3]
        self.phi_d_rad = 0.0                              # eq. (6) output, before the filter
        self.theta_d_rad = 0.0
        self.psi_d_rad = 0.0
        self.pos_d_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.u_virtual: tuple[float, float] = (0.0, 0.0)  # (u_vx, u_vy) after the tilt limit [1]
        self.command: tuple[float, ...] = (0.0,) * 6     # (phi_c, phi_c_dot, phi_c_ddot, theta_c, ..)
        # with motor_lag_s > 0: the input the motors deliver now, by the controller's lag model
        # [N, N, N, N.m] (None before the first command: the motors start at it, as the plant's),
        # and the law's input, which the command makes them reach by the end of the step
        self.u_applied: tuple[float, float, float, float] | None = None
        self.u_law: tuple[float, float, float, float] = self.last_u

    _STATE_KEYS = ("n_steps", "n_held", "t_prev_s", "filter_started", "phi_c", "phi_c_dot",
                   "theta_c", "theta_c_dot", "phi_d_in", "theta_d_in", "last_u", "last_reason",
                   "last_detail", "surfaces", "phi_d_rad", "theta_d_rad", "psi_d_rad", "pos_d_m",
                   "u_virtual", "command")
    #: state keys added later: a state without them restores them as after reset()
    _OPTIONAL_KEYS = ("u_applied", "u_law")

    def get_state(self) -> dict:
        """Complete internal state as a JSON-serialisable dict (floats, ints, lists, str)."""
        d = {}
        for k in self._STATE_KEYS + self._OPTIONAL_KEYS:
            v = getattr(self, k)
            if isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, HoldReason):
                v = v.value
            d[k] = v
        return d

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (the continuation is then bit-identical)."""
        missing = [k for k in self._STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"controller state is missing {missing}")
        opt = {k: state.get(k) for k in self._OPTIONAL_KEYS}
        for k, v in opt.items():
            if v is not None and len(v) != 4:
                raise ValueError(f"controller state {k} must have 4 elements, got {len(v)}")
        for k in self._STATE_KEYS:
            v = state[k]
            if k in ("n_steps", "n_held"):
                v = int(v)
            elif k == "filter_started":
                v = bool(v)
            elif k == "last_reason":
                v = HoldReason(v)
            elif k == "last_detail":
                v = str(v)
            elif isinstance(v, (list, tuple)):
                v = tuple(float(e) for e in v)
            else:
                v = float(v)
            setattr(self, k, v)
        if len(self.last_u) != 4:
            raise ValueError(f"controller state last_u must have 4 elements, got {len(self.last_u)}")
        ua, ul = opt["u_applied"], opt["u_law"]
        self.u_applied = None if ua is None else tuple(float(e) for e in ua)
        self.u_law = self.last_u if ul is None else tuple(float(e) for e in ul)

    # ------------------------------------------------------------------ step
    def step(self, x: np.ndarray, t_s: float) -> tuple[np.ndarray, HoldReason]:
        """One controller step.

        Parameters
        ----------
        x : array_like, shape (12,)
            State estimate [phi, theta, psi, phi_dot, theta_dot, psi_dot, x, y, z,
            x_dot, y_dot, z_dot] (rad, rad/s, m, m/s).
        t_s : float
            Time [s], t0 + n dt_s.

        Returns
        -------
        u : ndarray, shape (4,)
            [u1 N, u2 N, u3 N, u4 N.m], to hold over [t_s, t_s + dt_s).
        reason : HoldReason
            ``HoldReason.NONE`` if a new command was computed, else why the last
            valid command was held.
        """
        s = x.tolist() if isinstance(x, np.ndarray) else list(x)
        u, reason = self.step_tuple(s, t_s)
        return np.array(u), reason

    def step_tuple(self, s, t_s: float) -> tuple[tuple[float, float, float, float], HoldReason]:
        """:meth:`step` on a sequence of 12 Python floats, returning a 4-tuple (hot path)."""
        if len(s) != 12:
            raise ValueError(f"state estimate must have 12 elements, got {len(s)}")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self.n_steps > 0 and abs(t_s - self.t_prev_s - self._dt) > self._t_tol:
            raise ValueError(
                f"t_s = {t_s!r}: the controller runs at the fixed step dt_s = {self._dt} s, "
                f"expected {self.t_prev_s + self._dt!r}")
        self.n_steps += 1
        self.t_prev_s = t_s

        if not math.isfinite(sum(s)):   # NaN and +-inf propagate through the sum
            bad = [STATE_NAMES[i] for i, v in enumerate(s) if not math.isfinite(v)]
            return self._hold(HoldReason.NON_FINITE_ESTIMATE, f"non-finite: {', '.join(bad) or 'sum overflow'}")

        a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, _b1, _b2, _b3 = self._c
        l_phi, l_theta, l_psi, l_x, l_y, l_z = self._lam
        k_phi, k_theta, k_psi, k_x, k_y, k_z = self._k
        is_phi, is_theta, is_psi, is_x, is_y, is_z = self._inv_sigma
        m, g = self._m, self._g
        phi, theta, psi, p, q, r, x, y, z, vx, vy, vz = s
        (xd, yd, zd), (vxd, vyd, vzd), (axd, ayd, azd), psi_d, psi_d_dot, psi_d_ddot = \
            self.reference.evaluate(t_s)
        sat = self._use_sat

        # ---- altitude, eq. (7): s_z = (z_d_dot - z_dot) + lambda_z (z_d - z)
        ezd = vzd - vz
        s_z = ezd + l_z * (zd - z)
        if sat:
            w = s_z * is_z
            sw_z = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)   # eq. (23)
        else:
            sw_z = 1.0 if s_z > 0.0 else (-1.0 if s_z < 0.0 else 0.0)   # eq. (9)
        cc = math.cos(phi) * math.cos(theta)
        if cc < self._min_cos:
            cc = self._min_cos
        # eq. (17): u1 = m/(c phi c theta) (k_z sw(s_z) - a11 z_dot + z_d_ddot + lambda_z (z_d_dot - z_dot) + g)
        u1 = m / cc * (k_z * sw_z - a11 * vz + azd + l_z * ezd + g)
        if u1 < self._u1_min:
            u1 = self._u1_min
        elif u1 > self._u1_max:
            u1 = self._u1_max

        # ---- position, eqs. (18)-(19)
        exd = vxd - vx
        s_x = exd + l_x * (xd - x)
        eyd = vyd - vy
        s_y = eyd + l_y * (yd - y)
        if sat:
            w = s_x * is_x
            sw_x = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)
            w = s_y * is_y
            sw_y = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)
        else:
            sw_x = 1.0 if s_x > 0.0 else (-1.0 if s_x < 0.0 else 0.0)
            sw_y = 1.0 if s_y > 0.0 else (-1.0 if s_y < 0.0 else 0.0)
        m_u1 = m / u1   # u1 >= u1_min > 0 (guard above)
        # eq. (18): u_vx = m/u1 (k_x sw(s_x) - a9 x_dot + x_d_ddot + lambda_x (x_d_dot - x_dot))
        u_vx = m_u1 * (k_x * sw_x - a9 * vx + axd + l_x * exd)
        # eq. (19): u_vy = m/u1 (k_y sw(s_y) - a10 y_dot + y_d_ddot + lambda_y (y_d_dot - y_dot))
        u_vy = m_u1 * (k_y * sw_y - a10 * vy + ayd + l_y * eyd)
        # desired-tilt limit: |(u_vx, u_vy)| = sin(tilt) <= sin(max_tilt)
        h2 = u_vx * u_vx + u_vy * u_vy
        hmax = self._sin_tilt_max
        if h2 > hmax * hmax:
            sc = hmax / math.sqrt(h2)
            u_vx *= sc
            u_vy *= sc

        # ---- nonholonomic constraints, eq. (6)
        cpd, spd = math.cos(psi_d), math.sin(psi_d)
        arg = u_vx * spd - u_vy * cpd
        arg = 1.0 if arg > 1.0 else (-1.0 if arg < -1.0 else arg)
        phi_d = math.asin(arg)                              # eq. (6), phi_d
        arg = (u_vx * cpd + u_vy * spd) / math.cos(phi_d)
        arg = 1.0 if arg > 1.0 else (-1.0 if arg < -1.0 else arg)
        theta_d = math.asin(arg)                            # eq. (6), theta_d

        # ---- command filter outputs at t_s (states start at the measured attitude)
        if not self.filter_started:
            self.phi_c, self.phi_c_dot, self.theta_c, self.theta_c_dot = phi, p, theta, q
            self.filter_started = True
        w2, tw = self._w2, self._2w
        phc, phcd = self.phi_c, self.phi_c_dot
        thc, thcd = self.theta_c, self.theta_c_dot
        phcdd = w2 * (phi_d - phc) - tw * phcd
        thcdd = w2 * (theta_d - thc) - tw * thcd

        # ---- attitude, Omega_bar from the previous command
        # (with the lag model, the rotors turn at the applied input's speeds, not the command's)
        ua = self.u_applied
        ob = self.model.omega_bar(*(self.last_u if ua is None else ua))
        ib1, ib2, ib3 = self._inv_b
        # roll, eq. (11): s_phi = (phi_c_dot - phi_dot) + lambda_phi (phi_c - phi)
        ed = phcd - p
        s_phi = ed + l_phi * (phc - phi)
        if sat:
            w = s_phi * is_phi
            sw = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)
        else:
            sw = 1.0 if s_phi > 0.0 else (-1.0 if s_phi < 0.0 else 0.0)
        # eq. (14): u2 = (1/b1)(k sw - a1 theta_dot psi_dot - a2 phi_dot^2 - a3 Ob theta_dot
        #                      + phi_c_ddot + lambda (phi_c_dot - phi_dot))
        u2 = ib1 * (k_phi * sw - a1 * q * r - a2 * p * p - a3 * ob * q + phcdd + l_phi * ed)
        # pitch
        ed = thcd - q
        s_theta = ed + l_theta * (thc - theta)
        if sat:
            w = s_theta * is_theta
            sw = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)
        else:
            sw = 1.0 if s_theta > 0.0 else (-1.0 if s_theta < 0.0 else 0.0)
        # eq. (15) corrected (bracket, and -a6 Ob phi_dot):
        # u3 = (1/b2)(k sw - a4 phi_dot psi_dot - a5 theta_dot^2 - a6 Ob phi_dot
        #             + theta_c_ddot + lambda (theta_c_dot - theta_dot))
        u3 = ib2 * (k_theta * sw - a4 * p * r - a5 * q * q - a6 * ob * p + thcdd + l_theta * ed)
        # yaw, error wrapped to [-pi, pi)
        ed = psi_d_dot - r
        s_psi = ed + l_psi * wrap_angle(psi_d - psi)
        if sat:
            w = s_psi * is_psi
            sw = 1.0 if w > 1.0 else (-1.0 if w < -1.0 else w)
        else:
            sw = 1.0 if s_psi > 0.0 else (-1.0 if s_psi < 0.0 else 0.0)
        # eq. (16) corrected (bracket): u4 = (1/b3)(k sw - a7 phi_dot theta_dot - a8 psi_dot^2
        #                                          + psi_d_ddot + lambda (psi_d_dot - psi_dot))
        u4 = ib3 * (k_psi * sw - a7 * p * q - a8 * r * r + psi_d_ddot + l_psi * ed)

        if not math.isfinite(u1 + u2 + u3 + u4):
            return self._hold(HoldReason.NON_FINITE_COMMAND, f"u = {(u1, u2, u3, u4)}")

        # ---- propagate the command filter over [t_s, t_s + dt_s) (exact ZOH)
        f11, f12, f21, f22, g1, g2 = self._fd
        self.phi_c, self.phi_c_dot = f11 * phc + f12 * phcd + g1 * phi_d, f21 * phc + f22 * phcd + g2 * phi_d
        self.theta_c, self.theta_c_dot = (f11 * thc + f12 * thcd + g1 * theta_d,
                                          f21 * thc + f22 * thcd + g2 * theta_d)
        self.phi_d_in, self.theta_d_in = phi_d, theta_d

        u = (u1, u2, u3, u4)
        self.u_law = u
        if self._lag_s > 0.0:
            u = self._through_lag(u)
        self.last_u = u
        self.last_reason = HoldReason.NONE
        self.last_detail = ""
        self.surfaces = (s_phi, s_theta, s_psi, s_x, s_y, s_z)
        self.phi_d_rad, self.theta_d_rad, self.psi_d_rad = phi_d, theta_d, psi_d
        self.pos_d_m = (xd, yd, zd)
        self.u_virtual = (u_vx, u_vy)
        self.command = (phc, phcd, phcdd, thc, thcd, thcdd)
        return u, HoldReason.NONE

    def _through_lag(self, u_law: tuple) -> tuple:
        """The command that brings the motors (first-order lag ``motor_lag_s``, exact under the
        held command, as the plant's :func:`plant_fmu.airframe.lagged_input`) from their applied
        input to ``u_law`` by the end of the step: u_cmd = (u_law - a u_applied) / (1 - a),
        a = exp(-dt / tau); the thrust command kept within the u1 bounds.  Updates
        :attr:`u_applied` to the motors' input at the end of the step."""
        ua = self.u_applied
        if ua is None:                       # the motors start at the first command
            cmd = u_law
        else:
            a = self._lag_a
            b = 1.0 / (1.0 - a)
            cmd = tuple((ul - a * u0) * b for ul, u0 in zip(u_law, ua))
            u1 = cmd[0]
            if u1 < self._u1_min or u1 > self._u1_max:
                cmd = (self._u1_min if u1 < self._u1_min else self._u1_max,) + cmd[1:]
        self.u_applied = lagged_input(cmd, cmd if ua is None else ua, self._dt, self._lag_s)
        return cmd

    def _hold(self, reason: HoldReason, detail: str):
        """Hold the last valid command; the command filter keeps running on its last input."""
        if self._lag_s > 0.0:                # the motors keep following the held command
            ua = self.u_applied
            self.u_applied = lagged_input(self.last_u, self.last_u if ua is None else ua, self._dt, self._lag_s)
        self.n_held += 1
        self.last_reason = reason
        self.last_detail = detail
        if self.filter_started:
            f11, f12, f21, f22, g1, g2 = self._fd
            phc, phcd, thc, thcd = self.phi_c, self.phi_c_dot, self.theta_c, self.theta_c_dot
            self.phi_c, self.phi_c_dot = f11 * phc + f12 * phcd + g1 * self.phi_d_in, \
                f21 * phc + f22 * phcd + g2 * self.phi_d_in
            self.theta_c, self.theta_c_dot = f11 * thc + f12 * thcd + g1 * self.theta_d_in, \
                f21 * thc + f22 * thcd + g2 * self.theta_d_in
        return self.last_u, reason

    def config_dict(self) -> dict:
        """Gains and config as a JSON-serialisable dict (for reports)."""
        return {"gains": self.gains.to_dict(), "config": asdict(self.config)}

"""Airframe effects of a real quadrotor that eqs. (1)-(4) lack: rotor drag,
induced inflow, translational lift and first-order motor lag (docs/airframe.md).

These are properties of the true plant.  The estimator's process model
(:class:`plant_fmu.dynamics.QuadrotorModel`, eq. (36)) keeps the paper's model
unless its tuning gives it the airframe's coefficients (FilterTuning.process_*):
it then predicts with :class:`AirframeRates` and :func:`airframe_rk4`, the same
code, and linearizes with :meth:`AirframeRates.jacobian_terms`.  Nothing here
changes what QuadrotorModel computes.  :class:`plant_fmu.plant.PlantCore`
integrates with :func:`airframe_rk4` only when an :class:`Airframe` has an effect
switched on; with all of them off (the default) the plant takes its old path,
bit for bit.

Models (body frame b: x, y in the rotor plane, z along the thrust; air velocity
v_a = R_b^T (xi - wind), eq. (25) for R_b):

* Rotor drag (Martin & Salaun 2010; Kai, Allibert, Hua, Hamel 2017): each rotor
  produces a force -k_d w_i (v_ax, v_ay, 0) in its plane, so the airframe sees
  F_b = -k_d (sum_i w_i) (v_ax, v_ay, 0) [N].
* Induced inflow (axial): -k_z (sum_i w_i) v_az along body z [N], the thrust lost
  when the air flows through the discs (climb).  k_d and k_z are the coefficients
  of the RotorPy multirotor model (Folk, Paulos, Kumar 2023).
* Rotor speeds w_i [rad/s] come from the rotor thrusts T_i of the paper's mixer
  (params.py) through the airframe's own thrust coefficient: w_i = sqrt(T_i / k_eta),
  k_eta identified on the same vehicle as k_d and k_z (k_d / sqrt(k_eta), the drag
  per unit rotor thrust, carries over from that vehicle).
* Translational lift (momentum theory, constant induced power; Leishman,
  Principles of Helicopter Aerodynamics, ch. 2; Hoffmann et al. 2007): with the
  hover induced velocity v_h = sqrt(T / (2 rho pi R^2)) of the mean rotor thrust
  T = u1 / 4 and mu = |(v_ax, v_ay)| / v_h, the rotor thrusts u1, u2, u3 are
  multiplied by tau = sqrt(y), y the real root > 0 of y^3 - mu^2 y - 1 = 0
  (tau = 1 + mu^2 / 6 + O(mu^4)).  u4 (yaw torque) is left unchanged.
* Motor lag: the applied inputs follow the commanded ones through a first-order
  lag, du/dt = (u_cmd - u) / tau_motor_s, integrated exactly under the held command
  (u at each RK4 stage time is the exact solution).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from plant_fmu.dynamics import JAC_COLS, JAC_ROWS, QuadrotorModel, _accelerations

#: recommended coefficients (docs/airframe.md gives the sources)
RECOMMENDED = {
    "rotor_drag_kd": 1.19e-4,      # kg/rad, RotorPy AscTec Hummingbird (0.5 kg)
    "inflow_kz": 2.32e-4,          # kg/rad, RotorPy AscTec Hummingbird
    "rotor_radius_m": 0.10,        # m, RotorPy AscTec Hummingbird
    "tau_motor_s": 0.02,           # s, between RotorS' 1/80 s (up) and 1/40 s (down) defaults
}


@dataclass(frozen=True)
class Airframe:
    """Coefficients of the airframe effects; every effect off (0) by default."""

    rotor_drag_kd: float = 0.0         # kg/rad = N/((m/s)(rad/s)), rotor drag per rotor, 0: off
    inflow_kz: float = 0.0             # kg/rad = N/((m/s)(rad/s)), axial induced inflow per rotor, 0: off
    rotor_radius_m: float = 0.0        # m, rotor radius for translational lift, 0: off
    air_density_kg_m3: float = 1.225   # kg/m^3, ISA sea level (translational lift)
    rotor_k_eta: float = 5.57e-6       # N/(rad/s)^2, thrust coefficient giving w_i from T_i (drag, inflow)
    tau_motor_s: float = 0.0           # s, first-order motor lag time constant, 0: off

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Airframe.{f.name} must be a finite number, got {v!r}")
        for name in ("rotor_drag_kd", "inflow_kz", "rotor_radius_m", "tau_motor_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"Airframe.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("air_density_kg_m3", "rotor_k_eta"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"Airframe.{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def active(self) -> bool:
        """True if any effect is on (the plant then integrates with :func:`airframe_rk4`)."""
        return (self.rotor_drag_kd > 0.0 or self.inflow_kz > 0.0 or self.rotor_radius_m > 0.0
                or self.tau_motor_s > 0.0)


#: every effect off: the paper's plant
NO_AIRFRAME = Airframe()

AIRFRAME_UNITS: dict[str, str] = {
    "rotor_drag_kd": "kg/rad", "inflow_kz": "kg/rad", "rotor_radius_m": "m",
    "air_density_kg_m3": "kg/m3", "rotor_k_eta": "N.s2/rad2", "tau_motor_s": "s",
}
AIRFRAME_DESCRIPTIONS: dict[str, str] = {
    "rotor_drag_kd": "rotor drag: in-plane force per rotor per (rad/s) of rotor speed per (m/s) of "
                     "air-relative velocity, 0 = off (recommended 1.19e-4, RotorPy Hummingbird)",
    "inflow_kz": "induced inflow: axial force per rotor per (rad/s) per (m/s) of air velocity through "
                 "the disc, 0 = off (recommended 2.32e-4, RotorPy Hummingbird)",
    "rotor_radius_m": "rotor radius for translational lift (momentum theory), 0 = off "
                      "(recommended 0.10, RotorPy Hummingbird)",
    "air_density_kg_m3": "air density for translational lift (ISA sea level 1.225)",
    "rotor_k_eta": "rotor thrust coefficient T = k_eta w^2 giving the rotor speeds for rotor drag "
                   "and inflow (RotorPy Hummingbird 5.57e-6)",
    "tau_motor_s": "first-order motor lag time constant of the four inputs, 0 = off "
                   "(recommended 0.02, RotorS 1/80 up, 1/40 down)",
}


def lift_gain(mu: float) -> float:
    """Translational-lift thrust ratio tau = sqrt(y), y^3 - mu^2 y - 1 = 0 (module doc).

    ``mu`` is the edgewise airspeed over the hover induced velocity [1].
    """
    return math.sqrt(lift_root(mu))


def lift_root(mu: float) -> float:
    """The real root y > 0 of y^3 - mu^2 y - 1 = 0 (tau = sqrt(y), :func:`lift_gain`).

    Newton's method from y = 1 + mu (an upper bound, f convex above the root)
    decreases monotonically to the root.
    """
    if mu == 0.0:
        return 1.0
    m2 = mu * mu
    y = 1.0 + mu
    for _ in range(60):
        step = (y * y * y - m2 * y - 1.0) / (3.0 * y * y - m2)
        y -= step
        if step <= 4e-16 * y:
            break
    return y


class AirframeRates:
    """dX/dt of the true plant: eqs. (1)-(4) (:func:`plant_fmu.dynamics._accelerations`)
    plus the :class:`Airframe` forces, for an applied input U."""

    __slots__ = ("model", "af", "_inv_m", "_w_scale", "_kd", "_kz", "_tl", "_inv_2rhoA")

    def __init__(self, model: QuadrotorModel, af: Airframe) -> None:
        self.model = model
        self.af = af
        self._inv_m = 1.0 / model.params.m
        # w_i(airframe) = sqrt(T_i / k_eta) = w_i(Table 4 mixer) * sqrt(Kp / k_eta)
        self._w_scale = math.sqrt(model.params.Kp / af.rotor_k_eta)
        self._kd = af.rotor_drag_kd
        self._kz = af.inflow_kz
        self._tl = af.rotor_radius_m > 0.0
        self._inv_2rhoA = (1.0 / (2.0 * af.air_density_kg_m3 * math.pi * af.rotor_radius_m ** 2)
                           if self._tl else 0.0)

    def body_air_velocity(self, s: tuple, wind_m_s) -> tuple:
        """(v_ax, v_ay, v_az) = R_b^T (xi - wind) [m/s] (eq. (25)) and R_b's entries."""
        phi, theta, psi = s[0], s[1], s[2]
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        r = (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,     # eq. (25), corrected (2,2)
             ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
             -st, sf * ct, cf * ct)
        ax, ay, az = s[9] - wind_m_s[0], s[10] - wind_m_s[1], s[11] - wind_m_s[2]
        return ((r[0] * ax + r[3] * ay + r[6] * az,
                 r[1] * ax + r[4] * ay + r[7] * az,
                 r[2] * ax + r[5] * ay + r[8] * az), r)

    def lift_factor(self, u1: float, vbx: float, vby: float) -> float:
        """Translational-lift thrust ratio at thrust ``u1`` [N], edgewise air velocity [m/s]."""
        if not self._tl or u1 <= 0.0:
            return 1.0
        vh = math.sqrt(0.25 * u1 * self._inv_2rhoA)   # hover induced velocity of T = u1/4 [m/s]
        return lift_gain(math.hypot(vbx, vby) / vh)

    def rates(self, s: tuple, u: tuple, wind_m_s) -> tuple:
        """dX/dt at state ``s`` under applied input ``u`` (u1..u4) [N, N, N, N.m]."""
        model = self.model
        u1, u2, u3, u4 = u
        ob = model.omega_bar(u1, u2, u3, u4)
        wx, wy, wz = wind_m_s
        (vbx, vby, vbz), r = self.body_air_velocity(s, wind_m_s)
        g = self.lift_factor(u1, vbx, vby)
        # eq. (1)-(2), (4) with the rotor thrusts scaled by the translational lift
        k = model._step_constants(u1 * g, u2 * g, u3 * g, u4, ob, wx, wy, wz)
        pd, qd, rd, ax, ay, az = _accelerations(s[0], s[1], s[2], s[3], s[4], s[5],
                                                s[9], s[10], s[11], k)
        if self._kd > 0.0 or self._kz > 0.0:
            w1, w2, w3, w4 = model.rotor_speeds(u1, u2, u3, u4)
            sw = self._w_scale * (w1 + w2 + w3 + w4) * self._inv_m   # sum w_i / m [rad/(s.kg)]
            fx, fy, fz = -self._kd * sw * vbx, -self._kd * sw * vby, -self._kz * sw * vbz   # body [m/s^2]
            ax += r[0] * fx + r[1] * fy + r[2] * fz
            ay += r[3] * fx + r[4] * fy + r[5] * fz
            az += r[6] * fx + r[7] * fy + r[8] * fz
        return (s[3], s[4], s[5], pd, qd, rd, s[9], s[10], s[11], ax, ay, az)


    def jacobian_terms(self, s, u: tuple) -> tuple[float, np.ndarray]:
        """What the airframe adds to the paper's df/dX (eq. (38)) at ``s``, ``u``, in still air.

        :meth:`rates` is eqs. (1)-(4) with the thrusts u1, u2, u3 scaled by the lift
        ratio g(X) plus the drag and inflow acceleration a_d(X).  Its Jacobian is the
        paper's one taken at the thrust g u1 (:meth:`QuadrotorModel.jacobian_entries`
        with ``u1 * g``) plus the terms returned here: ``(g, extra)``, ``extra`` of shape
        (30,) the entries at :data:`AF_JAC_ROWS` x :data:`AF_JAC_COLS` (row major), i.e.

        * rows 3, 4 (roll, pitch accelerations): b1 u2 dg/dX, b2 u3 dg/dX;
        * rows 9-11 (accelerations): (u1 / m) R e3 dg/dX + da_d/dX,

        in the columns of the angles and the velocities (the only ones g and a_d depend
        on).  With v_b = R^T v and s_w = sum_i w_i / m, a_d = -s_w R K v_b, K = diag(k_d,
        k_d, k_z), so da_d/dv = -s_w R K R^T and da_d/d(angle_j) = -s_w (R_j K v_b +
        R K R_j^T v), R_j = dR/d(angle_j) of eq. (25).  The lift ratio g = sqrt(y(mu)),
        mu = |v_b,xy| / v_h: dg/dv_b = sqrt(y) / (3 y^2 - mu^2) (v_bx, v_by, 0) / v_h^2
        (implicit differentiation of y^3 - mu^2 y - 1 = 0, smooth at mu = 0), and
        dg/dX = dg/dv_b dv_b/dX.
        """
        u1, u2, u3, u4 = u
        phi, theta, psi = s[0], s[1], s[2]
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        R = np.array(((ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),     # eq. (25)
                      (ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
                      (-st, sf * ct, cf * ct)))
        dR = np.array((((0.0, R[0, 2], -R[0, 1]), (0.0, R[1, 2], -R[1, 1]), (0.0, R[2, 2], -R[2, 1])),
                       ((-st * cp, sf * ct * cp, cf * ct * cp), (-st * sp, sf * ct * sp, cf * ct * sp),
                        (-ct, -sf * st, -cf * st)),
                       ((-R[1, 0], -R[1, 1], -R[1, 2]), (R[0, 0], R[0, 1], R[0, 2]), (0.0, 0.0, 0.0))))
        v = np.array((s[9], s[10], s[11]))
        vb = R.T @ v
        dvb = np.empty((3, 6))                   # dv_b / d(phi, theta, psi, vx, vy, vz)
        dvb[:, :3] = (dR.transpose(0, 2, 1) @ v).T
        dvb[:, 3:] = R.T
        J = np.zeros((5, 6))                     # rows 3, 4, 9, 10, 11
        g = 1.0
        if self._tl and u1 > 0.0:
            vh2 = 0.25 * u1 * self._inv_2rhoA    # v_h^2 [m^2/s^2]
            mu = math.hypot(vb[0], vb[1]) / math.sqrt(vh2)
            y = lift_root(mu)
            g = math.sqrt(y)
            k = g / ((3.0 * y * y - mu * mu) * vh2)
            dg = k * (vb[0] * dvb[0] + vb[1] * dvb[1])          # dg/dX, (6,)
            b1, b2 = self.model._c[11], self.model._c[12]
            J[0] = b1 * u2 * dg
            J[1] = b2 * u3 * dg
            J[2:] = (u1 * self._inv_m) * np.outer(R[:, 2], dg)
        if self._kd > 0.0 or self._kz > 0.0:
            w1, w2, w3, w4 = self.model.rotor_speeds(u1, u2, u3, u4)
            sw = self._w_scale * (w1 + w2 + w3 + w4) * self._inv_m
            K = np.array((self._kd, self._kd, self._kz))
            # a_d = -sw R (K v_b): d/dX = -sw (dR/dX (K v_b) + R K dv_b/dX)
            J[2:, :3] -= sw * (dR @ (K * vb)).T
            J[2:] -= sw * (R * K) @ dvb
        return g, J.ravel()

    def jacobian(self, s, u: tuple) -> np.ndarray:
        """Analytic d(:meth:`rates`)/dX, shape (12, 12), in still air (for tests and users;
        the filter puts the same entries into Phi, :class:`estimator_fmu.ekf.CEKF`)."""
        u1, u2, u3, u4 = u
        g, extra = self.jacobian_terms(s, u)
        J = self.model.jacobian(np.asarray(s, dtype=float), np.array((u1 * g, u2, u3, u4)))
        # Omega_bar (eq. (3)) is taken at the commanded u, as rates() does
        ob = self.model.omega_bar(u1, u2, u3, u4)
        J[JAC_ROWS, JAC_COLS] = self.model.jacobian_entries(s[0], s[1], s[2], s[3], s[4], s[5], u1 * g, ob)
        J[np.ix_(AF_JAC_ROWS, AF_JAC_COLS)] += extra.reshape(5, 6)
        return J


#: rows and columns of :meth:`AirframeRates.jacobian_terms`' entries (row major)
AF_JAC_ROWS = (3, 4, 9, 10, 11)
AF_JAC_COLS = (0, 1, 2, 9, 10, 11)


def lagged_input(u_cmd: tuple, u0: tuple, t_s: float, tau_s: float) -> tuple:
    """Exact first-order lag: u(t) = u_cmd + (u0 - u_cmd) exp(-t / tau) [N, N, N, N.m]."""
    e = math.exp(-t_s / tau_s)
    return tuple(c + (a - c) * e for c, a in zip(u_cmd, u0))


def airframe_rk4(rates: AirframeRates, s: tuple, u_cmd: tuple, u_applied: tuple, dt_s: float,
                 n_sub: int, wind_m_s) -> tuple:
    """One communication step of the true plant: classical RK4 (``n_sub`` sub-steps,
    the textbook form of :meth:`QuadrotorModel.rk4_reference`) on :meth:`AirframeRates.rates`.

    ``u_applied`` is the applied input at the start of the step (the motor-lag state);
    with motor lag each stage sees the exact lagged input at its time, without it
    the command.  Returns (new state, applied input at the end of the step).
    """
    tau = rates.af.tau_motor_s
    f = rates.rates
    h = dt_s / n_sub
    h2 = 0.5 * h
    h6 = h / 6.0
    ua = ub = uc = u_cmd
    for j in range(n_sub):
        if tau > 0.0:
            t0 = j * h
            ua = lagged_input(u_cmd, u_applied, t0, tau)
            ub = lagged_input(u_cmd, u_applied, t0 + h2, tau)
            uc = lagged_input(u_cmd, u_applied, t0 + h, tau)
        k1 = f(s, ua, wind_m_s)
        k2 = f(tuple(a + h2 * b for a, b in zip(s, k1)), ub, wind_m_s)
        k3 = f(tuple(a + h2 * b for a, b in zip(s, k2)), ub, wind_m_s)
        k4 = f(tuple(a + h * b for a, b in zip(s, k3)), uc, wind_m_s)
        s = tuple(a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                  for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
    u_end = lagged_input(u_cmd, u_applied, dt_s, tau) if tau > 0.0 else u_cmd
    return s, u_end

"""Quadrotor rigid-body model, eqs. (1)-(4) and (25) of Nasri et al.

This module is *the* model of the project: the plant FMU integrates it and the
estimator FMU uses it as its process model (eq. (36)) and for its Jacobian
(eq. (38)).  It imports numpy only.

State X = [phi, theta, psi, phi_dot, theta_dot, psi_dot, x, y, z,
           x_dot, y_dot, z_dot]   (rad, rad/s, m, m/s), eq. (31) ordering.
Input U = [u1, u2, u3, u4]        (N, N, N, N.m), see params.py.

The hot paths work on Python floats (a 12-state model is far too small for
numpy's per-call overhead to pay off); arrays are built once per call.
Eqs. (1), (2), (4) are written once, in :func:`_accelerations`; :meth:`_rates`
(f) and :meth:`QuadrotorModel.rk4_tuple` (the plant's and the estimator's
integrator) both call it.  rk4_tuple keeps the stages on local floats (no state
tuple per stage), which is exactly the textbook RK4 on :meth:`_rates` in the
same order: its results are bit-identical to that reference form (a test checks it).
"""
from __future__ import annotations

import math

import numpy as np

from plant_fmu.params import QuadrotorParams, TABLE4

TWO_PI = 2.0 * math.pi
N_STATES = 12
N_INPUTS = 4

#: Sparsity of df/dX (eqs. (1)-(4)): (row, column) of the entries that depend on
#: the state or the input, in the order of :meth:`QuadrotorModel.jacobian_entries`.
JAC_ROWS = (3, 3, 3, 4, 4, 4, 5, 5, 5, 9, 9, 9, 10, 10, 10, 11, 11)
JAC_COLS = (3, 4, 5, 3, 4, 5, 3, 4, 5, 0, 1, 2, 0, 1, 2, 0, 1)
#: (row, column) of the constant non-zero entries (:meth:`QuadrotorModel.jacobian_constants`).
JAC_CONST_ROWS = (0, 1, 2, 6, 7, 8, 9, 10, 11)
JAC_CONST_COLS = (3, 4, 5, 9, 10, 11, 9, 10, 11)


def _accelerations(phi, theta, psi, p, q, r, vx, vy, vz, k):
    """Second-order part of f(X, U): (p_dot, q_dot, r_dot, vx_dot, vy_dot, vz_dot).

    The one place eqs. (1), (2) and (4) are written; ``k`` holds what is constant
    over an integration step (see :meth:`QuadrotorModel._step_constants`): the
    a_i, a3 Omega_bar, a6 Omega_bar, b1 u2, b2 u3, b3 u4, u1 / m, g and the wind.
    The first-order part is eta_dot = (p, q, r), q_dot = xi.
    """
    a1, a2, a4, a5, a7, a8, a9, a10, a11, c3, c6, d1, d2, d3, fu, g, wx, wy, wz = k
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        a1 * r * q + a2 * p * p + c3 * q + d1,                   # eq. (1), roll
        a4 * r * p + a5 * q * q + c6 * p + d2,                   # eq. (1), pitch
        a7 * p * q + a8 * r * r + d3,                            # eq. (1), yaw
        a9 * (vx - wx) + (cf * st * cp + sf * sp) * fu,          # eqs. (2), (4): x (drag on air-relative velocity)
        a10 * (vy - wy) + (cf * st * sp - sf * cp) * fu,         # y
        a11 * (vz - wz) + cf * ct * fu - g,                      # z up
    )


def wrap_angle(a: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Vectorised :func:`wrap_angle` [rad]."""
    return (np.asarray(a) + np.pi) % TWO_PI - np.pi


def rotation_body_to_earth(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_b of eq. (25), corrected element (2,2); maps body -> earth, shape (3, 3).

    R = Rz(psi) Ry(theta) Rx(phi).  The magnetometer sees R^T m_E.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    # eq. (25) with R[1,1] = s(phi)s(theta)s(psi) + c(phi)c(psi) (PAPER-NOTES)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])


def euler_rates_to_body_rates(phi: float, theta: float) -> np.ndarray:
    """W(phi, theta) with omega_B = W eta_dot [rad/s], shape (3, 3)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([
        [1.0, 0.0, -st],
        [0.0, cf, sf * ct],
        [0.0, -sf, cf * ct],
    ])


class QuadrotorModel:
    """Continuous-time model dX/dt = f(X, U) of eqs. (1)-(4).

    Parameters
    ----------
    params : QuadrotorParams
        Table 4 parameters (SI).
    """

    __slots__ = ("params", "_c", "_inv_m", "_g", "_kp", "_cd", "_ob_u", "_ob")

    def __init__(self, params: QuadrotorParams = TABLE4) -> None:
        self.params = params
        self._c = params.coefficients()
        self._inv_m = 1.0 / params.m
        self._g = params.g
        self._kp = params.Kp
        self._cd = params.CD
        # last (u1, u2, u3, u4) given to omega_bar and its result: the filters ask
        # for Omega_bar of the same held U several times per step
        self._ob_u: tuple = ()
        self._ob = 0.0

    # ------------------------------------------------------------------ rotors
    def rotor_speeds(self, u1: float, u2: float, u3: float, u4: float) -> tuple[float, float, float, float]:
        """Rotor speeds w1..w4 [rad/s] recovered from U by inverting the mixer.

        Squared speeds that come out negative (a command no real rotor set can
        produce) are clipped to zero.
        """
        a = u1 / self._kp
        b = u2 / self._kp
        c = u3 / self._kp
        dd = u4 / self._cd
        s13 = 0.5 * (a + dd)   # w1^2 + w3^2
        s24 = 0.5 * (a - dd)   # w2^2 + w4^2
        w1s = 0.5 * (s13 + c)
        w3s = 0.5 * (s13 - c)
        w4s = 0.5 * (s24 + b)
        w2s = 0.5 * (s24 - b)
        return (math.sqrt(w1s) if w1s > 0.0 else 0.0,
                math.sqrt(w2s) if w2s > 0.0 else 0.0,
                math.sqrt(w3s) if w3s > 0.0 else 0.0,
                math.sqrt(w4s) if w4s > 0.0 else 0.0)

    def omega_bar(self, u1: float, u2: float, u3: float, u4: float) -> float:
        """Omega_bar = w1 - w2 + w3 - w4 [rad/s] (eq. (3))."""
        key = (u1, u2, u3, u4)
        if key == self._ob_u:
            return self._ob
        w1, w2, w3, w4 = self.rotor_speeds(u1, u2, u3, u4)
        ob = w1 - w2 + w3 - w4
        self._ob_u, self._ob = key, ob
        return ob

    # -------------------------------------------------------------- dynamics
    def _step_constants(self, u1, u2, u3, u4, ob, wx, wy, wz) -> tuple:
        """What :func:`_accelerations` takes as constant under a held input U and wind."""
        a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, b1, b2, b3 = self._c
        return (a1, a2, a4, a5, a7, a8, a9, a10, a11, a3 * ob, a6 * ob, b1 * u2, b2 * u3, b3 * u4,
                u1 * self._inv_m, self._g, wx, wy, wz)

    def _rates(self, s, u1, u2, u3, u4, ob, wx, wy, wz):
        """Derivative of the state tuple ``s`` as a tuple (no allocation of arrays)."""
        phi, theta, psi, p, q, r, x, y, z, vx, vy, vz = s
        pd, qd, rd, ax, ay, az = _accelerations(phi, theta, psi, p, q, r, vx, vy, vz,
                                                self._step_constants(u1, u2, u3, u4, ob, wx, wy, wz))
        return (p, q, r, pd, qd, rd, vx, vy, vz, ax, ay, az)

    def f(self, x: np.ndarray, u: np.ndarray, wind_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
        """dX/dt, shape (12,), for state ``x`` (12,) and input ``u`` (4,).

        ``wind_m_s`` is the earth-frame air velocity [m/s]; drag acts on the
        air-relative velocity.
        """
        u1, u2, u3, u4 = (float(v) for v in u)
        ob = self.omega_bar(u1, u2, u3, u4)
        return np.array(self._rates(tuple(x.tolist()), u1, u2, u3, u4, ob, *wind_m_s))

    def jacobian_entries(self, phi: float, theta: float, psi: float, p: float, q: float, r: float,
                         u1: float, ob: float, ts: float = 1.0, diag: float = 0.0) -> tuple[float, ...]:
        """The state-dependent entries of df/dX, in the order of :data:`JAC_ROWS`, :data:`JAC_COLS`.

        ``ob`` is Omega_bar(u) [rad/s] (:meth:`omega_bar`), ``u1`` the thrust [N].
        Each entry is returned as ``ts * J_ij`` (+ ``diag`` on the three diagonal
        ones): with ``ts = Ts``, ``diag = 1`` they are the state-dependent entries
        of Phi = I + Ts df/dX (eq. (38)), computed as (J_ij * Ts) + I_ij.
        Every other entry of df/dX is constant: the identity blocks
        d(eta)/d(omega) and d(q)/d(xi), and the drag diagonal a9, a10, a11
        (:data:`JAC_CONST_ROWS`, :data:`JAC_CONST_COLS`, :meth:`jacobian_constants`).
        """
        a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, b1, b2, b3 = self._c
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        fm = u1 * self._inv_m
        return (
            # d(phi_ddot)/d(rates), eq. (1)
            2.0 * a2 * p * ts + diag, (a1 * r + a3 * ob) * ts, a1 * q * ts,
            # d(theta_ddot)/d(rates)
            (a4 * r + a6 * ob) * ts, 2.0 * a5 * q * ts + diag, a4 * p * ts,
            # d(psi_ddot)/d(rates)
            a7 * q * ts, a7 * p * ts, 2.0 * a8 * r * ts + diag,
            # d(x_ddot)/d(eta): u_x of eq. (4)
            fm * (-sf * st * cp + cf * sp) * ts, fm * (cf * ct * cp) * ts, fm * (-cf * st * sp + sf * cp) * ts,
            # d(y_ddot)/d(eta): u_y of eq. (4)
            fm * (-sf * st * sp - cf * cp) * ts, fm * (cf * ct * sp) * ts, fm * (cf * st * cp + sf * sp) * ts,
            # d(z_ddot)/d(eta), eq. (2)
            -fm * sf * ct * ts, -fm * cf * st * ts,
        )

    def jacobian_constants(self) -> tuple[float, ...]:
        """The constant entries of df/dX, in the order of :data:`JAC_CONST_ROWS`, :data:`JAC_CONST_COLS`."""
        c = self._c
        return (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, c[8], c[9], c[10])

    def jacobian(self, x: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Analytic df/dX, shape (12, 12), at (x, u) with Omega_bar(u) held fixed.

        ``out`` may be a preallocated (12, 12) array; it is fully rewritten.
        """
        u1, u2, u3, u4 = (float(v) for v in u)
        ob = self.omega_bar(u1, u2, u3, u4)
        phi, theta, psi, p, q, r = (float(v) for v in x[:6])
        J = np.zeros((12, 12)) if out is None else out
        if out is not None:
            J.fill(0.0)
        J[JAC_CONST_ROWS, JAC_CONST_COLS] = self.jacobian_constants()
        J[JAC_ROWS, JAC_COLS] = self.jacobian_entries(phi, theta, psi, p, q, r, u1, ob)
        return J

    def rk4(self, x: np.ndarray, u: np.ndarray, dt_s: float, n_sub: int = 1,
            wind_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Integrate dX/dt = f(X, U) over ``dt_s`` [s] with ``n_sub`` classical RK4
        sub-steps, U held constant (zero-order hold).  Returns a new (12,) array;
        angles are not wrapped here."""
        return np.array(self.rk4_tuple(tuple(x.tolist()), tuple(float(v) for v in u),
                                       dt_s, n_sub, wind_m_s))

    def rk4_tuple(self, s: tuple, u: tuple, dt_s: float, n_sub: int = 1,
                  wind_m_s=(0.0, 0.0, 0.0)) -> tuple:
        """:meth:`rk4` on a tuple state (the plant's and the filter's hot loop).

        The classical RK4 step k1..k4 = f(.) of eqs. (1)-(2), (4) on local floats:
        the first-order part of f (eta_dot = omega, q_dot = xi) inline, the second-order
        part from :func:`_accelerations` (the same function :meth:`_rates` uses), the
        stage constants computed once per call; bit-identical to :meth:`rk4_reference`.
        """
        u1, u2, u3, u4 = u
        k = self._step_constants(u1, u2, u3, u4, self.omega_bar(u1, u2, u3, u4), *wind_m_s)
        acc = _accelerations
        h = dt_s / n_sub
        h2 = 0.5 * h
        h6 = h / 6.0
        f0, t0, s0, p0, q0, r0, x0, y0, z0, vx0, vy0, vz0 = s
        for _ in range(n_sub):
            # k1 = f(X); the first-order part of f is (p, q, r) and the velocities
            pd1, qd1, rd1, ax1, ay1, az1 = acc(f0, t0, s0, p0, q0, r0, vx0, vy0, vz0, k)
            # k2 = f(X + h/2 k1)
            p1, q1, r1 = p0 + h2 * pd1, q0 + h2 * qd1, r0 + h2 * rd1
            vx1, vy1, vz1 = vx0 + h2 * ax1, vy0 + h2 * ay1, vz0 + h2 * az1
            pd2, qd2, rd2, ax2, ay2, az2 = acc(f0 + h2 * p0, t0 + h2 * q0, s0 + h2 * r0,
                                               p1, q1, r1, vx1, vy1, vz1, k)
            # k3 = f(X + h/2 k2)
            p2, q2, r2 = p0 + h2 * pd2, q0 + h2 * qd2, r0 + h2 * rd2
            vx2, vy2, vz2 = vx0 + h2 * ax2, vy0 + h2 * ay2, vz0 + h2 * az2
            pd3, qd3, rd3, ax3, ay3, az3 = acc(f0 + h2 * p1, t0 + h2 * q1, s0 + h2 * r1,
                                               p2, q2, r2, vx2, vy2, vz2, k)
            # k4 = f(X + h k3)
            p3, q3, r3 = p0 + h * pd3, q0 + h * qd3, r0 + h * rd3
            vx3, vy3, vz3 = vx0 + h * ax3, vy0 + h * ay3, vz0 + h * az3
            pd4, qd4, rd4, ax4, ay4, az4 = acc(f0 + h * p2, t0 + h * q2, s0 + h * r2,
                                               p3, q3, r3, vx3, vy3, vz3, k)
            # ---- X + h/6 (k1 + 2 k2 + 2 k3 + k4); the position rates are the velocities
            f0 = f0 + h6 * (p0 + 2.0 * p1 + 2.0 * p2 + p3)
            t0 = t0 + h6 * (q0 + 2.0 * q1 + 2.0 * q2 + q3)
            s0 = s0 + h6 * (r0 + 2.0 * r1 + 2.0 * r2 + r3)
            x0 = x0 + h6 * (vx0 + 2.0 * vx1 + 2.0 * vx2 + vx3)
            y0 = y0 + h6 * (vy0 + 2.0 * vy1 + 2.0 * vy2 + vy3)
            z0 = z0 + h6 * (vz0 + 2.0 * vz1 + 2.0 * vz2 + vz3)
            p0 = p0 + h6 * (pd1 + 2.0 * pd2 + 2.0 * pd3 + pd4)
            q0 = q0 + h6 * (qd1 + 2.0 * qd2 + 2.0 * qd3 + qd4)
            r0 = r0 + h6 * (rd1 + 2.0 * rd2 + 2.0 * rd3 + rd4)
            vx0 = vx0 + h6 * (ax1 + 2.0 * ax2 + 2.0 * ax3 + ax4)
            vy0 = vy0 + h6 * (ay1 + 2.0 * ay2 + 2.0 * ay3 + ay4)
            vz0 = vz0 + h6 * (az1 + 2.0 * az2 + 2.0 * az3 + az4)
        return (f0, t0, s0, p0, q0, r0, x0, y0, z0, vx0, vy0, vz0)

    def rk4_reference(self, s: tuple, u: tuple, dt_s: float, n_sub: int = 1,
                      wind_m_s=(0.0, 0.0, 0.0)) -> tuple:
        """Textbook form of :meth:`rk4_tuple` on :meth:`_rates` (for tests)."""
        u1, u2, u3, u4 = u
        ob = self.omega_bar(u1, u2, u3, u4)
        wx, wy, wz = wind_m_s
        h = dt_s / n_sub
        h2 = 0.5 * h
        h6 = h / 6.0
        rates = self._rates
        for _ in range(n_sub):
            k1 = rates(s, u1, u2, u3, u4, ob, wx, wy, wz)
            k2 = rates(tuple(a + h2 * b for a, b in zip(s, k1)), u1, u2, u3, u4, ob, wx, wy, wz)
            k3 = rates(tuple(a + h2 * b for a, b in zip(s, k2)), u1, u2, u3, u4, ob, wx, wy, wz)
            k4 = rates(tuple(a + h * b for a, b in zip(s, k3)), u1, u2, u3, u4, ob, wx, wy, wz)
            s = tuple(a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        return s

    def hover_thrust(self) -> float:
        """u1 [N] that holds a level hover: m g."""
        return self.params.m * self.params.g

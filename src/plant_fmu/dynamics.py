"""Quadrotor rigid-body model, eqs. (1)-(4) and (25) of Nasri et al.

This module is *the* model of the project: the plant FMU integrates it and the
estimator FMU uses it as its process model (eq. (36)) and for its Jacobian
(eq. (38)).  It imports numpy only.

State X = [phi, theta, psi, phi_dot, theta_dot, psi_dot, x, y, z,
           x_dot, y_dot, z_dot]   (rad, rad/s, m, m/s), eq. (31) ordering.
Input U = [u1, u2, u3, u4]        (N, N, N, N.m), see params.py.

The hot paths work on Python floats (a 12-state model is far too small for
numpy's per-call overhead to pay off); arrays are built once per call.
"""
from __future__ import annotations

import math

import numpy as np

from plant_fmu.params import QuadrotorParams, TABLE4

TWO_PI = 2.0 * math.pi
N_STATES = 12
N_INPUTS = 4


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

    __slots__ = ("params", "_c", "_inv_m", "_g", "_kp", "_cd")

    def __init__(self, params: QuadrotorParams = TABLE4) -> None:
        self.params = params
        self._c = params.coefficients()
        self._inv_m = 1.0 / params.m
        self._g = params.g
        self._kp = params.Kp
        self._cd = params.CD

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
        w1, w2, w3, w4 = self.rotor_speeds(u1, u2, u3, u4)
        return w1 - w2 + w3 - w4

    # -------------------------------------------------------------- dynamics
    def _rates(self, s, u1, u2, u3, u4, ob, wx, wy, wz):
        """Derivative of the state tuple ``s`` as a tuple (no allocation of arrays)."""
        a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, b1, b2, b3 = self._c
        phi, theta, psi, p, q, r, x, y, z, vx, vy, vz = s
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        # eq. (4)
        ux = cf * st * cp + sf * sp
        uy = cf * st * sp - sf * cp
        f = u1 * self._inv_m
        return (
            p, q, r,
            a1 * r * q + a2 * p * p + a3 * ob * q + b1 * u2,   # eq. (1), roll
            a4 * r * p + a5 * q * q + a6 * ob * p + b2 * u3,   # eq. (1), pitch
            a7 * p * q + a8 * r * r + b3 * u4,                  # eq. (1), yaw
            vx, vy, vz,
            a9 * (vx - wx) + ux * f,                           # eq. (2), x (drag on air-relative velocity)
            a10 * (vy - wy) + uy * f,                          # eq. (2), y
            a11 * (vz - wz) + cf * ct * f - self._g,           # eq. (2), z up
        )

    def f(self, x: np.ndarray, u: np.ndarray, wind_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
        """dX/dt, shape (12,), for state ``x`` (12,) and input ``u`` (4,).

        ``wind_m_s`` is the earth-frame air velocity [m/s]; drag acts on the
        air-relative velocity.
        """
        u1, u2, u3, u4 = (float(v) for v in u)
        ob = self.omega_bar(u1, u2, u3, u4)
        return np.array(self._rates(tuple(x.tolist()), u1, u2, u3, u4, ob, *wind_m_s))

    def jacobian(self, x: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Analytic df/dX, shape (12, 12), at (x, u) with Omega_bar(u) held fixed.

        ``out`` may be a preallocated (12, 12) array whose constant entries
        (the identity blocks) are rewritten each call.
        """
        a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, b1, b2, b3 = self._c
        u1, u2, u3, u4 = (float(v) for v in u)
        ob = self.omega_bar(u1, u2, u3, u4)
        phi, theta, psi, p, q, r = (float(v) for v in x[:6])
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        fm = u1 * self._inv_m
        J = np.zeros((12, 12)) if out is None else out
        if out is not None:
            J.fill(0.0)
        J[0, 3] = J[1, 4] = J[2, 5] = 1.0
        J[6, 9] = J[7, 10] = J[8, 11] = 1.0
        # d(phi_ddot)/d(rates)
        J[3, 3] = 2.0 * a2 * p
        J[3, 4] = a1 * r + a3 * ob
        J[3, 5] = a1 * q
        # d(theta_ddot)/d(rates)
        J[4, 3] = a4 * r + a6 * ob
        J[4, 4] = 2.0 * a5 * q
        J[4, 5] = a4 * p
        # d(psi_ddot)/d(rates)
        J[5, 3] = a7 * q
        J[5, 4] = a7 * p
        J[5, 5] = 2.0 * a8 * r
        # d(x_ddot)/d(eta): u_x of eq. (4)
        J[9, 0] = fm * (-sf * st * cp + cf * sp)
        J[9, 1] = fm * (cf * ct * cp)
        J[9, 2] = fm * (-cf * st * sp + sf * cp)
        J[9, 9] = a9
        # d(y_ddot)/d(eta): u_y of eq. (4)
        J[10, 0] = fm * (-sf * st * sp - cf * cp)
        J[10, 1] = fm * (cf * ct * sp)
        J[10, 2] = fm * (cf * st * cp + sf * sp)
        J[10, 10] = a10
        # d(z_ddot)/d(eta)
        J[11, 0] = -fm * sf * ct
        J[11, 1] = -fm * cf * st
        J[11, 11] = a11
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
        """:meth:`rk4` on a tuple state (the plant's hot loop)."""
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

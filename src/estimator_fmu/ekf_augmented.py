"""The augmented process terms of the CEKF (estimator_fmu.states): the disturbance states'
constant accelerations, the drag state, the force gain k_F and the torque gains k_tau, each
added to the RK4 step of the paper's model with its exact derivatives in Phi.  Their index
arrays and constants are built once at construction (:meth:`AugmentedProcessMixin._init_augmented`).

A part of :class:`estimator_fmu.ekf.CEKF` (one filter, its concerns one module each, as
ArduPilot's NavEKF3 core spreads one class over a file per fusion concern): its methods work
on the filter's own preallocated arrays, the same floating-point operations in the same order.
"""
from __future__ import annotations

import numpy as np

from estimator_fmu.ekf_common import N_X


class AugmentedProcessMixin:
    """Disturbance, drag, force-gain and torque-gain terms of the prediction."""

    def _init_augmented(self, model, n: int, gust_tau_s: float, torque_gain_all_terms: bool) -> None:
        """Offsets, index arrays and constants of the augmented blocks (built once)."""
        self._d_eta = self.layout.offset("dist_torque")
        self._d_xi = self.layout.offset("dist_force")
        self._drag = self.layout.offset("drag")
        self._wind = self.layout.offset("wind")
        self._gust = self.layout.offset("gust")
        if self._gust is not None and self._wind is None:
            raise ValueError("gust states need the wind states")
        self.gust_tau_s = float(gust_tau_s)
        if not self.gust_tau_s > 0.0:
            raise ValueError(f"gust_tau_s: must be > 0 s, got {gust_tau_s!r}")
        self._additive = self._d_xi is not None or self._drag is not None
        self._kt = kt = self.layout.offset("torque_gain")
        #: k_tau scales every inverse-inertia term of eq. (1) (the rotor-friction a2 p^2, a5 q^2,
        #: a8 r^2 and gyroscopic a3 Omega q, a6 Omega p terms as well as b u), not only b u
        self.torque_gain_all_terms = bool(torque_gain_all_terms)
        if kt is not None:
            c = model.params.coefficients()
            self._b_torque = (c[11], c[12], c[13])       # b1, b2, b3 of eq. (1) [rad/s^2 per N or N.m]
            self._a_torque = (c[1], c[2], c[4], c[5], c[7])    # a2, a3, a5, a6, a8 of eq. (1)
            # Phi entries of k_tau's columns: angle rows 0..2 and rate rows 3..5 (one per axis)
            self._kt_flat = np.array([i * n + kt + i for i in range(3)] + [(3 + i) * n + kt + i for i in range(3)],
                                     dtype=np.intp)
            # with every term: k_tau d(d)/d(rates) in the angle and rate rows' rate columns (3, 4, 5)
            self._ktr_flat = np.array([r * n + c_ for r, c_ in ((0, 3), (0, 4), (1, 4), (1, 3), (2, 5),
                                                                 (3, 3), (3, 4), (4, 4), (4, 3), (5, 5))],
                                      dtype=np.intp)
        self._kf = kf = self.layout.offset("force_gain")
        if kf is not None:
            if self._drag is not None:
                raise ValueError("force_gain: the drag state is an acceleration of its own, not a force of the "
                                 "process model; use one")
            self._g_model = float(model.params.g)
            # rows 9..11 (accelerations) x the model's own columns (the 12 states, the wind and gusts the
            # drag sees): (1 + k_F) times the model's df/dX there; the rest of Phi is unchanged
            cols = list(range(N_X)) + [o + j for o in (self._wind, self._gust) if o is not None for j in (0, 1)]
            self._kf_rows_flat = np.array([r * n + c_ for r in (9, 10, 11) for c_ in cols], dtype=np.intp)
            self._kf_eye = np.array([1.0 if r == c_ else 0.0 for r in (9, 10, 11) for c_ in cols])
            self._kf_saved = np.zeros(self._kf_rows_flat.size)
            # k_F's own column: position rows 6..8 and velocity rows 9..11
            self._kf_col_flat = np.array([r * n + kf for r in range(6, 12)], dtype=np.intp)
        if self._drag is not None:
            c = self._drag
            # Phi entries the drag state makes state-dependent: (9, 9), (10, 10), (6, 9), (7, 10)
            # (constant in the paper's Phi) and its own column in rows 6, 7, 9, 10
            self._drag_flat = np.array([9 * n + 9, 10 * n + 10, 6 * n + 9, 7 * n + 10,
                                        9 * n + c, 10 * n + c, 6 * n + c, 7 * n + c], dtype=np.intp)
        #: the terms added to the RK4 step, in their order (force gain, disturbance and drag,
        #: torque gains): each ``term(s0, s, drive, dt_s)`` returns the new state (12 floats)
        self._terms = tuple(t for t, on in ((self._force_gain, kf is not None), (self._disturb, self._additive),
                                            (self._torque_gain, kt is not None)) if on)

    def _put_drag_phi(self, vx: float, vy: float, dt_s: float) -> None:
        """Phi entries of the drag term -c_d (vx, vy) (exact derivatives of :meth:`_disturb`'s)."""
        c = self._x.item(self._drag)
        h2 = 0.5 * dt_s * dt_s
        b = self._drag_base
        self._Phi.put(self._drag_flat, (b[0] - dt_s * c, b[1] - dt_s * c, b[2] - h2 * c, b[3] - h2 * c,
                                        -dt_s * vx, -dt_s * vy, -h2 * vx, -h2 * vy))

    def _disturb(self, s0: list, s, drive, dt_s: float) -> list:
        """The disturbance states' constant accelerations over the step, added to (a copy of)
        the RK4 result ``s`` (12 floats): (Ts^2 / 2 d, Ts d) on (eta, eta_dot) and (q, xi); the
        drag state's acceleration -c_d (vx, vy, 0) at the step's start velocity likewise
        (``s0``, ``drive``: unused, the terms' common signature)."""
        s = list(s)
        xs = self._x.tolist()
        h2 = 0.5 * dt_s * dt_s
        for d, r in ((self._d_eta, 0), (self._d_xi, 6)):
            if d is not None:
                for i in range(3):
                    a = xs[d + i]
                    s[r + i] += h2 * a
                    s[r + 3 + i] += dt_s * a
        if self._drag is not None:
            c = xs[self._drag]
            for i in (0, 1):
                a = -c * xs[9 + i]
                s[6 + i] += h2 * a
                s[9 + i] += dt_s * a
        return s

    def _force_increments(self, s0, s, dt_s: float) -> tuple:
        """What the forces per unit mass did over the step from ``s0`` to the model's ``s`` (12
        floats each): the velocity change without gravity's and the position change without
        the start velocity's and gravity's, (dp (3), dv (3)) [m, m/s] (z up: gravity -g)."""
        g = self._g_model
        dv = (s[9] - s0[9], s[10] - s0[10], s[11] - s0[11] + g * dt_s)
        dp = (s[6] - s0[6] - s0[9] * dt_s, s[7] - s0[7] - s0[10] * dt_s,
              s[8] - s0[8] - s0[11] * dt_s + 0.5 * g * dt_s * dt_s)
        return dp, dv

    def _force_gain(self, s0: list, s, drive, dt_s: float) -> list:
        """The force-gain state's share of the step, added to (a copy of) the model's RK4 result
        ``s`` (``drive``: unused, the terms' common signature): k_F
        times the forces' increments (:meth:`_force_increments`; eqs. (2), (4) with every force
        per unit mass times 1 + k_F, to first order in the step); in Phi, k_F's column is those
        increments and the acceleration rows' model entries are scaled by 1 + k_F (kept aside
        and put back after P_bar, :meth:`predict`: some of them are constant entries)."""
        s = list(s)
        k = self._x.item(self._kf)
        col = self._add_force_gain(k, s0, s, dt_s)
        Phi = self._Phi
        saved = self._kf_saved
        saved[:] = Phi.take(self._kf_rows_flat)
        Phi.put(self._kf_rows_flat, saved * (1.0 + k) - self._kf_eye * k)    # I + (1 + k_F) Ts J
        Phi.put(self._kf_col_flat, col)
        return s

    def _add_force_gain(self, k: float, s0: list, s: list, dt_s: float) -> tuple:
        """Add k_F = ``k`` times the forces' increments from ``s0`` to ``s`` in place (no Phi,
        nothing of the filter changes); returns the increments (dp + dv: k_F's column of Phi)."""
        dp, dv = self._force_increments(s0, s, dt_s)
        for i in range(3):
            s[6 + i] += k * dp[i]
            s[9 + i] += k * dv[i]
        return dp + dv

    def _torque_drive(self, u, p: float, q: float, r: float) -> tuple:
        """The terms of eq. (1) that k_tau scales [rad/s^2], for the input ``u`` (4,) and the
        rates (p, q, r) = eta_dot [rad/s], and their rate derivatives: ``(d, dd)``.

        ``d`` is the torque terms (b1 u2, b2 u3, b3 u4); with :attr:`torque_gain_all_terms`
        every term divided by an inertia (a uniform inertia error scales them all; a1, a4, a7
        are ratios of inertias): (a2 p^2 + a3 Omega_bar q + b1 u2, a5 q^2 + a6 Omega_bar p +
        b2 u3, a8 r^2 + b3 u4), and ``dd`` the (p, q, r, Omega_bar) it was taken at, for the
        derivatives (None with the torque terms alone, which do not depend on the rates)."""
        b1, b2, b3 = self._b_torque
        if not self.torque_gain_all_terms:
            return (b1 * u[1], b2 * u[2], b3 * u[3]), None
        a2, a3, a5, a6, a8 = self._a_torque
        ob = self.model.omega_bar(u[0], u[1], u[2], u[3])       # eq. (3)
        return ((a2 * p * p + a3 * ob * q + b1 * u[1],           # eq. (1), roll
                 a5 * q * q + a6 * ob * p + b2 * u[2],           # eq. (1), pitch
                 a8 * r * r + b3 * u[3]),                        # eq. (1), yaw
                (p, q, r, ob))

    def _torque_gain(self, s0: list, s, drive: tuple, dt_s: float) -> list:
        """The torque-gain states' share of the step, added to (a copy of) the RK4 result ``s``
        (12 floats; ``s0``: unused, the terms' common signature):
        the angular acceleration k_tau * d (``drive`` = :meth:`_torque_drive` at the input
        applied at the step's start), held over the step, as (Ts^2 / 2 a, Ts a) on (eta,
        eta_dot); and its exact derivatives in Phi's k_tau columns (with
        :attr:`torque_gain_all_terms` also in the rates' columns, since d then depends on the
        rates: the angle rows' constant Ts I entries from their cached value each step, the
        rate rows' on top of the model's Jacobian just put)."""
        s = list(s)
        d, dd = drive
        kt = self._kt
        k = self._x[kt:kt + 3].tolist()
        h2 = 0.5 * dt_s * dt_s
        for i in range(3):
            a = k[i] * d[i]
            s[i] += h2 * a
            s[3 + i] += dt_s * a
        self._Phi.put(self._kt_flat, (h2 * d[0], h2 * d[1], h2 * d[2], dt_s * d[0], dt_s * d[1], dt_s * d[2]))
        if dd is not None:
            # k_tau d(d)/d(p, q, r) at the step's start: the rates' columns of the angle and rate rows
            a2, a3, a5, a6, a8 = self._a_torque
            p, q, r, ob = dd
            g = (k[0] * 2.0 * a2 * p, k[0] * a3 * ob, k[1] * 2.0 * a5 * q, k[1] * a6 * ob, k[2] * 2.0 * a8 * r)
            rate_rows = self._Phi.take(self._ktr_flat[5:]).tolist()
            self._Phi.put(self._ktr_flat, [c + h2 * v for c, v in zip(self._ktr_const, g)]
                          + [c + dt_s * v for c, v in zip(rate_rows, g)])
        return s

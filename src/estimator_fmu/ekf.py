"""Conventional extended Kalman filter (CEKF) of section 3.2.1, eqs. (29)-(44).

One class serves both modes: CEKF1 and CEKF2 differ only in their
:class:`~estimator_fmu.measurement.MeasurementStack` (eqs. (39)-(41) versus
(42)-(44)).

Process model: the plant's own nonlinear model, imported, not copied:
X_bar = f(X_hat, U) is one classical RK4 step of
:class:`plant_fmu.dynamics.QuadrotorModel` over Ts (eq. (36)), and the
transition matrix is Phi = I + Ts df/dX with the model's analytic Jacobian
(eq. (38)).  With an airframe in the process model (the ``airframe`` argument) f is
the true plant's :class:`plant_fmu.airframe.AirframeRates`, integrated by the plant's
own :func:`plant_fmu.airframe.airframe_rk4`.  The filter knows no wind unless it
carries wind states.

Hot path (a 12-state filter: every numpy call costs ~1 us of overhead, far
more than its flops, so the number of calls per step is what counts):

* every array the filter touches per step is preallocated at construction,
  products are ``np.dot(a, b, out)`` with positional arguments (no keyword
  parsing), transposes are views made once;
* Phi = I + Ts df/dX has a fixed sparsity: its constant entries are written
  once per Ts and only the 17 state-dependent ones
  (:data:`plant_fmu.dynamics.JAC_ROWS`/``JAC_COLS``) are put each step, in
  one call;
* the innovation covariance is factorised and solved by one LAPACK Cholesky
  call (``dposv`` = ``dpotrf`` + ``dpotrs``, the routines behind
  ``scipy.linalg.cho_factor``/``cho_solve`` without their per-call checks,
  arguments positional).  Nothing is inverted;
* x and P live in one buffer, so the health check is one reduction.

These are the same floating-point operations as the textbook form, in the
same order: the results are bit-identical to it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dposv

from plant_fmu.dynamics import JAC_COLS, JAC_CONST_COLS, JAC_CONST_ROWS, JAC_ROWS, QuadrotorModel, wrap_angle
from plant_fmu.airframe import AF_JAC_COLS, AF_JAC_ROWS, NO_AIRFRAME, Airframe, AirframeRates, airframe_rk4
from estimator_fmu.measurement import MeasurementStack
from estimator_fmu.states import BLOCK_SIZES, N_BASE, StateLayout

N_X = N_BASE
_HALF = np.array(0.5)
_HALF_PI = 0.5 * math.pi
_STILL_AIR = (0.0, 0.0, 0.0)    # the wind without wind states


def _phi_flat(n: int) -> np.ndarray:
    """Flat indices (row * n + col) of the state-dependent entries of an (n, n) Phi."""
    return np.array([i * n + j for i, j in zip(JAC_ROWS, JAC_COLS)], dtype=np.intp)


def _enc(v: float):
    """A float as a strict-JSON value (finite as is, NaN/inf as their repr string)."""
    return v if math.isfinite(v) else repr(v)


class CEKF:
    """12-state CEKF on X = [eta, omega, q, xi] (eq. (31)), optionally augmented.

    With the stack's :class:`~estimator_fmu.states.StateLayout` augmented, X carries
    after its 12 paper states the bias states b_g [rad/s], b_m [uT] (random walks, in
    the measurement models) and the disturbance states d_eta [rad/s^2], d_xi [m/s^2]:
    constant accelerations over a step on eta_ddot and xi_dot, so that the prediction
    adds (Ts^2 / 2 d, Ts d) to (angles, rates) and (position, velocity) after the RK4
    step of the paper's model (exact for the additive term; its coupling through the
    rest of the dynamics over one step is O(Ts^3) and left out), and the drag state
    c_d [1/s] likewise with d = -c_d (x_dot, y_dot, 0) at the step's start velocity.  ``q_diag``, ``x0``,
    ``p0`` then have n = layout.n entries (an x0 of 12 is padded with zeros).

    Parameters
    ----------
    model : QuadrotorModel
        Process model f(X, U) and its Jacobian (eqs. (36), (38)).
    stack : MeasurementStack
        Measurement model of the mode (CEKF1: eq. (39)-(41), CEKF2: (42)-(44)).
    q_diag : array_like, shape (n,)
        Diagonal of the per-step process noise Q (eq. (37)) [rad^2, (rad/s)^2, m^2, (m/s)^2,
        then the augmented blocks' units^2].
    x0 : array_like, shape (n,) or (12,)
        Initial estimate X_bar_0 [rad, rad/s, m, m/s] (augmented states 0 if omitted).
    p0 : float or array_like, shape (n, n)
        Initial covariance P_bar_0 (a scalar means p0 * I).
    airframe : plant_fmu.airframe.Airframe
        Airframe effects in the process model (rotor drag, inflow, translational lift,
        motor lag): f is then the true plant's :class:`~plant_fmu.airframe.AirframeRates`
        in still air (or in the wind of the wind states), integrated by the plant's :func:`~plant_fmu.airframe.airframe_rk4`
        (one step), and Phi carries their analytic Jacobian terms.  A motor lag makes the
        filter track the applied input (:attr:`u_applied`) from the commands, as the plant's
        motors do.  Off by default (the paper's eqs. (1)-(4)); incompatible with the drag
        state, which models the same force.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Current estimate: X_bar (a priori) after :meth:`predict`, X_hat after :meth:`update`.
    P : ndarray, shape (n, n)
        Its covariance, P_bar or P_hat.
    h : ndarray, shape (m,)
        h(X_bar) of the last :meth:`linearize`.
    nu : ndarray, shape (m,)
        Innovation Z - h(X_bar) of the last :meth:`linearize` (0 on skipped rows).
    S : ndarray, shape (m, m)
        Innovation covariance H P_bar H^T + R of the last :meth:`linearize`.
    mask : ndarray, shape (m,)
        1.0 for the rows used by the last :meth:`linearize`, 0.0 for skipped rows.
    healthy : bool
        False once x or P has become non-finite (the filter then stops changing).
    """

    def __init__(self, model: QuadrotorModel, stack: MeasurementStack, q_diag, x0, p0=0.1,
                 airframe: Airframe = NO_AIRFRAME, gust_tau_s: float = 2.0,
                 torque_gain_all_terms: bool = False) -> None:
        m = stack.n_rows
        self.model = model
        self.stack = stack
        self.layout: StateLayout = stack.layout
        self.n = n = stack.n_x
        self._eye = np.eye(n)
        self._phi_flat = _phi_flat(n)
        self.q_diag = np.array(q_diag, dtype=float)
        if self.q_diag.shape != (n,) or not np.all(np.isfinite(self.q_diag)) or np.any(self.q_diag < 0.0):
            raise ValueError(f"q_diag: must be {n} finite values >= 0, got {q_diag!r}")
        self.r_diag = stack.r_diag
        self._Q = np.diag(self.q_diag)        # Q_k (eq. (37)), (n, n)
        self._R = np.diag(self.r_diag)        # R_k (eq. (40) / (43)), (m, m)
        # x and P share one buffer: one reduction checks both for non-finite values.  With a
        # motor lag in the process model the buffer ends with its state: the applied input
        # (u1..u4) [N, N, N, N.m] and a flag (1.0 once the first command has set it), so that
        # snapshots and copies of the buffer carry it.
        self._lag = airframe.tau_motor_s > 0.0
        self._xP = np.zeros(n + n * n + (5 if self._lag else 0))
        self._x = self._xP[:n]
        self._x12 = self._xP[:N_X]
        self._P = self._xP[n:n + n * n].reshape(n, n)
        x0a = np.array(x0, dtype=float)
        if x0a.shape == (N_X,) and n > N_X:
            x0a = np.concatenate([x0a, np.zeros(n - N_X)])
        if x0a.shape != (n,) or not np.all(np.isfinite(x0a)):
            raise ValueError(f"x0: must be {n} finite values, got {x0!r}")
        self._x[:] = x0a
        p0 = np.asarray(p0, dtype=float)
        p0a = p0 * np.eye(n) if p0.ndim == 0 else np.array(p0, dtype=float)
        if p0a.shape != (n, n) or not np.all(np.isfinite(p0a)):
            raise ValueError(f"p0: must be a finite scalar or ({n}, {n}) array")
        self._P[:] = p0a
        self._ones = np.ones(self._xP.size)
        self._P_diag = self._xP[n:n + n * n:n + 1]     # view of diag(P)
        self._ua = self._xP[n + n * n:n + n * n + 4] if self._lag else None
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
        #: the process model's airframe effects (plant_fmu.airframe; none by default: eqs. (1)-(4))
        self.airframe = airframe
        self._aero = None
        if airframe.active:
            if self._drag is not None and (airframe.rotor_drag_kd > 0.0 or airframe.inflow_kz > 0.0
                                           or airframe.rotor_radius_m > 0.0):
                raise ValueError("airframe: the drag state and an airframe with rotor drag in the process "
                                 "model both model the drag; use one")
            self._aero = AirframeRates(model, airframe)
            af_flat = [i * n + j for i in AF_JAC_ROWS for j in AF_JAC_COLS]
            jac = self._phi_flat.tolist()
            w = self._wind
            # the wind columns: df/dw = -df/dv in the rows that depend on the air velocity
            wind_flat = [] if w is None else [i * n + w + j for i in AF_JAC_ROWS for j in (0, 1)]
            g = self._gust
            gust_flat = [] if g is None else [i * n + g + j for i in AF_JAC_ROWS for j in (0, 1)]
            union = sorted(set(jac) | set(af_flat) | set(wind_flat) | set(gust_flat))
            self._afu_flat = np.array(union, dtype=np.intp)     # every Phi entry the airframe step puts
            self._afu_jac = np.array([union.index(i) for i in jac], dtype=np.intp)
            self._afu_af = np.array([union.index(i) for i in af_flat], dtype=np.intp)
            self._afu_wind = np.array([union.index(i) for i in wind_flat], dtype=np.intp)
            self._afu_gust = np.array([union.index(i) for i in gust_flat], dtype=np.intp)
            # the paper's drag a9, a10 (eq. (4)) in df/dv: their share of the wind columns (rows 9, 10)
            c = model.params.coefficients()
            self._wind_const = np.zeros(10)
            self._wind_const[4], self._wind_const[7] = c[8], c[9]
        elif self._wind is not None:
            raise ValueError("airframe: the wind states need rotor drag in the process model")
        if self._drag is not None:
            c = self._drag
            # Phi entries the drag state makes state-dependent: (9, 9), (10, 10), (6, 9), (7, 10)
            # (constant in the paper's Phi) and its own column in rows 6, 7, 9, 10
            self._drag_flat = np.array([9 * n + 9, 10 * n + 10, 6 * n + 9, 7 * n + 10,
                                        9 * n + c, 10 * n + c, 6 * n + c, 7 * n + c], dtype=np.intp)
        #: None, or (n,) 1.0 / 0.0 per state: the states with 0.0 take no correction from
        #: the updates (their gain rows are zeroed; the Joseph form keeps P right for that
        #: gain): how :class:`~estimator_fmu.ftcekf.FTCEKF` holds the bias states while the
        #: attitude converges from X0 (FilterTuning.bias_learning_start_s)
        self.learn_mask: np.ndarray | None = None
        self.healthy = True
        self.update_ok = True       # False if S was not positive definite at the last update
        #: K^T (m, n) of the last successful update (None before it): the gain the delayed-fusion
        #: output corrector applies to the readings ahead of the horizon (estimator_fmu.delay)
        self.last_gain_T: np.ndarray | None = None
        #: times the Euler angles were mapped back to theta in [-pi/2, pi/2] (:meth:`_principal_branch`)
        self.branch_flips = 0
        # measurement buffers
        self.z = np.zeros(m)
        self.mask = np.zeros(m)
        self._mask_col = self.mask[:, None]   # (m, 1) view for masking the rows of H
        self.h = np.zeros(m)
        self.nu = np.zeros(m)
        self._H_full = stack.new_jacobian()   # dh/dX with constant entries, (m, n)
        self._H_fullT = self._H_full.T
        self._H_masked = np.zeros((m, n))     # H with skipped rows zeroed, eq. (39)/(42)
        self._H_maskedT = self._H_masked.T
        self.H = self._H_masked               # effective H of the last linearize (one of the two)
        self.S = np.zeros((m, m))
        self._HP = np.zeros((m, n))
        self._KR = np.zeros((n, m))
        self._dx = np.zeros(n)
        # n x n work arrays
        self._Phi = np.zeros((n, n))
        self._PhiT = self._Phi.T
        self._phi_dt: float | None = None      # Ts for which the constant entries of Phi are set
        self._A = np.zeros((n, n))
        self._AT = self._A.T
        self._PT = self._P.T
        self._T = np.zeros((n, n))
        self._T2 = np.zeros((n, n))
        self._linearized = False

    def _set_phi_constants(self, dt_s: float) -> None:
        """Phi = Ts J + I with J's constant entries (its state-dependent ones are put each step);
        with disturbance states, their constant coupling blocks (Ts^2 / 2, Ts); bias and
        disturbance states are random walks (identity)."""
        n = self.n
        J = np.zeros((n, n))
        J[JAC_CONST_ROWS, JAC_CONST_COLS] = self.model.jacobian_constants()
        np.multiply(J, dt_s, out=self._Phi)
        np.add(self._Phi, self._eye, out=self._Phi)
        for d, rows in ((self._d_eta, 0), (self._d_xi, 6)):
            if d is not None:
                for i in range(3):
                    self._Phi[rows + i, d + i] = 0.5 * dt_s * dt_s     # angle / position
                    self._Phi[rows + 3 + i, d + i] = dt_s              # rate / velocity
        if self._gust is not None:
            # first-order Gauss-Markov gusts: g_{k+1} = exp(-Ts / tau) g_k + w_k
            self._gust_decay = a = math.exp(-dt_s / self.gust_tau_s)
            for i in (0, 1):
                self._Phi[self._gust + i, self._gust + i] = a
        if self._kt is not None and self.torque_gain_all_terms:
            # the constant part of the entries the all-terms gain adds to; those the model's
            # Jacobian (or the airframe's) puts every step are taken as put
            put = set(self._phi_flat.tolist()) | (set(self._afu_flat.tolist()) if self._aero is not None else set())
            idx = self._ktr_flat.tolist()
            # the angle rows' entries are constant (Ts I), the rate rows' put by the model every step
            if any(i in put for i in idx[:5]) or not all(i in put for i in idx[5:]):
                raise RuntimeError("torque_gain_all_terms: Phi's rate-column entries are not laid out as assumed")
            self._ktr_const = self._Phi.take(self._ktr_flat[:5]).tolist()
        if self._drag is not None:
            self._drag_base = self._Phi.take(self._drag_flat[:4]).tolist()
        if self._aero is not None:
            # Phi's constant part at the entries the airframe step puts (0 at the paper's
            # state-dependent ones, which jacobian_entries gives whole)
            self._afu_const = self._Phi.take(self._afu_flat)
            self._afu_const[self._afu_jac] = 0.0
        self._phi_dt = dt_s

    # ------------------------------------------------------------------ predict
    def predict(self, u, dt_s: float) -> None:
        """Project ahead over ``dt_s`` [s] with the input ``u`` (4,) held (eqs. (36)-(38)).

        Uses X_hat, P_hat in :attr:`x`, :attr:`P`; leaves X_bar, P_bar there.
        psi is wrapped to [-pi, pi).
        """
        if not self.healthy:
            return
        u1, u2, u3, u4 = float(u[0]), float(u[1]), float(u[2]), float(u[3])
        x = self._x12
        s = s0 = x.tolist()
        model = self.model
        Phi = self._Phi
        if dt_s != self._phi_dt:
            self._set_phi_constants(dt_s)
        try:
            ob = model.omega_bar(u1, u2, u3, u4)
            if self._kt is not None:      # the input applied at the step's start (before the lag moves it)
                ua = self.u_applied
                d_tau = self._torque_drive((u1, u2, u3, u4) if ua is None else ua, s[3], s[4], s[5])
            if self._aero is not None:
                s = self._predict_airframe(s, (u1, u2, u3, u4), ob, dt_s)
            else:
                # eq. (38): Phi_k = I + Ts df/dX evaluated at X_hat_k (before x is overwritten);
                # only the state-dependent entries change: Phi_ij = Ts J_ij (+ 1 on the diagonal)
                Phi.put(self._phi_flat, model.jacobian_entries(s[0], s[1], s[2], s[3], s[4], s[5], u1, ob, dt_s, 1.0))
                if self._drag is not None:
                    self._put_drag_phi(s[9], s[10], dt_s)
                # eq. (36): X_bar_{k+1} = f(X_hat_k, U_k), one RK4 step of the plant model over Ts
                s = model.rk4_tuple(s, (u1, u2, u3, u4), dt_s, 1)
        except (ValueError, OverflowError):     # math.cos(inf) etc.: the estimate has diverged
            self.healthy = False
            return
        if self._kf is not None:
            s = self._force_gain(s0, list(s), dt_s)
        if self._additive:
            s = self._disturb(list(s), dt_s)
        if self._kt is not None:
            s = self._torque_gain(list(s), d_tau, dt_s)
        x[:] = s
        if not -math.pi <= s[2] < math.pi:    # wrap psi only when it leaves [-pi, pi): no round-off otherwise
            x[2] = wrap_angle(s[2])
        # eq. (37): P_bar_{k+1} = Phi_k P_hat_k Phi_k^T + Q_k
        P = self._P
        np.dot(Phi, P, self._T)
        np.dot(self._T, self._PhiT, P)
        np.add(P, self._Q, P)
        if self._kf is not None:
            Phi.put(self._kf_rows_flat, self._kf_saved)     # the model's own entries back (some are constant)
        if not (-_HALF_PI <= s[1] <= _HALF_PI and -math.pi <= s[0] < math.pi):
            self._principal_branch()       # after P_bar: Phi maps the old branch's coordinates
        # (P is symmetrised once per cycle, after the update; the asymmetry left by
        # the two products here is at round-off level and dpotrf reads one triangle.)
        self._linearized = False
        if not math.isfinite(float(np.dot(self._xP, self._ones))):     # _check_health()
            self.healthy = False

    def _predict_airframe(self, s: list, u: tuple, ob: float, dt_s: float) -> tuple:
        """eqs. (36), (38) with the airframe effects in the process model: the plant's own
        airframe step (:func:`plant_fmu.airframe.airframe_rk4`, one RK4 step, in still air or
        in the wind states' wind) and Phi = I + Ts df/dX with the airframe's analytic terms
        (:meth:`plant_fmu.airframe.AirframeRates.jacobian_terms`).

        With a motor lag the input over the step is the lagged one, from the applied input
        at the step's start (:attr:`u_applied`; the first command, as the plant's motors
        start) towards the command ``u``; Phi is taken at the applied input."""
        u0 = u
        if self._lag:
            ua = self._xP[-5:].tolist()
            if ua[4] == 1.0:
                u0 = (ua[0], ua[1], ua[2], ua[3])
                ob = self.model.omega_bar(*u0)
        wind = _STILL_AIR
        sa = s
        if self._wind is not None:
            wx, wy = self._x.item(self._wind), self._x.item(self._wind + 1)
            if self._gust is not None:
                wx += self._x.item(self._gust)
                wy += self._x.item(self._gust + 1)
            wind = (wx, wy, 0.0)
            sa = list(s)                                 # the air velocity xi - w: what the drag sees
            sa[9] -= wx
            sa[10] -= wy
        g, extra = self._aero.jacobian_terms(sa, u0)
        vals = self._afu_const.copy()
        vals[self._afu_jac] += self.model.jacobian_entries(s[0], s[1], s[2], s[3], s[4], s[5], u0[0] * g, ob,
                                                           dt_s, 1.0)
        vals[self._afu_af] += dt_s * extra
        if self._wind is not None:
            # df/dw = -df/dv (velocity columns 9, 10 of the airframe terms, plus a9, a10)
            vals[self._afu_wind] -= dt_s * (extra.reshape(5, 6)[:, 3:5].ravel() + self._wind_const)
            if self._gust is not None:
                vals[self._afu_gust] = vals[self._afu_wind]      # the air velocity sees w + g alike
        self._Phi.put(self._afu_flat, vals)
        s, u_end = airframe_rk4(self._aero, tuple(s), u, u0, dt_s, 1, wind)
        if self._gust is not None:      # (gusts need the wind states, which need this airframe path)
            gi = self._gust
            self._x[gi:gi + 2] *= self._gust_decay
        if self._lag:
            self._xP[-5:] = u_end + (1.0,)
        return s

    def _principal_branch(self) -> None:
        """Put the Euler angles back in the branch the model is written for: phi in [-pi, pi),
        theta in [-pi/2, pi/2].  (phi, theta, psi) and (phi + pi, pi - theta, psi + pi) are the
        same rotation (eq. (25)), with the same body rates for (phi_dot, -theta_dot, psi_dot),
        so every reading predicts the same; but eqs. (1)-(4) hold in the first branch only,
        and a filter without the gyro (CEKF2) can drift into the second, where the paper's
        attitude dynamics answer a torque with the wrong sign.  The map is its own Jacobian
        diag(1, -1, 1) on (angles, rates): P's theta and theta_dot rows and columns change sign."""
        x = self._x
        phi, theta = x.item(0), x.item(1)
        theta = wrap_angle(theta)
        if not -_HALF_PI <= theta <= _HALF_PI:
            theta = (math.pi if theta > 0.0 else -math.pi) - theta
            phi += math.pi
            x[2] = wrap_angle(x.item(2) + math.pi)
            x[4] = -x.item(4)
            P = self._P
            P[(1, 4), :] *= -1.0
            P[:, (1, 4)] *= -1.0
            self.branch_flips += 1
        x[0] = wrap_angle(phi)
        x[1] = theta

    @property
    def u_applied(self) -> tuple | None:
        """The process model's applied input (u1..u4) [N, N, N, N.m] after its motor lag, None
        before the first prediction or without a motor lag (the command is then applied)."""
        if not self._lag or self._xP[-1] != 1.0:
            return None
        return tuple(self._ua.tolist())

    def propagate(self, s, inputs, dt_s: float, after_step=None) -> list:
        """The state ``s`` (12,) pushed through the process model over ``inputs`` (each held
        for ``dt_s`` [s]), from this filter's applied input; no covariance, nothing of the
        filter changes (the delayed-fusion output, estimator_fmu.delay).  ``after_step(i, s)``,
        if given, is called after the i-th step with the state (a list of 12) and returns the
        state to go on from (the output corrector's readings)."""
        s = list(s)
        k = None if self._kf is None else self._x.item(self._kf)
        if self._aero is None:
            for i, u in enumerate(inputs):
                s1 = list(self.model.rk4_tuple(s, u, dt_s, 1))
                if k is not None:
                    self._add_force_gain(k, s, s1, dt_s)
                s = s1 if after_step is None else after_step(i, s1)
            return list(s)
        ua = self.u_applied
        wind = _STILL_AIR if self._wind is None else (self._x.item(self._wind), self._x.item(self._wind + 1), 0.0)
        if self._gust is not None:       # the gust held over the (latency-long) horizon
            wind = (wind[0] + self._x.item(self._gust), wind[1] + self._x.item(self._gust + 1), 0.0)
        for i, u in enumerate(inputs):
            s1, ua = airframe_rk4(self._aero, tuple(s), u, u if ua is None else ua, dt_s, 1, wind)
            s1 = list(s1)
            if k is not None:
                self._add_force_gain(k, s, s1, dt_s)
            s = s1 if after_step is None else after_step(i, s1)
        return list(s)

    def _put_drag_phi(self, vx: float, vy: float, dt_s: float) -> None:
        """Phi entries of the drag term -c_d (vx, vy) (exact derivatives of :meth:`_disturb`'s)."""
        c = self._x.item(self._drag)
        h2 = 0.5 * dt_s * dt_s
        b = self._drag_base
        self._Phi.put(self._drag_flat, (b[0] - dt_s * c, b[1] - dt_s * c, b[2] - h2 * c, b[3] - h2 * c,
                                        -dt_s * vx, -dt_s * vy, -h2 * vx, -h2 * vy))

    def _disturb(self, s: list, dt_s: float) -> list:
        """The disturbance states' constant accelerations over the step, added to the RK4
        result ``s`` (12 floats): (Ts^2 / 2 d, Ts d) on (eta, eta_dot) and (q, xi); the drag
        state's acceleration -c_d (vx, vy, 0) at the step's start velocity likewise."""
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

    def _force_gain(self, s0: list, s: list, dt_s: float) -> list:
        """The force-gain state's share of the step, added to the model's RK4 result ``s``: k_F
        times the forces' increments (:meth:`_force_increments`; eqs. (2), (4) with every force
        per unit mass times 1 + k_F, to first order in the step); in Phi, k_F's column is those
        increments and the acceleration rows' model entries are scaled by 1 + k_F (kept aside
        and put back after P_bar, :meth:`predict`: some of them are constant entries)."""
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

    def _torque_gain(self, s: list, drive: tuple, dt_s: float) -> list:
        """The torque-gain states' share of the step, added to the RK4 result ``s`` (12 floats):
        the angular acceleration k_tau * d (``drive`` = :meth:`_torque_drive` at the input
        applied at the step's start), held over the step, as (Ts^2 / 2 a, Ts a) on (eta,
        eta_dot); and its exact derivatives in Phi's k_tau columns (with
        :attr:`torque_gain_all_terms` also in the rates' columns, since d then depends on the
        rates: the angle rows' constant Ts I entries from their cached value each step, the
        rate rows' on top of the model's Jacobian just put)."""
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

    # ------------------------------------------------------------------ update
    def linearize(self, z_full: np.ndarray, valid_full: np.ndarray, all_valid: bool = False) -> None:
        """Innovation and its covariance at the current X_bar, P_bar (before the update).

        Parameters
        ----------
        z_full, valid_full : ndarray, shape (12,)
            Screened readings and use flags from
            :func:`~estimator_fmu.measurement.screen_measurements`.
        all_valid : bool
            The caller knows every flag of ``valid_full`` is 1.0: the row masking
            (a multiplication by 1.0, exact) is skipped and :attr:`H` is the full
            Jacobian.  Same numbers, two array operations fewer.

        Fills :attr:`h`, :attr:`nu`, :attr:`H`, :attr:`S` and :attr:`mask`.
        No measured channel is an angle (uT, rad/s, m, m/s), so no innovation
        component needs wrapping; psi is wrapped in the state instead.
        """
        st = self.stack
        st.gather(z_full, valid_full, self.z, self.mask)
        st.evaluate(self._x, self.h, self._H_full)
        nu = self.nu
        # innovation Z_k - h(X_bar_k) (eq. (34)), zero on skipped rows
        np.subtract(self.z, self.h, nu)
        if all_valid:
            H, HT = self._H_full, self._H_fullT        # H_k (eq. (39) / (42)), every row used
        else:
            np.multiply(nu, self.mask, nu)
            # H_k (eq. (39) / (42)) with skipped rows zeroed
            H, HT = self._H_masked, self._H_maskedT
            np.multiply(self._H_full, self._mask_col, H)
        self.H = H
        # S_k = H_k P_bar_k H_k^T + R_k (eqs. (33), (45))
        np.dot(H, self._P, self._HP)
        np.dot(self._HP, HT, self.S)
        np.add(self.S, self._R, self.S)
        self._linearized = True

    def update(self) -> bool:
        """Measurement update with the innovation of the last :meth:`linearize` (eqs. (33)-(35)).

        Returns False (and leaves X_bar, P_bar unchanged) if S is not
        positive definite or the filter is no longer healthy.
        """
        if not self._linearized:
            raise RuntimeError("CEKF.update: call linearize() first")
        self._linearized = False
        if not self.healthy:
            return False
        # Cholesky S = U^T U (upper factor); S is symmetric PD when P is PSD and R > 0.
        # eq. (33): K_k = P_bar H^T (H P_bar H^T + R)^-1, as K^T = S^-1 (H P_bar) by
        # dposv (dpotrf + dpotrs; arguments: lower=0, overwrite_a=0, overwrite_b=0)
        _c, KT, info = dposv(self.S, self._HP, 0, 0, 0)
        if info != 0:
            self.update_ok = False
            self._check_health()
            return False
        if self.learn_mask is not None:
            np.multiply(KT, self.learn_mask, KT)    # held states: zero gain rows
        self.last_gain_T = KT                       # (dposv's new array: kept, not copied)
        K = KT.T
        # eq. (34): X_hat = X_bar + K_k (Z_k - H_k X_bar)  (EKF: the innovation uses h(X_bar))
        np.dot(K, self.nu, self._dx)
        x = self._x
        np.add(x, self._dx, x)
        phi, theta, psi = x.item(0), x.item(1), x.item(2)
        if not -math.pi <= psi < math.pi:
            x[2] = wrap_angle(psi)
        flip = not (-_HALF_PI <= theta <= _HALF_PI and -math.pi <= phi < math.pi)
        # eq. (35) in Joseph form: P_hat = (I - K H) P_bar (I - K H)^T + K R K^T.
        # The printed (I - K H) P_bar is algebraically equal for the optimal K but
        # loses symmetry and positive semi-definiteness under round-off (it is a
        # difference of two nearly equal matrices); the Joseph form is a sum of two
        # congruences, symmetric PSD by construction for any K.
        A = self._A
        np.dot(K, self.H, A)
        np.subtract(self._eye, A, A)
        P = self._P
        np.dot(A, P, self._T)
        np.dot(self._T, self._AT, P)
        np.multiply(K, self.r_diag, self._KR)       # K R (R diagonal)
        np.dot(self._KR, KT, self._T2)              # K R K^T
        np.add(P, self._T2, P)
        # symmetrise, P <- (P + P^T) / 2 (as _symmetrize), and check health (as _check_health)
        np.add(P, self._PT, self._T)
        np.multiply(self._T, _HALF, P)
        if flip:
            self._principal_branch()
        self.update_ok = True
        if not math.isfinite(float(np.dot(self._xP, self._ones))):
            self.healthy = False
        return True

    # ------------------------------------------------------------------ helpers
    @property
    def x(self) -> np.ndarray:
        """Current estimate, shape (n,) (a view of the filter's buffer; assigning copies in place)."""
        return self._x

    @x.setter
    def x(self, value) -> None:
        self._x[:] = value

    @property
    def P(self) -> np.ndarray:
        """Its covariance, shape (n, n) (a view of the filter's buffer; assigning copies in place)."""
        return self._P

    @P.setter
    def P(self, value) -> None:
        self._P[...] = value

    def set_process_noise(self, q_diag) -> None:
        """Replace the diagonal of Q (eq. (37)), shape (n,) [rad^2, (rad/s)^2, m^2, (m/s)^2, ...]
        (the fault-tolerance layer inflates it while dead-reckoning)."""
        q = np.array(q_diag, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)) or np.any(q < 0.0):
            raise ValueError(f"q_diag: must be {self.n} finite values >= 0, got {q_diag!r}")
        self.q_diag = q
        self._Q[...] = np.diag(q)

    @property
    def buffer(self) -> np.ndarray:
        """x and P in one flat buffer, shape (n + n^2,) (156 for 12 states; a view; for snapshots),
        followed with a motor lag by its state (5 values, :meth:`_predict_airframe`)."""
        return self._xP

    def copy_from(self, other: "CEKF") -> None:
        """Take ``other``'s x, P and health (a restart from another filter's state)."""
        self._xP[:] = other._xP
        self.healthy = other.healthy
        self.update_ok = other.update_ok
        self._linearized = False

    def take_block(self, block: str, source: np.ndarray, covariance: bool = True) -> None:
        """Set the states of ``block`` (estimator_fmu.states) from ``source``, another filter's
        :attr:`buffer` with the same layout: its estimate of the block and, with ``covariance``,
        its covariance of the block (else zero: the block is then known), with no correlation to
        this filter's other states (their rows and columns of P are zeroed)."""
        o = self.layout.offset(block)
        if o is None:
            raise ValueError(f"take_block: this filter has no {block!r} states")
        n = self.n
        e = o + BLOCK_SIZES[block]
        Ps = source[n:n + n * n].reshape(n, n)
        self._x[o:e] = source[o:e]
        self._P[o:e, :] = 0.0
        self._P[:, o:e] = 0.0
        if covariance:
            self._P[o:e, o:e] = Ps[o:e, o:e]
        self._linearized = False

    def set_block_variance(self, block: str, variance: float) -> None:
        """Give the states of ``block`` the covariance ``variance`` * I, uncorrelated with the
        other states (their estimate is kept)."""
        o = self.layout.offset(block)
        if o is None:
            raise ValueError(f"set_block_variance: this filter has no {block!r} states")
        e = o + BLOCK_SIZES[block]
        self._P[o:e, :] = 0.0
        self._P[:, o:e] = 0.0
        self._P[o:e, o:e] = np.eye(e - o) * float(variance)
        self._linearized = False

    def _symmetrize(self) -> None:
        """P <- (P + P^T) / 2 in place."""
        np.add(self._P, self._PT, self._T)
        np.multiply(self._T, _HALF, self._P)

    def _check_health(self) -> None:
        # After each prediction and update.  A NaN/inf anywhere in x or P reaches
        # the sum of their shared buffer (a dot with ones: one BLAS call).
        if not math.isfinite(float(np.dot(self._xP, self._ones))):
            self.healthy = False

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations sqrt(diag P), shape (n,) [rad, rad/s, m, m/s, ...]."""
        return np.sqrt(np.maximum(self._P_diag, 0.0))

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """x, P and health flags as strict-JSON lists (exact float round trip;
        non-finite values, possible only once unhealthy, as strings); with a motor lag in
        the process model, its state (applied input and flag)."""
        out = {"x": [_enc(v) for v in self._x.tolist()],
               "P": [[_enc(v) for v in row] for row in self._P.tolist()],
               "healthy": bool(self.healthy), "update_ok": bool(self.update_ok)}
        if self._lag:
            out["u_applied"] = [_enc(v) for v in self._xP[-5:].tolist()]
        return out

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result."""
        x = np.array([float(v) for v in state["x"]])
        P = np.array([[float(v) for v in row] for row in state["P"]])
        n = self.n
        if x.shape != (n,) or P.shape != (n, n):
            raise ValueError(f"CEKF state: x must be ({n},), P ({n}, {n}); got {x.shape}, {P.shape}")
        if self._lag:
            if len(state.get("u_applied", ())) != 5:
                raise ValueError("CEKF state: the process model has a motor lag; the state must carry its "
                                 "'u_applied' (5 values)")
            self._xP[-5:] = [float(v) for v in state["u_applied"]]
        self._x[:] = x
        self._P[:] = P
        self.healthy = bool(state["healthy"])
        self.update_ok = bool(state["update_ok"])
        self._linearized = False

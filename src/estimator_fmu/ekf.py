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

from plant_fmu.dynamics import JAC_CONST_COLS, JAC_CONST_ROWS, QuadrotorModel, wrap_angle
from plant_fmu.airframe import NO_AIRFRAME, Airframe
from estimator_fmu.measurement import MeasurementStack
from estimator_fmu.states import StateLayout
# the filter's concerns, one module each (the class below is their union)
from estimator_fmu.ekf_common import _HALF, _HALF_PI, _STILL_AIR, N_X, _enc, _phi_flat
from estimator_fmu.ekf_airframe import AirframeProcessMixin
from estimator_fmu.ekf_augmented import AugmentedProcessMixin
from estimator_fmu.ekf_buffer import FilterStateMixin
from estimator_fmu.ekf_update import MeasurementUpdateMixin

__all__ = ["CEKF", "N_X", "_HALF", "_HALF_PI", "_STILL_AIR", "_enc", "_phi_flat"]


class CEKF(AugmentedProcessMixin, AirframeProcessMixin, MeasurementUpdateMixin, FilterStateMixin):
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
        self._init_augmented(model, n, gust_tau_s, torque_gain_all_terms)
        self._init_airframe(model, airframe, n)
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
        d_tau = None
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
        for term in self._terms:              # the augmented process terms (built at construction)
            s = term(s0, s, d_tau, dt_s)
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

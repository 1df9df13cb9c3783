"""Conventional extended Kalman filter (CEKF) of section 3.2.1, eqs. (29)-(44).

One class serves both modes: CEKF1 and CEKF2 differ only in their
:class:`~estimator_fmu.measurement.MeasurementStack` (eqs. (39)-(41) versus
(42)-(44)).

Process model: the plant's own nonlinear model, imported, not copied:
X_bar = f(X_hat, U) is one classical RK4 step of
:class:`plant_fmu.dynamics.QuadrotorModel` over Ts (eq. (36)), and the
transition matrix is Phi = I + Ts df/dX with the model's analytic Jacobian
(eq. (38)).  The filter knows no wind.

Hot path: every array the filter touches per step is preallocated at
construction; products are written with ``out=``; the innovation covariance
is factorised by LAPACK Cholesky (``dpotrf``/``dpotrs``, the routines behind
``scipy.linalg.cho_factor``/``cho_solve`` without their per-call checks).
Nothing is inverted.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from plant_fmu.dynamics import QuadrotorModel, wrap_angle
from estimator_fmu.measurement import MeasurementStack

N_X = 12
_EYE12 = np.eye(N_X)
_EYE12.flags.writeable = False


def _enc(v: float):
    """A float as a strict-JSON value (finite as is, NaN/inf as their repr string)."""
    return v if math.isfinite(v) else repr(v)


class CEKF:
    """12-state CEKF on X = [eta, omega, q, xi] (eq. (31)).

    Parameters
    ----------
    model : QuadrotorModel
        Process model f(X, U) and its Jacobian (eqs. (36), (38)).
    stack : MeasurementStack
        Measurement model of the mode (CEKF1: eq. (39)-(41), CEKF2: (42)-(44)).
    q_diag : array_like, shape (12,)
        Diagonal of the per-step process noise Q (eq. (37)) [rad^2, (rad/s)^2, m^2, (m/s)^2].
    x0 : array_like, shape (12,)
        Initial estimate X_bar_0 [rad, rad/s, m, m/s].
    p0 : float or array_like, shape (12, 12)
        Initial covariance P_bar_0 (a scalar means p0 * I).

    Attributes
    ----------
    x : ndarray, shape (12,)
        Current estimate: X_bar (a priori) after :meth:`predict`, X_hat after :meth:`update`.
    P : ndarray, shape (12, 12)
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

    def __init__(self, model: QuadrotorModel, stack: MeasurementStack, q_diag, x0, p0=0.1) -> None:
        m = stack.n_rows
        self.model = model
        self.stack = stack
        self.q_diag = np.array(q_diag, dtype=float)
        if self.q_diag.shape != (N_X,) or not np.all(np.isfinite(self.q_diag)) or np.any(self.q_diag < 0.0):
            raise ValueError(f"q_diag: must be 12 finite values >= 0, got {q_diag!r}")
        self.r_diag = stack.r_diag
        self._Q = np.diag(self.q_diag)        # Q_k (eq. (37)), (12, 12)
        self._R = np.diag(self.r_diag)        # R_k (eq. (40) / (43)), (m, m)
        self.x = np.array(x0, dtype=float)
        if self.x.shape != (N_X,) or not np.all(np.isfinite(self.x)):
            raise ValueError(f"x0: must be 12 finite values, got {x0!r}")
        p0 = np.asarray(p0, dtype=float)
        self.P = p0 * np.eye(N_X) if p0.ndim == 0 else np.array(p0, dtype=float)
        if self.P.shape != (N_X, N_X) or not np.all(np.isfinite(self.P)):
            raise ValueError("p0: must be a finite scalar or (12, 12) array")
        self.healthy = True
        self.update_ok = True       # False if S was not positive definite at the last update
        # measurement buffers
        self.z = np.zeros(m)
        self.mask = np.zeros(m)
        self._mask_col = self.mask[:, None]   # (m, 1) view for masking the rows of H
        self.h = np.zeros(m)
        self.nu = np.zeros(m)
        self._H_full = stack.new_jacobian()   # dh/dX with constant entries, (m, 12)
        self.H = np.zeros((m, N_X))           # effective H: skipped rows zeroed, eq. (39)/(42)
        self.S = np.zeros((m, m))
        self._HP = np.zeros((m, N_X))
        self._KR = np.zeros((N_X, m))
        self._dx = np.zeros(N_X)
        # 12 x 12 work arrays
        self._J = np.zeros((N_X, N_X))
        self._Phi = np.zeros((N_X, N_X))
        self._A = np.zeros((N_X, N_X))
        self._T = np.zeros((N_X, N_X))
        self._T2 = np.zeros((N_X, N_X))
        self._linearized = False

    # ------------------------------------------------------------------ predict
    def predict(self, u, dt_s: float) -> None:
        """Project ahead over ``dt_s`` [s] with the input ``u`` (4,) held (eqs. (36)-(38)).

        Uses X_hat, P_hat in :attr:`x`, :attr:`P`; leaves X_bar, P_bar there.
        psi is wrapped to [-pi, pi).
        """
        if not self.healthy:
            return
        u_t = (float(u[0]), float(u[1]), float(u[2]), float(u[3]))
        x = self.x
        # eq. (38): Phi_k = I + Ts df/dX evaluated at X_hat_k (before x is overwritten)
        J = self.model.jacobian(x, u_t, out=self._J)
        Phi = np.multiply(J, dt_s, out=self._Phi)
        np.add(Phi, _EYE12, out=Phi)
        # eq. (36): X_bar_{k+1} = f(X_hat_k, U_k), one RK4 step of the plant model over Ts
        try:
            s = self.model.rk4_tuple(tuple(x.tolist()), u_t, dt_s, 1)
        except (ValueError, OverflowError):     # math.cos(inf) etc.: the estimate has diverged
            self.healthy = False
            return
        x[:] = s
        if not -math.pi <= s[2] < math.pi:    # wrap psi only when it leaves [-pi, pi): no round-off otherwise
            x[2] = wrap_angle(s[2])
        # eq. (37): P_bar_{k+1} = Phi_k P_hat_k Phi_k^T + Q_k
        P = self.P
        np.matmul(Phi, P, out=self._T)
        np.matmul(self._T, Phi.T, out=P)
        np.add(P, self._Q, out=P)
        # (P is symmetrised once per cycle, after the update; the asymmetry left by
        # the two products here is at round-off level and dpotrf reads one triangle.)
        self._linearized = False
        self._check_health()

    # ------------------------------------------------------------------ update
    def linearize(self, z_full: np.ndarray, valid_full: np.ndarray) -> None:
        """Innovation and its covariance at the current X_bar, P_bar (before the update).

        Parameters
        ----------
        z_full, valid_full : ndarray, shape (12,)
            Screened readings and use flags from
            :func:`~estimator_fmu.measurement.screen_measurements`.

        Fills :attr:`h`, :attr:`nu`, :attr:`H`, :attr:`S` and :attr:`mask`.
        No measured channel is an angle (uT, rad/s, m, m/s), so no innovation
        component needs wrapping; psi is wrapped in the state instead.
        """
        st = self.stack
        st.gather(z_full, valid_full, self.z, self.mask)
        st.evaluate(self.x, self.h, self._H_full)
        mask = self.mask
        # innovation Z_k - h(X_bar_k) (eq. (34)), zero on skipped rows
        np.subtract(self.z, self.h, out=self.nu)
        self.nu *= mask
        # H_k (eq. (39) / (42)) with skipped rows zeroed
        np.multiply(self._H_full, self._mask_col, out=self.H)
        # S_k = H_k P_bar_k H_k^T + R_k (eqs. (33), (45))
        np.matmul(self.H, self.P, out=self._HP)
        np.matmul(self._HP, self.H.T, out=self.S)
        np.add(self.S, self._R, out=self.S)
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
        # Cholesky S = U^T U (upper factor); S is symmetric PD when P is PSD and R > 0
        c, info = dpotrf(self.S, lower=0, clean=0, overwrite_a=0)
        if info == 0:
            # eq. (33): K_k = P_bar H^T (H P_bar H^T + R)^-1, as K^T = S^-1 (H P_bar) by cho_solve
            KT, info = dpotrs(c, self._HP, lower=0, overwrite_b=0)
        if info != 0:
            self.update_ok = False
            self._check_health()
            return False
        K = KT.T
        # eq. (34): X_hat = X_bar + K_k (Z_k - H_k X_bar)  (EKF: the innovation uses h(X_bar))
        np.matmul(K, self.nu, out=self._dx)
        x = self.x
        x += self._dx
        psi = float(x[2])
        if not -math.pi <= psi < math.pi:
            x[2] = wrap_angle(psi)
        # eq. (35) in Joseph form: P_hat = (I - K H) P_bar (I - K H)^T + K R K^T.
        # The printed (I - K H) P_bar is algebraically equal for the optimal K but
        # loses symmetry and positive semi-definiteness under round-off (it is a
        # difference of two nearly equal matrices); the Joseph form is a sum of two
        # congruences, symmetric PSD by construction for any K.
        A = np.matmul(K, self.H, out=self._A)
        np.subtract(_EYE12, A, out=A)
        P = self.P
        np.matmul(A, P, out=self._T)
        np.matmul(self._T, A.T, out=P)
        np.multiply(K, self.r_diag, out=self._KR)       # K R (R diagonal)
        np.matmul(self._KR, KT, out=self._T2)           # K R K^T
        P += self._T2
        self._symmetrize()
        self.update_ok = True
        self._check_health()
        return True

    # ------------------------------------------------------------------ helpers
    def _symmetrize(self) -> None:
        """P <- (P + P^T) / 2 in place."""
        P = self.P
        np.add(P, P.T, out=self._T)
        np.multiply(self._T, 0.5, out=P)

    def _check_health(self) -> None:
        # After each prediction and update.  A NaN/inf anywhere in P reaches its
        # sum; one in x reaches x's sum.
        if not math.isfinite(float(self.x.sum()) + float(self.P.sum())):
            self.healthy = False

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations sqrt(diag P), shape (12,) [rad, rad/s, m, m/s]."""
        return np.sqrt(np.maximum(np.diagonal(self.P), 0.0))

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """x, P and health flags as strict-JSON lists (exact float round trip;
        non-finite values, possible only once unhealthy, as strings)."""
        return {"x": [_enc(v) for v in self.x.tolist()],
                "P": [[_enc(v) for v in row] for row in self.P.tolist()],
                "healthy": bool(self.healthy), "update_ok": bool(self.update_ok)}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result."""
        x = np.array([float(v) for v in state["x"]])
        P = np.array([[float(v) for v in row] for row in state["P"]])
        if x.shape != (N_X,) or P.shape != (N_X, N_X):
            raise ValueError(f"CEKF state: x must be (12,), P (12, 12); got {x.shape}, {P.shape}")
        self.x[:] = x
        self.P[:] = P
        self.healthy = bool(state["healthy"])
        self.update_ok = bool(state["update_ok"])
        self._linearized = False

"""The CEKF's measurement update (eqs. (33)-(35), (39)-(45)): the innovation and its
covariance (:meth:`MeasurementUpdateMixin.linearize`) and the Kalman update in Joseph form
(:meth:`MeasurementUpdateMixin.update`).

A part of :class:`estimator_fmu.ekf.CEKF` (one filter, its concerns one module each, as
ArduPilot's NavEKF3 core spreads one class over a file per fusion concern): its methods work
on the filter's own preallocated arrays, the same floating-point operations in the same order.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dposv

from plant_fmu.dynamics import wrap_angle
from estimator_fmu.ekf_common import _HALF, _HALF_PI


class MeasurementUpdateMixin:
    """Linearization and update."""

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

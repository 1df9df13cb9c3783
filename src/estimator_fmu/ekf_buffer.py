"""The CEKF's state buffer: x and P (views of one buffer), Q, copies between filters, the
augmented blocks taken from another filter, the health check, and the state save/restore
(:meth:`FilterStateMixin.get_state`, :meth:`FilterStateMixin.set_state`).

A part of :class:`estimator_fmu.ekf.CEKF` (one filter, its concerns one module each, as
ArduPilot's NavEKF3 core spreads one class over a file per fusion concern): its methods work
on the filter's own preallocated arrays, the same floating-point operations in the same order.
"""
from __future__ import annotations

import math

import numpy as np

from estimator_fmu.ekf_common import _HALF, _enc
from estimator_fmu.states import BLOCK_SIZES


class FilterStateMixin:
    """x, P, Q and the filter's state."""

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

    def copy_from(self, other: "FilterStateMixin") -> None:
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

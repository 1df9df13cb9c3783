"""Constants and helpers shared by the CEKF's modules (estimator_fmu.ekf)."""
from __future__ import annotations

import math

import numpy as np

from plant_fmu.dynamics import JAC_COLS, JAC_ROWS
from estimator_fmu.states import N_BASE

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

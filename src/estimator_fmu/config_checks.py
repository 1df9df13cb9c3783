"""Validation helpers of the estimator's configuration (estimator_fmu.config).

Every validation error is a :class:`ConfigError` (a ``ValueError``) whose message names
the field and the allowed range and whose ``field`` attribute holds the field name, so the
FMU adapter can name its own variable.
"""
from __future__ import annotations

import math

import numpy as np


class ConfigError(ValueError):
    """Invalid configuration value; ``field`` names the offending field."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _finite(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise ConfigError(name, f"must be a real number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(name, f"must be finite, got {v!r}")
    return v


def _positive(name: str, v) -> float:
    v = _finite(name, v)
    if v <= 0.0:
        raise ConfigError(name, f"must be > 0, got {v!r}")
    return v


def _nonneg(name: str, v) -> float:
    v = _finite(name, v)
    if v < 0.0:
        raise ConfigError(name, f"must be >= 0, got {v!r}")
    return v


def _integer(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
        raise ConfigError(name, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


def _choice(name: str, v, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise ConfigError(name, f"must be one of {', '.join(allowed)}; got {v!r}")
    return v


def _check_windowed_test(cfg) -> None:
    """Check and normalise the fields every windowed chi-square test shares (the gyro
    detector's and each sensor's): window, persistence, stuck_count, pfa_upper, pfa_lower."""
    object.__setattr__(cfg, "window", _integer("window", cfg.window, 1))
    object.__setattr__(cfg, "persistence", _integer("persistence", cfg.persistence, 1))
    sc = _integer("stuck_count", cfg.stuck_count, 0)
    if sc == 1:
        raise ConfigError("stuck_count", "must be 0 (disabled) or an integer >= 2, got 1")
    object.__setattr__(cfg, "stuck_count", sc)
    pu = _finite("pfa_upper", cfg.pfa_upper)
    if not 0.0 < pu < 0.5:
        raise ConfigError("pfa_upper", f"must be in (0, 0.5), got {pu!r}")
    pl = _finite("pfa_lower", cfg.pfa_lower)
    if not 0.0 <= pl < 0.5:
        raise ConfigError("pfa_lower", f"must be in [0, 0.5) (0 disables), got {pl!r}")
    object.__setattr__(cfg, "pfa_upper", pu)
    object.__setattr__(cfg, "pfa_lower", pl)
    for name in ("lsb", "noise_std", "calibration_s", "saturation"):   # None: from the sensor profile
        if getattr(cfg, name) is not None:
            object.__setattr__(cfg, name, _nonneg(name, getattr(cfg, name)))
    if not isinstance(cfg.calibration_spread, (bool, np.bool_)):
        raise ConfigError("calibration_spread", f"must be a bool, got {cfg.calibration_spread!r}")
    object.__setattr__(cfg, "calibration_spread", bool(cfg.calibration_spread))
    sp = _finite("stuck_pfa", cfg.stuck_pfa)
    if not 0.0 < sp < 0.5:
        raise ConfigError("stuck_pfa", f"must be in (0, 0.5), got {sp!r}")
    object.__setattr__(cfg, "stuck_pfa", sp)

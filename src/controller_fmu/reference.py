"""Reference trajectories for the sliding-mode controller (Table 3 and variants).

Every reference implements :class:`Reference`: ``evaluate(t_s)`` returns plain
Python floats in tuples (no numpy, nothing allocated beyond the tuples) ::

    (pos_m, vel_m_s, acc_m_s2, psi_d_rad, psi_d_dot_rad_s, psi_d_ddot_rad_s2)

with ``pos_m = (x_d, y_d, z_d)`` [m] (earth frame, z up), ``vel_m_s`` [m/s] and
``acc_m_s2`` [m/s^2] their analytic first and second time derivatives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

Vec3 = tuple[float, float, float]
RefSample = tuple[Vec3, Vec3, Vec3, float, float, float]

#: Allowed values of the ``trajectory`` selector of :func:`make_reference`.
TRAJECTORY_CHOICES: tuple[str, ...] = ("helix", "hover")


@runtime_checkable
class Reference(Protocol):
    """A desired trajectory Y_d(t) with analytic first and second derivatives."""

    def evaluate(self, t_s: float) -> RefSample:
        """Reference at time ``t_s`` [s]: (pos (3,) m, vel (3,) m/s, acc (3,) m/s^2,
        psi_d rad, psi_d_dot rad/s, psi_d_ddot rad/s^2)."""
        ...


def _check_finite(name: str, v: float, positive: bool = False, nonneg: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v!r}")
    if nonneg and v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v!r}")


@dataclass(frozen=True)
class HelixReference:
    """Helix  x_d = x0 + R sin(w t + p),  y_d = y0 + R cos(w t + p),  z_d = z0 + v_z t,
    psi_d = psi * u(t) (unit step at t = 0).

    The defaults are Table 3: R = 2 m, w = 0.3 pi rad/s, v_z = 1 m/s, psi = 0.1 rad,
    phase 0, centre at the origin.

    Parameters
    ----------
    radius_m : float
        Helix radius R [m], >= 0.
    omega_rad_s : float
        Angular frequency w [rad/s] (any sign: the sign sets the turn direction).
    climb_m_s : float
        Climb rate v_z [m/s] (z up).
    psi_rad : float
        Desired yaw for t >= 0 [rad] (0 for t < 0, Table 3's 0.1 u_d(t)).
    phase_rad : float
        Phase p [rad].
    center_m : tuple of 3 floats
        (x0, y0, z0) [m].
    """

    radius_m: float = 2.0
    omega_rad_s: float = 0.3 * math.pi
    climb_m_s: float = 1.0
    psi_rad: float = 0.1
    phase_rad: float = 0.0
    center_m: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_finite("HelixReference.radius_m", self.radius_m, nonneg=True)
        _check_finite("HelixReference.omega_rad_s", self.omega_rad_s)
        _check_finite("HelixReference.climb_m_s", self.climb_m_s)
        _check_finite("HelixReference.psi_rad", self.psi_rad)
        _check_finite("HelixReference.phase_rad", self.phase_rad)
        if len(self.center_m) != 3:
            raise ValueError(f"HelixReference.center_m must have 3 elements, got {self.center_m!r}")
        for i, c in enumerate(self.center_m):
            _check_finite(f"HelixReference.center_m[{i}]", c)
        object.__setattr__(self, "center_m", tuple(float(c) for c in self.center_m))

    def evaluate(self, t_s: float) -> RefSample:
        """See :class:`Reference`."""
        r, w = self.radius_m, self.omega_rad_s
        a = w * t_s + self.phase_rad
        sa, ca = math.sin(a), math.cos(a)
        x0, y0, z0 = self.center_m
        rw = r * w
        rw2 = rw * w
        # Table 3: x_d = 2 sin(0.3 pi t), y_d = 2 cos(0.3 pi t), z_d = t, psi_d = 0.1 u_d(t)
        psi = self.psi_rad if t_s >= 0.0 else 0.0
        return ((x0 + r * sa, y0 + r * ca, z0 + self.climb_m_s * t_s),
                (rw * ca, -rw * sa, self.climb_m_s),
                (-rw2 * sa, -rw2 * ca, 0.0),
                psi, 0.0, 0.0)


@dataclass(frozen=True)
class HoverReference:
    """Fixed point: position ``position_m`` (3,) [m] and yaw ``psi_rad`` [rad], zero derivatives."""

    position_m: Vec3 = (0.0, 0.0, 1.0)
    psi_rad: float = 0.0

    def __post_init__(self) -> None:
        if len(self.position_m) != 3:
            raise ValueError(f"HoverReference.position_m must have 3 elements, got {self.position_m!r}")
        for i, c in enumerate(self.position_m):
            _check_finite(f"HoverReference.position_m[{i}]", c)
        _check_finite("HoverReference.psi_rad", self.psi_rad)
        object.__setattr__(self, "position_m", tuple(float(c) for c in self.position_m))
        object.__setattr__(self, "_zero", (0.0, 0.0, 0.0))

    def evaluate(self, t_s: float) -> RefSample:
        """See :class:`Reference`."""
        z = self._zero
        return (self.position_m, z, z, self.psi_rad, 0.0, 0.0)


#: Table 3 helix.
TABLE3_HELIX = HelixReference()


def make_reference(trajectory: str, *, radius_m: float = 2.0, omega_rad_s: float = 0.3 * math.pi,
                   climb_m_s: float = 1.0, psi_rad: float = 0.1, phase_rad: float = 0.0,
                   center_m: Vec3 = (0.0, 0.0, 0.0),
                   hover_position_m: Vec3 = (0.0, 0.0, 1.0)) -> Reference:
    """Build a reference from the slave's parameters.

    ``trajectory`` is "helix" (a :class:`HelixReference` with radius [m], angular
    frequency [rad/s], climb rate [m/s], yaw [rad], phase [rad] and centre (3,) [m])
    or "hover" (a :class:`HoverReference` at ``hover_position_m`` (3,) [m] with yaw
    ``psi_rad``; the helix parameters are then ignored).
    """
    if trajectory == "helix":
        return HelixReference(radius_m, omega_rad_s, climb_m_s, psi_rad, phase_rad, center_m)
    if trajectory == "hover":
        return HoverReference(hover_position_m, psi_rad)
    raise ValueError(f"trajectory must be one of {TRAJECTORY_CHOICES}, got {trajectory!r}")

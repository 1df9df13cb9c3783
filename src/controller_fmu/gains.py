"""Sliding-mode controller gains: Table 2 (GWO tuning) plus the boundary layers of eq. (23).

One typed, frozen parameter source for the six SMC loops of eqs. (14)-(19).

Units
-----
For a loop on the output Y (rad for phi, theta, psi; m for x, y, z) the sliding
surface of eq. (7) is s = e_dot + lambda e with e = Y_d - Y, so

* lambda  [1/s]                      surface slope,
* s       [rad/s] or [m/s]           unit of Y_dot,
* k       [rad/s^2] or [m/s^2]       unit of s_dot (eq. (8): s_dot = -k sign(s)),
* sigma   [rad/s] or [m/s]           unit of s (eq. (23): sat(s) = s/sigma inside the layer).

Boundary-layer choice (the defaults below)
------------------------------------------
Inside the layer the reaching law is s_dot = -(k/sigma) s.  With the control held
(zero-order hold) over Ts = 0.01 s, the sampled loop s[n+1] ~ (1 - Ts k/sigma) s[n]
is only stable for Ts k/sigma < 2.  The exact sampled error loop (double
integrator e_ddot = -(k/sigma) s[n] - lambda e_dot[n] held over Ts) has spectral
radius < 1 iff Ts (k/sigma + lambda) < 2 (checked numerically: the limit of
Ts k/sigma is 1.11 for roll, where lambda_phi Ts = 0.89 takes most of the margin,
1.80 pitch, 1.92 yaw, 1.98-1.99 for x, y, z).  The defaults use

* attitude loops: k/sigma = 50 1/s (Ts k/sigma = 0.5; Ts (k/sigma + lambda) = 1.39 roll,
  0.71 pitch, 0.59 yaw; spectral radius 0.65 / 0.82 / 0.92, roll near its fastest
  decay), i.e. as fast as the 50 rad/s command filter they follow;
* position loops x, y: k/sigma = 10 1/s (Ts k/sigma = 0.1): their actuator is the
  attitude, which follows the command filter (natural frequency 50 rad/s, group delay
  ~2/omega_n = 0.04 s), so their bandwidth is kept a factor 5 below it; the helix
  tracking error then is ~3.4 mm RMS and scales as 1/(k/sigma) (20 1/s: 1.7 mm);
* altitude loop z: k/sigma = 20 1/s (Ts k/sigma = 0.2): u1 uses the actual attitude,
  so no inner-loop lag limits it.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

#: Loop names in the order used by every per-loop tuple of the controller.
LOOPS: tuple[str, ...] = ("phi", "theta", "psi", "x", "y", "z")

#: Allowed switching functions: "sat" (eq. (23), default) or "sign" (eq. (9)).
SWITCHING_CHOICES: tuple[str, ...] = ("sat", "sign")

#: Units of each gain field (for FMU variable declarations).
GAIN_UNITS: dict[str, str] = {
    **{f"lambda_{n}": "1/s" for n in LOOPS},
    **{f"k_{n}": "rad/s2" for n in ("phi", "theta", "psi")},
    **{f"k_{n}": "m/s2" for n in ("x", "y", "z")},
    **{f"sigma_{n}": "rad/s" for n in ("phi", "theta", "psi")},
    **{f"sigma_{n}": "m/s" for n in ("x", "y", "z")},
}


@dataclass(frozen=True)
class SMCGains:
    """Gains of the six sliding-mode loops (Table 2) and their boundary layers (eq. (23))."""

    # Table 2, GWO tuning
    lambda_phi: float = 89.2344     # 1/s, roll surface slope
    k_phi: float = 49.6759          # rad/s^2, roll reaching gain
    lambda_theta: float = 20.5841   # 1/s, pitch surface slope
    k_theta: float = 99.5799        # rad/s^2, pitch reaching gain
    lambda_psi: float = 8.6804      # 1/s, yaw surface slope
    k_psi: float = 7.8845           # rad/s^2, yaw reaching gain
    lambda_x: float = 1.5213        # 1/s, x surface slope
    k_x: float = 5.0                # m/s^2, x reaching gain
    lambda_y: float = 1.5882        # 1/s, y surface slope
    k_y: float = 3.4530             # m/s^2, y reaching gain
    lambda_z: float = 1.0014        # 1/s, z surface slope
    k_z: float = 10.5525            # m/s^2, z reaching gain
    # eq. (23) boundary-layer thicknesses (module doc: k/sigma = 50, 50, 50, 10, 10, 20 1/s)
    sigma_phi: float = 49.6759 / 50.0     # rad/s  (= 0.993518)
    sigma_theta: float = 99.5799 / 50.0   # rad/s  (= 1.991598)
    sigma_psi: float = 7.8845 / 50.0      # rad/s  (= 0.15769)
    sigma_x: float = 5.0 / 10.0           # m/s    (= 0.5)
    sigma_y: float = 3.4530 / 10.0        # m/s    (= 0.3453)
    sigma_z: float = 10.5525 / 20.0       # m/s    (= 0.527625)
    # switching function: "sat" (eq. (23)) or "sign" (eq. (9))
    switching: str = "sat"

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "switching":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
                raise ValueError(
                    f"SMCGains.{f.name} must be a finite number > 0 [{GAIN_UNITS[f.name]}], got {v!r}")
        if self.switching not in SWITCHING_CHOICES:
            raise ValueError(
                f"SMCGains.switching must be one of {SWITCHING_CHOICES}, got {self.switching!r}")

    # ------------------------------------------------------------- accessors
    def lambdas(self) -> tuple[float, ...]:
        """(lambda_phi, lambda_theta, lambda_psi, lambda_x, lambda_y, lambda_z) [1/s]."""
        return tuple(float(getattr(self, f"lambda_{n}")) for n in LOOPS)

    def ks(self) -> tuple[float, ...]:
        """(k_phi, ..., k_z) [rad/s^2 x3, m/s^2 x3], loop order :data:`LOOPS`."""
        return tuple(float(getattr(self, f"k_{n}")) for n in LOOPS)

    def sigmas(self) -> tuple[float, ...]:
        """(sigma_phi, ..., sigma_z) [rad/s x3, m/s x3], loop order :data:`LOOPS`."""
        return tuple(float(getattr(self, f"sigma_{n}")) for n in LOOPS)

    def to_dict(self) -> dict:
        """JSON-serialisable copy of all fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SMCGains":
        """Inverse of :meth:`to_dict` (unknown keys raise ``TypeError``)."""
        return cls(**d)


#: Table 2 gains with the default boundary layers.
TABLE2 = SMCGains()

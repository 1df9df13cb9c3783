"""Quadrotor parameters of Table 4 (Nasri et al.), one typed frozen source.

Every field carries its SI unit in the comment beside it. The derived model
coefficients a1..a11, b1..b3 of eq. (3) are computed from these fields with the
corrected readings of PAPER-NOTES.md (a1 = (Iy - Iz)/Ix, b3 = 1/Iz).

Conventions used by the whole project
-------------------------------------
* Angles: ZYX Euler angles (phi roll, theta pitch, psi yaw) in rad.
* Earth frame E: x, y horizontal, z up (eq. (2) has -g on z'').
* Inputs: u1 total thrust [N]; u2, u3 differential thrusts [N] whose roll and
  pitch torques are d*u2 and d*u3 [N.m] (b1 = d/Ix, b2 = d/Iy); u4 yaw torque
  [N.m] (b3 = 1/Iz).  The paper's b3 = C_D/Iz would make u4 a sum of squared
  rotor speeds; we chose u4 as a torque so all four inputs have force/torque
  units.
* Rotor mixing (Bouadi et al. 2011), used to recover the rotor speeds for the
  gyroscopic term Omega_bar = w1 - w2 + w3 - w4:
      u1 = Kp (w1^2 + w2^2 + w3^2 + w4^2)
      u2 = Kp (w4^2 - w2^2)
      u3 = Kp (w1^2 - w3^2)
      u4 = C_D (w1^2 - w2^2 + w3^2 - w4^2)
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the quadrotor (Table 4), SI units."""

    m: float = 0.486            # kg, quadrotor mass
    Ix: float = 3.8278e-3       # kg.m^2, inertia about body x
    Iy: float = 3.8278e-3       # kg.m^2, inertia about body y (Table 4: Iy = Ix)
    Iz: float = 7.6566e-3       # kg.m^2, inertia about body z
    g: float = 9.8              # m/s^2, gravity
    d: float = 0.25             # m, centre of gravity to rotor axis
    Kfax: float = 5.5670e-4     # N.m/(rad/s), aerodynamic friction torque about x
    Kfay: float = 5.5670e-4     # N.m/(rad/s), aerodynamic friction torque about y
    Kfaz: float = 6.3540e-4     # N.m/(rad/s), aerodynamic friction torque about z
    Kfdx: float = 5.5670e-4     # N/(m/s), translational drag along x
    Kfdy: float = 5.5670e-4     # N/(m/s), translational drag along y
    Kfdz: float = 6.3540e-4     # N/(m/s), translational drag along z
    Kp: float = 2.9842e-5       # N/(rad/s)^2, rotor lift coefficient
    CD: float = 3.2320e-7       # N.m/(rad/s)^2, rotor drag (yaw torque) coefficient
    Jr: float = 2.8385e-5       # kg.m^2, rotor inertia

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
                raise ValueError(f"QuadrotorParams.{f.name} must be a finite number, got {v!r}")
        for name in ("m", "Ix", "Iy", "Iz", "g", "d", "Kp", "CD"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"QuadrotorParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("Kfax", "Kfay", "Kfaz", "Kfdx", "Kfdy", "Kfdz", "Jr"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"QuadrotorParams.{name} must be >= 0, got {getattr(self, name)!r}")

    # eq. (3), corrected coefficients (PAPER-NOTES.md)
    @property
    def a1(self) -> float:  # 1, (Iy - Iz)/Ix  (paper prints a7's value)
        return (self.Iy - self.Iz) / self.Ix

    @property
    def a2(self) -> float:  # 1/rad, -Kfax/Ix
        return -self.Kfax / self.Ix

    @property
    def a3(self) -> float:  # 1, -Jr/Ix
        return -self.Jr / self.Ix

    @property
    def a4(self) -> float:  # 1, (Iz - Ix)/Iy
        return (self.Iz - self.Ix) / self.Iy

    @property
    def a5(self) -> float:  # 1/rad, -Kfay/Iy
        return -self.Kfay / self.Iy

    @property
    def a6(self) -> float:  # 1, Jr/Iy
        return self.Jr / self.Iy

    @property
    def a7(self) -> float:  # 1, (Ix - Iy)/Iz
        return (self.Ix - self.Iy) / self.Iz

    @property
    def a8(self) -> float:  # 1/rad, -Kfaz/Iz
        return -self.Kfaz / self.Iz

    @property
    def a9(self) -> float:  # 1/s, -Kfdx/m
        return -self.Kfdx / self.m

    @property
    def a10(self) -> float:  # 1/s, -Kfdy/m
        return -self.Kfdy / self.m

    @property
    def a11(self) -> float:  # 1/s, -Kfdz/m
        return -self.Kfdz / self.m

    @property
    def b1(self) -> float:  # m/(kg.m^2), d/Ix
        return self.d / self.Ix

    @property
    def b2(self) -> float:  # m/(kg.m^2), d/Iy
        return self.d / self.Iy

    @property
    def b3(self) -> float:  # 1/(kg.m^2), 1/Iz (u4 is a torque, see module doc)
        return 1.0 / self.Iz

    def coefficients(self) -> tuple[float, ...]:
        """(a1, ..., a11, b1, b2, b3) as plain floats, for the hot loops."""
        return (self.a1, self.a2, self.a3, self.a4, self.a5, self.a6, self.a7,
                self.a8, self.a9, self.a10, self.a11, self.b1, self.b2, self.b3)

    def scaled(self, mass: float = 1.0, inertia: float = 1.0, drag: float = 1.0) -> "QuadrotorParams":
        """A copy with mass, inertias and drag/friction coefficients multiplied
        by the given factors (model-mismatch studies)."""
        return replace(
            self, m=self.m * mass, Ix=self.Ix * inertia, Iy=self.Iy * inertia,
            Iz=self.Iz * inertia, Kfax=self.Kfax * drag, Kfay=self.Kfay * drag,
            Kfaz=self.Kfaz * drag, Kfdx=self.Kfdx * drag, Kfdy=self.Kfdy * drag,
            Kfdz=self.Kfdz * drag)


#: Table 4 as printed (with Iy = Ix, as the paper gives it).
TABLE4 = QuadrotorParams()

#: Units of each field, for FMU variable declarations and reports.
PARAM_UNITS: dict[str, str] = {
    "m": "kg", "Ix": "kg.m2", "Iy": "kg.m2", "Iz": "kg.m2", "g": "m/s2", "d": "m",
    "Kfax": "N.m.s/rad", "Kfay": "N.m.s/rad", "Kfaz": "N.m.s/rad",
    "Kfdx": "N.s/m", "Kfdy": "N.s/m", "Kfdz": "N.s/m",
    "Kp": "N.s2/rad2", "CD": "N.m.s2/rad2", "Jr": "kg.m2",
}

PARAM_DESCRIPTIONS: dict[str, str] = {
    "m": "quadrotor mass", "Ix": "inertia about body x", "Iy": "inertia about body y",
    "Iz": "inertia about body z", "g": "gravity acceleration",
    "d": "distance from centre of gravity to rotor axis",
    "Kfax": "aerodynamic friction torque coefficient about x",
    "Kfay": "aerodynamic friction torque coefficient about y",
    "Kfaz": "aerodynamic friction torque coefficient about z",
    "Kfdx": "translational drag coefficient along x",
    "Kfdy": "translational drag coefficient along y",
    "Kfdz": "translational drag coefficient along z",
    "Kp": "rotor lift coefficient", "CD": "rotor drag (yaw torque) coefficient",
    "Jr": "rotor inertia",
}

#: State vector order used everywhere: X = [eta, omega, q, xi] (eq. (31)).
STATE_NAMES: tuple[str, ...] = (
    "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot",
    "x", "y", "z", "x_dot", "y_dot", "z_dot",
)
STATE_UNITS: tuple[str, ...] = ("rad",) * 3 + ("rad/s",) * 3 + ("m",) * 3 + ("m/s",) * 3
STATE_DESCRIPTIONS: tuple[str, ...] = (
    "roll angle (ZYX Euler)", "pitch angle (ZYX Euler)", "yaw angle (ZYX Euler)",
    "roll angle rate", "pitch angle rate", "yaw angle rate",
    "position x, earth frame", "position y, earth frame", "position z (up), earth frame",
    "velocity x, earth frame", "velocity y, earth frame", "velocity z (up), earth frame",
)
INPUT_NAMES: tuple[str, ...] = ("u1", "u2", "u3", "u4")
INPUT_UNITS: tuple[str, ...] = ("N", "N", "N", "N.m")
INPUT_DESCRIPTIONS: tuple[str, ...] = (
    "total thrust", "roll differential thrust (roll torque = d*u2)",
    "pitch differential thrust (pitch torque = d*u3)", "yaw torque",
)

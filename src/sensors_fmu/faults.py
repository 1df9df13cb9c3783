"""Sensor fault injection (the MAVLink FAILURE_TYPE taxonomy, PAPER-NOTES).

A :class:`FaultSpec` says which sensor and axes fail, how, and from when; a
:class:`FaultInjector` applies one spec to a sensor's 3-vector every sample,
after the noise has been added.  The paper's scenario is the default spec: a
total gyroscope failure (all axes read exactly 0) from t = 30 s.

Modes (``magnitude`` unit = the sensor's unit: uT, rad/s, m or m/s):

=============  ==========================================================
``none``       no fault (the spec is ignored)
``zero``       output exactly 0 (total failure, the paper's case)
``stuck``      output exactly the last value seen before the onset
``nan``        output NaN
``garbage``    uniform random values in [-magnitude, +magnitude]
``bias``       output + magnitude
``drift``      output + magnitude * (t - t_fault_s)   (magnitude per second)
``noise``      noise std multiplied by ``magnitude`` (dimensionless factor
               >= 0): output = truth + magnitude * noise, same noise draw
``intermittent`` dropouts: with probability ``probability`` per sample the
               selected axes output exactly 0 (a momentary total failure,
               like ``zero``), otherwise the sample passes unchanged
=============  ==========================================================

Conventions
-----------
* Onset: a spec is active from the first step index ``k >= t_fault_s / dt_s``
  (computed once on the integer step counter, no float accumulation).
* Order: several specs are applied in list order; each acts on the output of
  the previous ones (``stuck`` holds what it saw, i.e. a value already biased
  by an earlier ``bias`` spec).  If a ``stuck`` spec is active from step 0 it
  holds the first value it sees.
* GPS specs act on GPS *samples* only: the faulty sample is held between
  samples like a healthy one, so a GPS fault shows at the first GPS sample at
  or after ``t_fault_s``; ``probability`` is then per GPS sample.
* Randomness: ``garbage`` and ``intermittent`` read uniforms that the suite
  draws every step whatever the fault configuration (12 per-axis uniforms for
  garbage, one per sensor for dropouts), so the noise stream never depends on
  the faults.  Specs on the same sensor share those uniforms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

#: Sensors in the suite's draw order; index = position.
SENSORS: tuple[str, ...] = ("mag", "gyro", "gps_pos", "gps_vel")
#: Fault modes.
FAULT_MODES: tuple[str, ...] = ("none", "zero", "stuck", "nan", "garbage", "bias", "drift",
                                "noise", "intermittent")
#: Axis letters.
AXES = "xyz"

#: Offset of the per-sensor dropout uniforms in the suite's uniform buffer.
DROPOUT_UNIFORM_OFFSET = 12
#: Size of the suite's per-step uniform buffer (12 garbage + 4 dropout).
N_UNIFORMS = 16

_NAN = float("nan")


def encode_float(v: float):
    """A float as a strict-JSON value: finite floats as is, NaN/inf as strings."""
    return v if math.isfinite(v) else repr(v)


def decode_float(v) -> float:
    """Inverse of :func:`encode_float`."""
    return float(v)


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class FaultSpec:
    """One sensor fault.

    Parameters
    ----------
    sensor : {"mag", "gyro", "gps_pos", "gps_vel"}
        Faulty sensor.
    mode : str
        One of :data:`FAULT_MODES` (see the module docstring).
    axes : str
        Non-empty subset of ``"xyz"`` without repeats, e.g. ``"xyz"``, ``"x"``, ``"yz"``.
    t_fault_s : float
        Onset time [s], finite, >= 0.
    magnitude : float
        ``garbage``: half-range (>= 0) and ``bias``: offset, both in the
        sensor's unit (uT, rad/s, m, m/s); ``drift``: rate in unit/s;
        ``noise``: std factor (>= 0, dimensionless); ignored otherwise.
    probability : float
        ``intermittent``: dropout probability per sample, in [0, 1].
    """

    sensor: str = "gyro"
    mode: str = "zero"
    axes: str = "xyz"
    t_fault_s: float = 30.0
    magnitude: float = 1.0
    probability: float = 0.1

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise ValueError(f"FaultSpec.sensor: {self.sensor!r} is not one of {SENSORS}")
        if self.mode not in FAULT_MODES:
            raise ValueError(f"FaultSpec.mode: {self.mode!r} is not one of {FAULT_MODES}")
        ax = self.axes
        if (not isinstance(ax, str) or not ax or any(c not in AXES for c in ax)
                or len(set(ax)) != len(ax)):
            raise ValueError(f"FaultSpec.axes: {ax!r} must be a non-empty subset of 'xyz' without "
                             f"repeats (e.g. 'xyz', 'x', 'yz')")
        if not (_finite_number(self.t_fault_s) and self.t_fault_s >= 0.0):
            raise ValueError(f"FaultSpec.t_fault_s: must be finite and >= 0 s, got {self.t_fault_s!r}")
        if not _finite_number(self.magnitude):
            raise ValueError(f"FaultSpec.magnitude: must be finite, got {self.magnitude!r}")
        if self.mode in ("garbage", "noise") and self.magnitude < 0.0:
            raise ValueError(f"FaultSpec.magnitude: must be >= 0 for mode {self.mode!r}, "
                             f"got {self.magnitude!r}")
        if not (_finite_number(self.probability) and 0.0 <= self.probability <= 1.0):
            raise ValueError(f"FaultSpec.probability: must be in [0, 1], got {self.probability!r}")

    @property
    def axis_indices(self) -> tuple[int, ...]:
        """Axis indices (0 = x, 1 = y, 2 = z), sorted."""
        return tuple(sorted(AXES.index(c) for c in self.axes))

    @property
    def sensor_index(self) -> int:
        """Index of the sensor in :data:`SENSORS`."""
        return SENSORS.index(self.sensor)


def parse_faults(faults) -> tuple[FaultSpec, ...]:
    """Normalise ``None`` / one :class:`FaultSpec` / a sequence of them to a tuple."""
    if faults is None:
        return ()
    if isinstance(faults, FaultSpec):
        return (faults,)
    try:
        specs = tuple(faults)
    except TypeError:
        raise ValueError(f"faults: expected None, a FaultSpec or a sequence of FaultSpec, "
                         f"got {type(faults).__name__}") from None
    for i, s in enumerate(specs):
        if not isinstance(s, FaultSpec):
            raise ValueError(f"faults[{i}]: expected a FaultSpec, got {type(s).__name__}")
    return specs


class FaultInjector:
    """Applies one :class:`FaultSpec` to a sensor 3-vector, sample by sample.

    Parameters
    ----------
    spec : FaultSpec
        The fault (mode ``"none"`` is accepted and does nothing).
    dt_s : float
        Simulation step [s]; the onset step is ``ceil(t_fault_s / dt_s)``
        (with a 1e-9 tolerance so that 30.0 / 0.01 gives 3000).

    Notes
    -----
    :meth:`apply` mutates ``values`` in place; its only state is the held
    value of ``stuck`` (see :meth:`get_state`).
    """

    __slots__ = ("spec", "axes", "k_fault", "t_fault_s", "dt_s", "magnitude", "gain",
                 "probability", "u_axis", "u_drop", "held", "captured", "apply")

    def __init__(self, spec: FaultSpec, dt_s: float) -> None:
        if not (_finite_number(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s: must be finite and > 0 s, got {dt_s!r}")
        self.spec = spec
        self.axes = spec.axis_indices
        self.dt_s = float(dt_s)
        self.t_fault_s = float(spec.t_fault_s)
        self.k_fault = max(0, math.ceil(self.t_fault_s / self.dt_s - 1e-9))
        self.magnitude = float(spec.magnitude)
        self.gain = self.magnitude - 1.0          # noise mode: truth + factor * noise
        self.probability = float(spec.probability)
        s = spec.sensor_index
        self.u_axis = tuple(3 * s + i for i in self.axes)
        self.u_drop = DROPOUT_UNIFORM_OFFSET + s
        self.held = [0.0, 0.0, 0.0]
        self.captured = False
        self.apply = getattr(self, "_apply_" + spec.mode)

    def active(self, step_index: int) -> bool:
        """Whether the fault acts at ``step_index``."""
        return self.spec.mode != "none" and step_index >= self.k_fault

    # Each _apply_<mode>(values, noise, u, step_index) edits ``values`` (list of 3
    # floats) in place; ``noise`` is the noise already in ``values``; ``u`` the
    # step's uniforms (length N_UNIFORMS).
    def _apply_none(self, v, noise, u, k) -> None:
        return None

    def _apply_zero(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            for i in self.axes:
                v[i] = 0.0

    def _apply_stuck(self, v, noise, u, k) -> None:
        h = self.held
        if k < self.k_fault or not self.captured:
            for i in self.axes:
                h[i] = v[i]
            self.captured = True
            if k < self.k_fault:
                return
        for i in self.axes:
            v[i] = h[i]

    def _apply_nan(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            for i in self.axes:
                v[i] = _NAN

    def _apply_garbage(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            a = self.magnitude
            for i, j in zip(self.axes, self.u_axis):
                v[i] = a * (2.0 * u[j] - 1.0)

    def _apply_bias(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            b = self.magnitude
            for i in self.axes:
                v[i] += b

    def _apply_drift(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            d = self.magnitude * (k * self.dt_s - self.t_fault_s)
            for i in self.axes:
                v[i] += d

    def _apply_noise(self, v, noise, u, k) -> None:
        if k >= self.k_fault:
            g = self.gain
            for i in self.axes:
                v[i] += g * noise[i]

    def _apply_intermittent(self, v, noise, u, k) -> None:
        if k >= self.k_fault and u[self.u_drop] < self.probability:
            for i in self.axes:
                v[i] = 0.0

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """JSON-serialisable state (held ``stuck`` value, capture flag)."""
        return {"held": [encode_float(x) for x in self.held], "captured": self.captured}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result."""
        held = [decode_float(x) for x in state["held"]]
        if len(held) != 3:
            raise ValueError(f"fault state 'held': expected 3 values, got {len(held)}")
        self.held = held
        self.captured = bool(state["captured"])


def build_injectors(specs: Sequence[FaultSpec] | Iterable[FaultSpec],
                    dt_s: float) -> tuple[tuple[FaultInjector, ...], ...]:
    """Injectors per sensor, in :data:`SENSORS` order and in spec order.

    ``"none"`` specs are dropped.  Returns a 4-tuple of tuples.
    """
    by_sensor: list[list[FaultInjector]] = [[] for _ in SENSORS]
    for spec in parse_faults(specs):
        if spec.mode != "none":
            by_sensor[spec.sensor_index].append(FaultInjector(spec, dt_s))
    return tuple(tuple(lst) for lst in by_sensor)

"""Common FMI 2.0 co-simulation base for the project's FMUs (pythonfmu).

pythonfmu 0.7.0 gives a working fmi2 C layer but a thin model description:
no units, no ModelStructure dependencies, no InitialUnknowns, a new GUID at
every build, ``needsExecutionTool="true"`` and an FMU state that holds only the
registered variables.  :class:`ProjectSlave` fills those gaps once for all FMUs:

* variables are declared with ``real/integer/boolean/string`` together with
  their unit, description and min/max; ``to_xml`` writes UnitDefinitions,
  ``unit``/``min``/``max`` attributes, Outputs with ``dependencies=""`` (no
  direct feedthrough: outputs change only in doStep) and InitialUnknowns;
* ``do_step`` checks the call sequence first (initialized, expected start time
  = t0 + n*h from an integer counter, h > 0) as the Reference-FMUs do, then
  calls the subclass's ``on_step``;
* the FMU state (get/set/serialize) holds the registered variables *and* the
  subclass's complete internal state (``get_internal_state``);
* errors (:class:`SlaveError`, core ValueErrors) are logged through the FMI
  logger with fmi2Error status and the instance refuses to step further (see
  :meth:`ProjectSlave._error` for why no exception crosses into pythonfmu);
* batched get/set: pythonfmu's C layer calls ``get_real(vrs)`` /
  ``set_real(vrs, values)`` with a Python list of value references at every
  call, and its generic versions look up, type-check and call a getter lambda
  per variable.  Here each distinct tuple of value references is resolved
  once (type check included) into one ``operator.itemgetter`` on the
  instance ``__dict__`` for the gets and one ``__dict__.update`` for the sets;
  a variable that is not a plain attribute declared by this class (nested
  name, property, replaced getter/setter) keeps pythonfmu's generic path, as
  does any tuple that fails the type check (so the error and partial effects
  are pythonfmu's).

It imports pythonfmu only; the models live in the plain-numpy cores.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from operator import attrgetter, itemgetter
from typing import Any, Callable, Optional
from xml.etree.ElementTree import Element, SubElement

from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Boolean, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial

#: SI decomposition of every unit the project's FMUs use (FMI 2.0 BaseUnit exponents).
UNIT_BASES: dict[str, dict[str, Any]] = {
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m2": {"m": 2},
    "m2/s2": {"m": 2, "s": -2},
    "m2/s4": {"m": 2, "s": -4},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "rad2": {"rad": 2},
    "rad2/s2": {"rad": 2, "s": -2},
    "rad2/s4": {"rad": 2, "s": -4},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/rad": {"kg": 1, "rad": -1},
    "kg/m3": {"kg": 1, "m": -3},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.s2/rad2": {"kg": 1, "m": 1, "rad": -2},
    "N.m.s2/rad2": {"kg": 1, "m": 2, "rad": -2},
    "uT": {"kg": 1, "s": -2, "A": -1, "factor": 1e-6},
    "uT2": {"kg": 2, "s": -4, "A": -2, "factor": 1e-12},
    "1": {},
}

_CAUSALITY = {
    "parameter": Fmi2Causality.parameter,
    "input": Fmi2Causality.input,
    "output": Fmi2Causality.output,
    "local": Fmi2Causality.local,
}


_KEEP_ALIVE: list = []


def keep_alive(obj) -> None:
    """Hold one more reference to ``obj`` for the life of the process.

    Used by the FMU entry module to balance pythonfmu 0.7.0's extra DECREF of
    the entry module's globals at every instantiation (see cosim/fmi/build.py)."""
    _KEEP_ALIVE.append(obj)


class SlaveError(Exception):
    """A parameter, input or call-sequence error; the message names the variable
    and the allowed range.  Logged with fmi2Error status by the base class."""


class ProjectSlave(Fmi2Slave):
    """Base class of the project's FMUs; see the module docstring."""

    author = "ftcekf-cosim developers"
    license = "MIT"
    version = "0.1.0"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=200.0, step_size=0.01)
    log_categories = {
        "logStatusWarning": "Log messages with fmi2Warning status.",
        "logStatusDiscard": "Log messages with fmi2Discard status.",
        "logStatusError": "Log messages with fmi2Error status.",
        "logStatusFatal": "Log messages with fmi2Fatal status.",
        "logAll": "Log all messages.",
    }

    #: relative tolerance on the doStep start time check (fraction of h)
    time_tolerance = 1e-6

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._meta: dict[str, dict[str, Any]] = {}
        self._initialized = False
        self._t0_s = 0.0
        self._n_steps = 0
        self._h_s: Optional[float] = None
        self._failed = False
        # pythonfmu's C layer passes its logger; a direct instantiation does not.
        self._in_fmu = "logger" in kwargs
        # batched access: (kind, tuple of value references) -> getter / names (see module doc)
        self._plain: dict[str, tuple] = {}          # name -> (getter, setter) pythonfmu installed
        # per variable type: tuple of value references -> getter / names to set (False: generic path)
        self._get_cache: dict[type, dict] = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._set_cache: dict[type, dict] = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        # the caches' bound look-ups (called at every FMI get/set: no attribute and type look-up)
        self._get_real_fn = self._get_cache[Real].get
        self._get_int_fn = self._get_cache[Integer].get
        self._get_bool_fn = self._get_cache[Boolean].get
        self._set_real_names = self._set_cache[Real].get
        # A stable GUID: derived from the FMU's sources (the builder sets the
        # environment variable) or, failing that, from the class name.
        digest = os.environ.get("FTCEKF_FMU_SOURCE_DIGEST_" + type(self).__name__)
        if digest is None:
            digest = hashlib.sha256(type(self).__qualname__.encode()).hexdigest()
        import uuid
        self.guid = uuid.UUID(digest[:32])

    # ------------------------------------------------------------ declaration
    def _declare(self, cls, name: str, causality: str, description: str, start, unit: Optional[str] = None,
                 min: Optional[float] = None, max: Optional[float] = None,
                 variability: Optional[str] = None) -> None:
        if causality not in _CAUSALITY:
            raise ValueError(f"{name}: unknown causality {causality!r}")
        if unit is not None and unit not in UNIT_BASES:
            raise ValueError(f"{name}: unit {unit!r} is not in fmi_support.slave_base.UNIT_BASES")
        setattr(self, name, start)
        if variability is None:
            if causality == "parameter":
                variability = "fixed"
            elif cls is Real:
                variability = "continuous"
            else:
                variability = "discrete"
        var_kwargs = dict(causality=_CAUSALITY[causality], description=description,
                          variability=getattr(Fmi2Variability, variability))
        if causality == "output":
            var_kwargs["initial"] = Fmi2Initial.calculated if variability != "constant" else None
        var = cls(name, **var_kwargs)
        self.register_variable(var)
        self._meta[name] = {"unit": unit, "min": min, "max": max, "causality": causality}
        if "." not in name:
            self._plain[name] = (var.getter, var.setter)

    def real(self, name: str, causality: str, *, description: str, unit: Optional[str] = None,
             start: float = 0.0, min: Optional[float] = None, max: Optional[float] = None,
             variability: Optional[str] = None) -> None:
        """Declare a Real variable and its attribute ``self.<name> = start``."""
        self._declare(Real, name, causality, description, float(start), unit, min, max, variability)

    def integer(self, name: str, causality: str, *, description: str, start: int = 0,
                min: Optional[int] = None, max: Optional[int] = None,
                variability: Optional[str] = None) -> None:
        self._declare(Integer, name, causality, description, int(start), None, min, max, variability)

    def boolean(self, name: str, causality: str, *, description: str, start: bool = False,
                variability: Optional[str] = None) -> None:
        self._declare(Boolean, name, causality, description, bool(start), None, None, None, variability)

    def string(self, name: str, causality: str, *, description: str, start: str = "",
               variability: Optional[str] = None) -> None:
        self._declare(String, name, causality, description, str(start), None, None, None, variability)

    # --------------------------------------------------------- model description
    def to_xml(self, model_options: dict = dict()) -> Element:  # noqa: B006 (pythonfmu's signature)
        root = super().to_xml(model_options)
        cs = root.find("CoSimulation")
        cs.set("needsExecutionTool", "false")
        cs.set("canHandleVariableCommunicationStepSize", "false")  # fixed-step cores
        cs.set("canGetAndSetFMUstate", "true")
        cs.set("canSerializeFMUstate", "true")
        # UnitDefinitions must come before ModelVariables (FMI 2.0 schema order).
        used = sorted({m["unit"] for m in self._meta.values() if m["unit"]})
        if used:
            units = Element("UnitDefinitions")
            for u in used:
                ue = SubElement(units, "Unit", name=u)
                bases = dict(UNIT_BASES[u])
                if bases:
                    SubElement(ue, "BaseUnit", {k: str(v) for k, v in bases.items()})
            children = list(root)
            idx = next(i for i, c in enumerate(children)
                       if c.tag in ("LogCategories", "DefaultExperiment", "ModelVariables"))
            root.insert(idx, units)
        mv = root.find("ModelVariables")
        for sv in mv:
            meta = self._meta.get(sv.get("name"))
            if meta is None:
                continue
            child = sv[0] if len(sv) else None
            if child is None:
                continue
            if meta["unit"]:
                child.set("unit", meta["unit"])
            if child.tag == "Real" and child.get("start") is not None:
                # shortest repr that round-trips (pythonfmu writes 16 digits)
                child.set("start", repr(float(getattr(self, sv.get("name")))))
            if meta["min"] is not None:
                child.set("min", repr(meta["min"]))
            if meta["max"] is not None:
                child.set("max", repr(meta["max"]))
        # ModelStructure: outputs have no direct feedthrough (dependencies="");
        # at initialization they may depend on every known (inputs, parameters).
        ms = root.find("ModelStructure")
        for child in list(ms):
            ms.remove(child)
        out_idx = [i + 1 for i, v in enumerate(self.vars.values()) if v.causality == Fmi2Causality.output]
        if out_idx:
            outs = SubElement(ms, "Outputs")
            for i in out_idx:
                SubElement(outs, "Unknown", index=str(i), dependencies="")
            inits = SubElement(ms, "InitialUnknowns")
            for i in out_idx:
                SubElement(inits, "Unknown", index=str(i))
        return root

    # ----------------------------------------------------------- life cycle
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        self._t0_s = float(start_time)

    def _error(self, msg: str) -> bool:
        """Report an error: logged with fmi2Error status, the instance refuses
        every further step.  Called directly (unit tests, in-process runs) it
        raises :class:`SlaveError`; inside an FMU it returns False instead,
        because pythonfmu 0.7.0 turns any Python exception into fmi2Fatal and
        then corrupts its own heap at fmi2FreeInstance.  The master treats an
        fmi2Error log line as the error status pythonfmu cannot return."""
        self._failed = True
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)
        if self._in_fmu:
            return False
        raise SlaveError(msg)

    def exit_initialization_mode(self) -> None:
        try:
            self.on_initialize()
        except (SlaveError, ValueError) as exc:  # core validation -> the same typed error
            self._error(str(exc))
            return
        except Exception as exc:  # a bug must not take the host process down
            if not self._in_fmu:
                raise
            self._error(f"initialization failed: {type(exc).__name__}: {exc}")
            return
        self._initialized = True
        self._failed = False
        self._n_steps = 0

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not self._initialized or self._failed:
            return self._error("doStep called without a successful initialization")
        if not (step_size > 0.0 and math.isfinite(step_size)):
            return self._error(f"doStep communicationStepSize = {step_size!r} s, must be > 0")
        h = self._h_s
        expected = self._t0_s if h is None else self._t0_s + self._n_steps * h   # expected_time_s()
        if not (abs(current_time - expected) <= self.time_tolerance * step_size + 1e-12 * abs(expected)):
            return self._error(f"doStep currentCommunicationPoint = {current_time!r} s, expected "
                               f"{expected!r} s (t0 + n*h with n = {self._n_steps})")
        if self._h_s is None:
            self._h_s = float(step_size)
        try:
            ok = self.on_step(current_time, step_size)
        except SlaveError as exc:
            return self._error(str(exc))
        except Exception as exc:
            if not self._in_fmu:
                raise
            return self._error(f"doStep failed at t = {current_time!r} s: {type(exc).__name__}: {exc}")
        if ok:
            self._n_steps += 1
            if abs(step_size - self._h_s) > 1e-12 * self._h_s:
                # another communication step size: re-base the counter on this point
                self._t0_s = current_time + step_size
                self._n_steps = 0
                self._h_s = float(step_size)
        return bool(ok)

    def expected_time_s(self) -> float:
        """Start time the next doStep must have: t0 + n*h (integer counter)."""
        if self._h_s is None:
            return self._t0_s
        return self._t0_s + self._n_steps * self._h_s

    def log_discard(self, msg: str) -> None:
        """Log why the step is discarded (fmi2Discard)."""
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.discard)

    def log_warning(self, msg: str) -> None:
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.warning)

    # ------------------------------------------------------------ hooks
    def on_initialize(self) -> None:
        """Build the core from the parameters; compute the initial outputs."""

    def on_step(self, t_s: float, h_s: float) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def get_internal_state(self) -> dict:
        """JSON-serialisable complete internal state of the core."""
        return {}

    def set_internal_state(self, state: dict) -> None:
        """Restore what :meth:`get_internal_state` returned."""

    # ------------------------------------------------------ batched get / set
    def _is_plain(self, var) -> bool:
        """True if ``var`` is an instance attribute accessed by pythonfmu's default getter/setter."""
        acc = self._plain.get(var.name)
        if acc is None or var.getter is not acc[0] or var.setter is not acc[1] or var.setter is None:
            return False
        # a class attribute that is a data descriptor (property ...) would bypass __dict__
        cls_attr = getattr(type(self), var.name, None)
        return not (cls_attr is not None and hasattr(cls_attr, "__set__"))

    def _build_getter(self, vrs, cls, conv, generic, cache: dict) -> Callable[[Any], list]:
        """A function of the instance returning the values of ``vrs`` (no reference to self
        is kept, so no reference cycle delays freeing the instance)."""
        key = tuple(vrs)
        vars_ = [self.vars[vr] for vr in key]
        if not all(isinstance(v, cls) for v in vars_) or not all(self._is_plain(v) for v in vars_):
            return lambda obj: generic(obj, key)     # pythonfmu's loop: its TypeError, its getters
        names = [v.name for v in vars_]
        if not all(n in self.__dict__ for n in names):
            # not (yet) an instance attribute: attribute access (class attribute, __getattr__)
            if len(names) == 1:
                name = names[0]
                fn = lambda obj: [conv(getattr(obj, name))]  # noqa: E731
            elif names:
                aget = attrgetter(*names)
                fn = lambda obj: list(map(conv, aget(obj)))  # noqa: E731
            else:
                fn = lambda obj: []  # noqa: E731
            cache[key] = fn
            return fn
        # plain instance attributes (no data descriptor on the class, see _is_plain):
        # reading __dict__ is what attribute access does, without the class look-up
        if not names:
            fn = lambda obj: []  # noqa: E731
        elif len(names) == 1:
            name = names[0]
            fn = lambda obj: [conv(obj.__dict__[name])]  # noqa: E731
        else:
            iget = itemgetter(*names)
            fn = lambda obj: list(map(conv, iget(obj.__dict__)))  # noqa: E731
        cache[key] = fn
        return fn

    def _build_setter(self, vrs, cls, cache: dict):
        key = tuple(vrs)
        vars_ = [self.vars[vr] for vr in key]
        ok = (all(isinstance(v, cls) for v in vars_) and all(self._is_plain(v) for v in vars_)
              and type(self).__setattr__ is object.__setattr__)
        names = tuple(v.name for v in vars_) if ok else False
        cache[key] = names
        return names

    def get_real(self, vrs):
        fn = self._get_real_fn(tuple(vrs))
        if fn is None:
            fn = self._build_getter(vrs, Real, float, Fmi2Slave.get_real, self._get_cache[Real])
        return fn(self)

    def get_integer(self, vrs):
        fn = self._get_int_fn(tuple(vrs))
        if fn is None:
            fn = self._build_getter(vrs, Integer, int, Fmi2Slave.get_integer, self._get_cache[Integer])
        return fn(self)

    def get_boolean(self, vrs):
        fn = self._get_bool_fn(tuple(vrs))
        if fn is None:
            fn = self._build_getter(vrs, Boolean, bool, Fmi2Slave.get_boolean, self._get_cache[Boolean])
        return fn(self)

    def get_string(self, vrs):
        fn = self._get_cache[String].get(tuple(vrs))
        if fn is None:
            fn = self._build_getter(vrs, String, str, Fmi2Slave.get_string, self._get_cache[String])
        return fn(self)

    def set_real(self, vrs, values):
        names = self._set_real_names(tuple(vrs))
        if names is None:
            names = self._build_setter(vrs, Real, self._set_cache[Real])
        if names is False:
            return Fmi2Slave.set_real(self, vrs, values)
        self.__dict__.update(zip(names, values))

    def set_integer(self, vrs, values):
        names = self._set_cache[Integer].get(tuple(vrs))
        if names is None:
            names = self._build_setter(vrs, Integer, self._set_cache[Integer])
        if names is False:
            return Fmi2Slave.set_integer(self, vrs, values)
        self.__dict__.update(zip(names, values))

    def set_boolean(self, vrs, values):
        names = self._set_cache[Boolean].get(tuple(vrs))
        if names is None:
            names = self._build_setter(vrs, Boolean, self._set_cache[Boolean])
        if names is False:
            return Fmi2Slave.set_boolean(self, vrs, values)
        self.__dict__.update(zip(names, values))

    def set_string(self, vrs, values):
        names = self._set_cache[String].get(tuple(vrs))
        if names is None:
            names = self._build_setter(vrs, String, self._set_cache[String])
        if names is False:
            return Fmi2Slave.set_string(self, vrs, values)
        self.__dict__.update(zip(names, values))

    # --------------------------------------------------------- FMU state
    def _get_fmu_state(self) -> dict:
        return {
            "variables": {v.name: v.getter() for v in self.vars.values()},
            "base": {"initialized": self._initialized, "t0_s": self._t0_s,
                     "n_steps": self._n_steps, "h_s": self._h_s, "failed": self._failed},
            "internal": self.get_internal_state() if self._initialized else None,
        }

    def _set_fmu_state(self, state: dict) -> None:
        by_name = {v.name: v for v in self.vars.values()}
        for name, value in state["variables"].items():
            var = by_name[name]
            if var.setter is not None:
                var.setter(value)
            else:
                setattr(self, name, value)
        b = state["base"]
        self._t0_s, self._n_steps, self._h_s = b["t0_s"], b["n_steps"], b["h_s"]
        self._failed = b["failed"]
        if b["initialized"]:
            # rebuild the core from the restored parameters (they may differ from
            # the ones this instance was initialized with), then restore its state
            self.on_initialize()
            self.set_internal_state(state["internal"])
        self._initialized = b["initialized"]

    @staticmethod
    def _fmu_state_to_bytes(state: dict) -> bytes:
        return json.dumps(state, allow_nan=True).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict:
        return json.loads(state.decode("utf-8"))

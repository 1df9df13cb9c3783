"""Scenarios: what to fly, with which sensors, faults, filter and seed.

A scenario is a built-in name (``paper-s1``, ``paper-s2``, ...) or a TOML file::

    base = "paper-s2"            # optional: start from a built-in scenario
    name = "my-flight"
    stop_time_s = 60.0
    seed = 7
    noise_profile = "paper"      # "paper" | "mems" | "realistic" (docs/sensors.md)
    trajectory = "helix"         # "helix" | "hover"
    feedback = "estimate"        # controller flies on "estimate" | "truth"
    estimator_mode = "ftcekf"    # "cekf1" (Scenario 1) | "ftcekf" (Scenario 2)
    q_preset = "optimized"       # "not_optimized" | "optimized" (Table 5)
    r_preset = "auto"            # "auto" | "table5" | "matched" | "custom" (R1..R4 in [parameters.FTCEKF]);
                                 # auto: custom if R1..R4 are set, table5 for "paper", matched otherwise
    detector_mode = "nis"        # "nis" | "paper"
    estimator_preset = "auto"    # "auto" | "paper" | "robust" (FTCEKF.fmu's preset; auto: paper on
                                 # the paper noise profile and plant, robust everywhere else)
    airframe = "off"             # the true plant: "off" (eqs. 1-4) | "recommended" (docs/airframe.md)
    [fault]
    sensor = "gyro"              # "gyro" | "mag" | "gps_pos" | "gps_vel" | "gps" | "none"
    mode = "zero"                # see sensors_fmu.faults
    axes = "xyz"
    time_s = 30.0
    [parameters.SMC]             # raw FMU parameter overrides, by instance
    k_phi = 40.0

Several faults: ``[[fault]]`` tables instead of the one ``[fault]`` table, in onset
order or not (they are applied in the order written)::

    [[fault]]
    sensor = "gyro"
    mode = "zero"
    time_s = 30.0
    [[fault]]
    sensor = "mag"
    mode = "stuck"
    time_s = 60.0

``sensor = "gps"`` is the whole GPS receiver: position and velocity fail together
(two faults of the Sensors FMU, ``gps_pos`` and ``gps_vel``, with the same settings).
The first fault goes to the Sensors FMU's ``fault_*`` parameters, the others to its
``extra_faults`` (a JSON list).

Unknown keys, wrong types and bad values are reported with the key's name.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from estimator_fmu.config import PROCESS_AIRFRAME, Q_PRESETS
from estimator_fmu.delay import JACOBI_LATENCY_STEPS
from estimator_fmu.options import PRESET_NAMES
from estimator_fmu.presets import gps_latency_steps, preset_overrides
from plant_fmu.airframe import NO_AIRFRAME, RECOMMENDED

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ScenarioError(ValueError):
    """A scenario name, file or value is invalid (exit code 2)."""


def read_toml(path, what: str, error: type[Exception]) -> dict:
    """Parse the TOML file ``path``; a missing or malformed file raises ``error``
    with a message starting ``"<what> <path>: "``."""
    p = Path(path)
    if not p.exists():
        raise error(f"{what} {path}: no such file")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {path}: malformed TOML: {exc}") from None


#: Sensors a scenario fault may name: the Sensors FMU's four, the whole GPS receiver, or none.
FAULT_SENSORS = ("mag", "gyro", "gps_pos", "gps_vel", "gps", "none")


@dataclass(frozen=True)
class FaultConfig:
    """One injected sensor fault.

    ``time_s`` [s] is the onset; ``magnitude`` is in the sensor's unit (uT, rad/s, m,
    m/s; per second for ``drift``; a std factor for ``noise``); ``probability`` is the
    per-sample dropout probability of ``intermittent``.  ``sensor = "gps"`` is the
    whole GPS receiver (position and velocity)."""
    sensor: str = "gyro"
    mode: str = "zero"
    axes: str = "xyz"
    time_s: float = 30.0
    magnitude: float = 0.0
    probability: float = 0.5

    @property
    def active(self) -> bool:
        return self.sensor != "none" and self.mode != "none"

    def sensor_faults(self) -> list["FaultConfig"]:
        """The faults of the Sensors FMU's own sensors (``gps`` -> ``gps_pos`` + ``gps_vel``)."""
        if self.sensor == "gps":
            return [replace(self, sensor="gps_pos"), replace(self, sensor="gps_vel")]
        return [self]

    def fmu_dict(self) -> dict:
        """One ``extra_faults`` entry of the Sensors FMU."""
        return {"sensor": self.sensor, "mode": self.mode, "axes": self.axes, "time_s": float(self.time_s),
                "magnitude": float(self.magnitude), "probability": float(self.probability)}


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    stop_time_s: float = 200.0
    step_size_s: float = 0.01
    seed: int = 1
    noise_profile: str = "paper"
    gyro_model: str = "body"
    gps_rate_hz: float = 0.0          # 0: the noise profile's rate (paper 100, mems 10, realistic 5 Hz)
    trajectory: str = "helix"
    feedback: str = "estimate"
    estimator_mode: str = "ftcekf"
    q_preset: str = "not_optimized"
    r_preset: str = "auto"            # estimator_fmu.config.resolve_r
    detector_mode: str = "nis"
    algorithm: str = "gauss-seidel"
    #: FTCEKF.fmu's named setting (estimator_fmu.options): "auto" = "paper" on the paper noise
    #: profile and plant (the paper's scenarios), "robust" everywhere else
    estimator_preset: str = "auto"
    #: the true plant's airframe effects (docs/airframe.md): "off" or "recommended".  The vehicle
    #: is then known: with the robust preset the estimator's process model takes its coefficients
    #: (process_*) and the SMC its motor lag, unless [parameters] sets them
    airframe: str = "off"
    fault: FaultConfig = FaultConfig()
    extra_faults: tuple = ()          # more FaultConfig after ``fault`` ([[fault]] tables)
    parameters: dict = field(default_factory=dict)

    @property
    def faults(self) -> tuple[FaultConfig, ...]:
        """Every fault of the scenario, in the order written (``fault`` first)."""
        return (self.fault,) + tuple(self.extra_faults)

    @property
    def fault_time_s(self) -> float | None:
        """The earliest onset of an active fault [s], None without one."""
        onsets = [f.time_s for f in self.faults if f.active]
        return min(onsets) if onsets else None

    def validate(self) -> "Scenario":
        choices = {
            "noise_profile": ("paper", "mems", "realistic"),
            "gyro_model": ("body", "euler"),
            "trajectory": ("helix", "hover"),
            "feedback": ("estimate", "truth"),
            "estimator_mode": ("cekf1", "ftcekf"),
            "q_preset": ("not_optimized", "optimized"),
            "r_preset": ("auto", "table5", "matched", "custom"),
            "detector_mode": ("nis", "paper"),
            "algorithm": ("gauss-seidel", "jacobi"),
            "estimator_preset": PRESET_NAMES,
            "airframe": ("off", "recommended"),
        }
        for key, allowed in choices.items():
            v = getattr(self, key)
            if v not in allowed:
                raise ScenarioError(f"scenario {self.name!r}: {key} = {v!r}, allowed: {', '.join(allowed)}")
        if not (isinstance(self.gps_rate_hz, (int, float)) and math.isfinite(self.gps_rate_hz)
                and self.gps_rate_hz >= 0):
            raise ScenarioError(f"scenario {self.name!r}: gps_rate_hz = {self.gps_rate_hz!r}, must be >= 0 "
                                "(0 = the noise profile's rate)")
        for key in ("stop_time_s", "step_size_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ScenarioError(f"scenario {self.name!r}: {key} = {v!r}, must be a number > 0")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ScenarioError(f"scenario {self.name!r}: seed = {self.seed!r}, must be an integer >= 0")
        if not isinstance(self.parameters, dict) or not all(isinstance(v, dict) for v in self.parameters.values()):
            raise ScenarioError(f"scenario {self.name!r}: [parameters] must hold one table per FMU instance")
        for i, f in enumerate(self.faults):
            where = "fault" if not self.extra_faults else f"fault[{i}]"
            if not isinstance(f, FaultConfig):
                raise ScenarioError(f"scenario {self.name!r}: {where} must be a fault table")
            if f.sensor not in FAULT_SENSORS:
                raise ScenarioError(f"scenario {self.name!r}: {where}.sensor = {f.sensor!r}, allowed: "
                                    f"{', '.join(FAULT_SENSORS)}")
            if not (isinstance(f.time_s, (int, float)) and math.isfinite(f.time_s) and f.time_s >= 0):
                raise ScenarioError(f"scenario {self.name!r}: {where}.time_s = {f.time_s!r}, must be >= 0")
        return self

    @property
    def resolved_estimator_preset(self) -> str:
        """``estimator_preset`` with auto decided: paper on the paper noise profile and plant, robust
        otherwise (other sensors, a calibrated custom profile among them, or an airframe)."""
        if self.estimator_preset != "auto":
            return self.estimator_preset
        # the sensors flown: a [parameters.Sensors] profile (a calibration file's "custom") counts
        sensors = self.parameters.get("Sensors", {}).get("noise_profile", self.noise_profile)
        return "paper" if sensors == "paper" and self.airframe == "off" else "robust"

    def airframe_values(self) -> dict[str, float]:
        """The true plant's airframe coefficients (Quadrotor.fmu's parameters; {} for "off")."""
        if self.airframe == "off":
            return {}
        from dataclasses import asdict
        return {k: float(v) for k, v in asdict(replace(NO_AIRFRAME, **RECOMMENDED)).items()}

    def preset_overrides(self) -> dict[str, Any]:
        """FTCEKF parameters this scenario flies at a value other than its preset's (the
        preset and the vehicle and sensor context it derives from left out)."""
        return preset_overrides(self.resolved_estimator_preset, self.fmu_parameters()["FTCEKF"])

    def fmu_parameters(self) -> dict[str, dict[str, Any]]:
        """FMU parameters per instance (the .ssv content)."""
        sensor_faults = [g for f in self.faults if f.active for g in f.sensor_faults()]
        if sensor_faults:
            f, extra = sensor_faults[0], sensor_faults[1:]
        else:                   # "no fault": the Sensors FMU spells it fault_mode = "none"
            f, extra = replace(self.fault, sensor="gyro", mode="none"), []
        p = {
            "Quadrotor": {},
            "Sensors": {
                "noise_profile": self.noise_profile, "gyro_model": self.gyro_model,
                "gps_rate_hz": float(self.gps_rate_hz), "seed": int(self.seed),
                "fault_sensor": f.sensor, "fault_mode": f.mode, "fault_axes": f.axes,
                "fault_time_s": float(f.time_s), "fault_magnitude": float(f.magnitude),
                "fault_probability": float(f.probability), "step_size_s": float(self.step_size_s),
                **({"extra_faults": json.dumps([g.fmu_dict() for g in extra])} if extra else {}),
            },
            "FTCEKF": {
                "mode": self.estimator_mode, "q_preset": self.q_preset,
                "r_preset": self.r_preset, "noise_profile": self.noise_profile,
                # a Jacobi host delivers every reading JACOBI_LATENCY_STEPS periods late: fused
                # at its time of validity (estimator_fmu.delay); the exported .ssp carries it
                **({"latency_imu_steps": JACOBI_LATENCY_STEPS, "latency_gps_steps": JACOBI_LATENCY_STEPS}
                   if self.algorithm == "jacobi" else {}),
                "detector_mode": self.detector_mode, "gyro_model": self.gyro_model,
                "step_size_s": float(self.step_size_s),
            },
            "SMC": {"trajectory": self.trajectory, "step_size_s": float(self.step_size_s)},
        }
        est = p["FTCEKF"]
        preset = self.resolved_estimator_preset
        est["preset"] = preset
        if self.q_preset == "not_optimized" and preset == "robust":
            del est["q_preset"]             # the start value: the robust preset's Q (q_preset custom) applies
        if preset == "robust" and self.algorithm == "jacobi":
            # the receiver's own latency on top of the co-simulation's period (the preset's derivation)
            est["latency_gps_steps"] = JACOBI_LATENCY_STEPS + gps_latency_steps(self.noise_profile, self.step_size_s)
        af = self.airframe_values()
        if af:
            p["Quadrotor"].update(af)
            if preset == "robust":
                # the vehicle is known: the process model takes its coefficients, and the SMC its
                # motor lag (SMCConfig.motor_lag_s), the pair the campaigns flew; the lag-aware law
                # on the paper's estimator, which does not model the lag, left the envelope at 0.12 s
                est.update({n: af[n[len("process_"):]] for n in PROCESS_AIRFRAME})
                if af["tau_motor_s"] > 0.0:
                    p["SMC"]["motor_lag"] = af["tau_motor_s"]
        for inst, values in self.parameters.items():
            if inst not in p:
                raise ScenarioError(f"scenario {self.name!r}: [parameters.{inst}]: no FMU instance "
                                    f"{inst!r}; instances: {', '.join(p)}")
            p[inst] = {**p[inst], **values}
        return p


BUILTIN: dict[str, Scenario] = {
    "paper-s1": Scenario(
        name="paper-s1",
        description="Paper Scenario 1: CEKF1 only, Table 5 not-optimized Q, gyro total failure at 30 s",
        estimator_mode="cekf1", q_preset="not_optimized"),
    "paper-s2": Scenario(
        name="paper-s2",
        description="Paper Scenario 2: FTCEKF, Table 5 not-optimized Q, gyro total failure at 30 s",
        estimator_mode="ftcekf", q_preset="not_optimized"),
    "paper-s1-opt": Scenario(
        name="paper-s1-opt",
        description="Scenario 1 with the paper's GWO-optimized Q (Table 5)",
        estimator_mode="cekf1", q_preset="optimized"),
    "paper-s2-opt": Scenario(
        name="paper-s2-opt",
        description="Scenario 2 with the paper's GWO-optimized Q (Table 5)",
        estimator_mode="ftcekf", q_preset="optimized"),
    # The paper's R2 = 0.05 (rad/s)^2 (12.8 deg/s) gives the gyro so little weight
    # that CEKF1 survives its failure.  A gyro that is trusted (here a 0.03 rad/s
    # = 1.7 deg/s noise gyro with R2 matched to it) makes CEKF1 diverge after
    # the failure as the paper describes, while FTCEKF keeps flying.
    "gyro-trust-s1": Scenario(
        name="gyro-trust-s1",
        description="Scenario 1 with a gyro-trusting filter: gyro noise 0.03 rad/s, R2 = 9e-4 (rad/s)^2",
        estimator_mode="cekf1", q_preset="not_optimized",
        parameters={"Sensors": {"noise_profile": "custom", "sigma_gyro_rad_s": 0.03},
                    "FTCEKF": {"R2": 9e-4}}),
    "gyro-trust-s2": Scenario(
        name="gyro-trust-s2",
        description="Scenario 2 with a gyro-trusting filter: gyro noise 0.03 rad/s, R2 = 9e-4 (rad/s)^2",
        estimator_mode="ftcekf", q_preset="not_optimized",
        parameters={"Sensors": {"noise_profile": "custom", "sigma_gyro_rad_s": 0.03},
                    "FTCEKF": {"R2": 9e-4}}),
    # CEKF2 has no gyro: its rates are the model's, and Table 5's Q2 lets them random-walk into
    # the rotation about the Earth's field that the magnetometer cannot see.  Its own, smaller
    # rate noise from 3 s on (Q2 / 100) keeps it on the model (docs/campaigns.md, 74-76).
    "cekf2-rate-s2": Scenario(
        name="cekf2-rate-s2",
        description="Scenario 2 with CEKF2's own rate process noise Q2_cekf2 = Q2 / 100 = 6.72e-9 (rad/s)^2 "
                    "per step from 3 s on",
        estimator_mode="ftcekf", q_preset="not_optimized",
        parameters={"FTCEKF": {"Q2_cekf2": Q_PRESETS["not_optimized"][1] / 100.0}}),
    "nominal": Scenario(
        name="nominal", description="FTCEKF, helix, no fault",
        fault=FaultConfig(sensor="none", mode="none")),
    "truth-feedback": Scenario(
        name="truth-feedback", description="Controller on the true state (closed-loop check), no fault",
        feedback="truth", fault=FaultConfig(sensor="none", mode="none")),
}

# The paper's scenarios and their variants fly the paper preset whatever their sensors (the
# gyro-trusting ones give Sensors.fmu a custom gyro, which auto would fly robust)
BUILTIN = {name: replace(scn, estimator_preset="paper") for name, scn in BUILTIN.items()}

_SCALAR_KEYS = {f.name: f.type for f in fields(Scenario) if f.name not in ("fault", "extra_faults", "parameters")}
_FAULT_KEYS = {f.name for f in fields(FaultConfig)}


def _fault(base: FaultConfig, value, where: str) -> FaultConfig:
    if not isinstance(value, dict):
        raise ScenarioError(f"{where} must be a table")
    for fk in value:
        if fk not in _FAULT_KEYS:
            raise ScenarioError(f"{where}: unknown key {fk}; allowed: {', '.join(sorted(_FAULT_KEYS))}")
    return replace(base, **value)


def _merge(base: Scenario, raw: dict, where: str) -> Scenario:
    raw = dict(raw)
    raw.pop("base", None)
    changes: dict[str, Any] = {}
    for key, value in raw.items():
        if key == "fault":
            if isinstance(value, dict):      # one [fault] table: changes the base's first fault
                changes["fault"] = _fault(base.fault, value, f"{where}: fault")
            elif isinstance(value, list) and value:   # [[fault]] tables: replace every fault
                faults = [_fault(FaultConfig(), v, f"{where}: fault[{i}]") for i, v in enumerate(value)]
                changes["fault"], changes["extra_faults"] = faults[0], tuple(faults[1:])
            else:
                raise ScenarioError(f"{where}: fault must be one [fault] table or non-empty [[fault]] tables")
        elif key == "parameters":
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: [parameters] must be a table of tables")
            merged = {k: dict(v) for k, v in base.parameters.items()}
            for inst, vals in value.items():
                if not isinstance(vals, dict):
                    raise ScenarioError(f"{where}: [parameters.{inst}] must be a table")
                merged.setdefault(inst, {}).update(vals)
            changes["parameters"] = merged
        elif key in _SCALAR_KEYS:
            expected = type(getattr(base, key))
            if expected is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
                raise ScenarioError(f"{where}: {key} = {value!r} has type {type(value).__name__}, "
                                    f"expected {expected.__name__}")
            changes[key] = value
        else:
            raise ScenarioError(f"{where}: unknown key {key!r}; allowed: "
                                f"{', '.join(sorted(list(_SCALAR_KEYS) + ['fault', 'parameters', 'base']))}")
    return replace(base, **changes).validate()


def load_scenario(spec: str, overrides: dict | None = None) -> Scenario:
    """A built-in scenario name or a TOML file path, with optional overrides."""
    if spec in BUILTIN:
        scn = BUILTIN[spec]
    elif spec.endswith(".toml") or Path(spec).exists():
        p = Path(spec)
        raw = read_toml(spec, "scenario file", ScenarioError)
        base_name = raw.get("base", "paper-s2")
        if base_name not in BUILTIN:
            raise ScenarioError(f"scenario file {spec}: base = {base_name!r} is not a built-in scenario "
                                f"({', '.join(BUILTIN)})")
        raw.setdefault("name", p.stem)
        # the built-in scenarios name the paper preset (the paper's flights); a file flies its own
        # sensors and vehicle: auto unless it names one
        raw.setdefault("estimator_preset", "auto")
        scn = _merge(BUILTIN[base_name], raw, f"scenario file {spec}")
    else:
        raise ScenarioError(f"unknown scenario {spec!r}: use one of {', '.join(BUILTIN)} or a .toml file")
    if overrides:
        scn = _merge(scn, overrides, f"scenario {scn.name!r}")
    return scn.validate()


def scenario_to_dict(s: Scenario) -> dict:
    d = {f.name: getattr(s, f.name) for f in fields(s) if f.name not in ("fault", "parameters")}
    d["fault"] = {f.name: getattr(s.fault, f.name) for f in fields(s.fault)}
    if s.extra_faults:
        d["extra_faults"] = [{f.name: getattr(g, f.name) for f in fields(g)} for g in s.extra_faults]
    d["parameters"] = s.parameters
    return d


def apply_tuned(scn: Scenario, path: str | Path) -> Scenario:
    """Merge a tuned-parameter file (``[parameters.<Instance>]`` tables, as written
    by ``ftcekf tune``) into a scenario."""
    p = Path(path)
    raw = read_toml(p, "tuned file", ScenarioError)
    extra = set(raw) - {"parameters", "meta"}
    if extra:
        raise ScenarioError(f"tuned file {p}: unknown top-level keys {sorted(extra)}; "
                            "expected [parameters.<Instance>] tables")
    return _merge(scn, {"parameters": raw.get("parameters", {})}, f"tuned file {p}")

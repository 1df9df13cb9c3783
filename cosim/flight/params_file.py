"""Parameter files: ``ftcekf run --params FILE`` and ``ftcekf estimate --params FILE``.

A parameter file is TOML with FMU parameters per instance, as ``ftcekf calibrate``
writes them (docs/sensors.md)::

    [parameters.Sensors]          # Sensors.fmu parameters
    noise_profile = "custom"
    sigma_gyro_rad_s = 8.7e-4
    gyro_bias_x_rad_s = 3.5e-3
    [parameters.FTCEKF]           # FTCEKF.fmu parameters
    R2 = 7.6e-7

plus informational tables that are not read (``[meta]``, ``[gyro]``, ``[mag]``,
``[gps]``).  ``ftcekf run`` applies every table to its instance (after the
scenario's own ``[parameters]``); ``ftcekf estimate`` applies ``[parameters.FTCEKF]``
(before ``--set``) and ignores the Sensors table, which has no FMU there.

Every name is checked against the FMU's parameters, every value's type against the
variable's; errors name the file, the table and the key.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from cosim.flight.scenarios import Scenario, ScenarioError, _merge, read_toml

#: Instances a parameter file may set.
PARAM_INSTANCES: tuple[str, ...] = ("Sensors", "FTCEKF")
#: Top-level tables that are for the reader only.
INFO_TABLES: tuple[str, ...] = ("meta", "gyro", "mag", "gps")


@lru_cache(maxsize=None)
def fmu_parameters(instance: str) -> dict[str, str]:
    """``{name: type}`` ("Real", "Integer", "Boolean", "String") of the parameters of the
    FMU behind ``instance`` (read from its slave class)."""
    if instance == "Sensors":
        from sensors_fmu.slave import Sensors as cls
    elif instance == "FTCEKF":
        from estimator_fmu.slave import FTCEKF as cls
    else:
        raise KeyError(instance)
    slave = cls(instance_name=instance)
    return {v.name: type(v).__name__ for v in slave.vars.values() if v.causality.name == "parameter"}


def _check_value(where: str, value, kind: str):
    ok = {"Real": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
          "Integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
          "Boolean": lambda v: isinstance(v, bool),
          "String": lambda v: isinstance(v, str)}[kind]
    if not ok(value):
        raise ScenarioError(f"{where} = {value!r}: must be a {kind}")
    return float(value) if kind == "Real" else value


def read_params_file(path) -> dict[str, dict]:
    """The ``[parameters.<Instance>]`` tables of a parameter file, checked.

    Raises
    ------
    ScenarioError
        Missing or malformed file, unknown top-level key or instance, unknown
        parameter, wrong value type; the message names the file and the key.
    """
    p = Path(path)
    raw = read_toml(p, "params file", ScenarioError)
    extra = sorted(set(raw) - {"parameters", *INFO_TABLES})
    if extra:
        raise ScenarioError(f"params file {p}: unknown top-level key(s) {', '.join(extra)}; expected "
                            f"[parameters.<Instance>] tables (and {', '.join(INFO_TABLES)} for reference)")
    params = raw.get("parameters", {})
    if not isinstance(params, dict) or not params:
        raise ScenarioError(f"params file {p}: no [parameters.<Instance>] table "
                            f"(instances: {', '.join(PARAM_INSTANCES)})")
    out: dict[str, dict] = {}
    for inst, values in params.items():
        if inst not in PARAM_INSTANCES or not isinstance(values, dict):
            raise ScenarioError(f"params file {p}: [parameters.{inst}]: not a table of an instance "
                                f"this file may set ({', '.join(PARAM_INSTANCES)})")
        known = fmu_parameters(inst)
        checked = {}
        for name, value in values.items():
            if name not in known:
                raise ScenarioError(f"params file {p}: [parameters.{inst}] {name}: {inst}.fmu has no "
                                    f"such parameter")
            checked[name] = _check_value(f"params file {p}: [parameters.{inst}] {name}", value, known[name])
        out[inst] = checked
    return out


def file_preset(path) -> str | None:
    """The estimator preset a parameter file completes (``[meta] estimator_preset``, as
    ``ftcekf calibrate`` writes it), None if it names none."""
    meta = read_toml(Path(path), "params file", ScenarioError).get("meta", {})
    preset = meta.get("estimator_preset") if isinstance(meta, dict) else None
    if preset is not None and preset not in ("auto", "paper", "robust"):
        raise ScenarioError(f"params file {path}: [meta] estimator_preset = {preset!r}, allowed: auto, paper, robust")
    return preset


def apply_params(scn: Scenario, path) -> Scenario:
    """The scenario with the parameter file's tables merged into its ``[parameters]``, flown
    with the estimator preset the file completes if it names one (a calibration of real sensors
    completes ``robust``; ``path`` None: the scenario unchanged)."""
    if path is None:
        return scn
    changes: dict = {"parameters": read_params_file(path)}
    preset = file_preset(path)
    if preset is not None:
        changes["estimator_preset"] = preset
    return _merge(scn, changes, f"params file {path}")


def estimator_params(path) -> dict:
    """The parameter file's ``[parameters.FTCEKF]`` table (``path`` None: ``{}``)."""
    if path is None:
        return {}
    return dict(read_params_file(path).get("FTCEKF", {}))

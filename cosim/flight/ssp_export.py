"""The co-simulation system as an SSP 1.0 archive (.ssp): export, read, run.

Archive layout written by :func:`export_ssp`::

    SystemStructure.ssd          the four components, every connection, the
                                 stepping annotation, DefaultExperiment (the
                                 scenario's stop time); on each component a
                                 ParameterBinding with its inline ParameterSet:
                                 one ssv:Parameter per FMU parameter of the
                                 scenario, named by the variable alone
    resources/Quadrotor.fmu, resources/Sensors.fmu, resources/FTCEKF.fmu, resources/SMC.fmu

Archives written before issue 32 bound one system-level resources/parameters.ssv with
``Instance.variable`` names instead; they are still read (``parameters_on="system"``
writes one).  libcosim (libcosimpy ``CosimExecution.from_ssp_file``) applies the
component-level sets and ignores the system-level one.  FMPy (0.3.x) reads both with
``fmpy.ssp.ssd.read_ssd``, but its ``simulate_ssp`` applies neither: it sets only a
``parameter_set`` passed to it (``Instance.variable`` names) and cannot set String
parameters, which the fault and noise settings of Sensors.fmu are; docs/estimator-fmu.md.

Every component also lists its bound parameters as connectors of kind
"parameter", so SSP tools that only look at connectors see them.  The scenario
metadata that is not an FMU parameter (name, description, fault time for the
metrics) travels in an ``org.ftcekf.scenario`` annotation; the values that
reach the FMUs are those of the .ssv, nothing else.

:func:`run_ssp` (``ftcekf run system.ssp``) reads the archive back after the
zip-slip checks of :mod:`cosim.fmi.archive`, runs the master on the FMUs inside it
with the .ssv values and writes the same results.csv / summary.json as a
built-in scenario run.  Unlike the SSP default ("unknown names are ignored"), a
parameter that names no component or no FMU variable is an error.
"""
from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field, fields, replace
from pathlib import Path, PurePosixPath
from typing import Any, Optional
from xml.etree import ElementTree as ET

from cosim.fmi.archive import ArchiveError, atomic_write_bytes, cached_folder, copy_member, file_digest, read_member
from cosim.flight.scenarios import FaultConfig, Scenario, ScenarioError, scenario_to_dict
from cosim.fmi.system import (NS, ORDER_ANNOTATION, Component, Connector, SystemDescription, SystemError_,
                          _q, parse_ssd, to_ssd_xml)

SSV_MEMBER = "resources/parameters.ssv"
_SSP_CACHE = "ssp-v1"          # the FMUs of an .ssp, per SHA-256 of the archive
SCENARIO_ANNOTATION = "org.ftcekf.scenario"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"


class SspError(ValueError):
    """An .ssp archive or its parameter set is malformed (exit code 2)."""


@dataclass(frozen=True)
class SspScenario(Scenario):
    """A scenario read from an .ssp: its FMU parameters are exactly the .ssv's."""

    ssv: dict = field(default_factory=dict)
    source: str = ""

    def fmu_parameters(self) -> dict[str, dict[str, Any]]:
        return {inst: dict(vals) for inst, vals in self.ssv.items()}


# ------------------------------------------------------------------ values
def _xs_double(v: float) -> str:
    v = float(v)
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "INF" if v > 0 else "-INF"
    return repr(v)


def _from_xs_double(text: str, where: str) -> float:
    t = text.strip()
    special = {"NaN": math.nan, "INF": math.inf, "-INF": -math.inf, "+INF": math.inf}
    if t in special:
        return special[t]
    try:
        return float(t)
    except ValueError:
        raise SspError(f"{where}: Real value {text!r} is not a number") from None


def fmu_parameter_types(fmu_dir: Path, names) -> dict[str, dict[str, tuple[str, Optional[str]]]]:
    """{instance-FMU name: {parameter: (type, unit)}} read from the model descriptions."""
    from fmpy import read_model_description
    out = {}
    for n in names:
        p = Path(fmu_dir) / f"{n}.fmu"
        if not p.exists():
            raise SspError(f"{p}: no such FMU (run `ftcekf build`)")
        md = read_model_description(str(p))
        out[n] = {v.name: (v.type, v.unit) for v in md.modelVariables if v.causality == "parameter"}
    return out


def parameter_set_xml(parameters: dict[str, dict[str, Any]],
                      types: dict[str, dict[str, tuple[str, Optional[str]]]],
                      name: str = "parameters") -> bytes:
    """SSP 1.0 ParameterValues (.ssv) bytes: one ssv:Parameter per value, named
    ``Instance.variable`` (a system-level parameter set; the archives of before issue 32).

    ``types`` maps each instance to {parameter: (FMI type, unit)}; a parameter
    the FMU does not have, or a value of the wrong type, raises SspError.
    """
    root = parameter_set_element(parameters, types, name)
    ET.indent(root)
    buf = io.BytesIO()
    ET.ElementTree(root).write(buf, encoding="utf-8", xml_declaration=True)
    return buf.getvalue()


def parameter_set_element(parameters: dict[str, dict[str, Any]],
                          types: dict[str, dict[str, tuple[str, Optional[str]]]],
                          name: str = "parameters", prefixed: bool = True) -> ET.Element:
    """The ssv:ParameterSet element of :func:`parameter_set_xml`; ``prefixed`` False names
    the parameters by their variable alone (one component's set, bound on that component)."""
    from fmi_support.slave_base import UNIT_BASES
    for pre, uri in NS.items():
        ET.register_namespace(pre, uri)
    if not prefixed and len(parameters) > 1:
        raise SspError(f"parameter set {name}: unprefixed names need one component, got {', '.join(parameters)}")
    root = ET.Element(_q("ssv:ParameterSet"), {"version": "1.0", "name": name,
                                                "generationTool": "ftcekf-cosim"})
    params = ET.SubElement(root, _q("ssv:Parameters"))
    units = set()
    for inst, values in parameters.items():
        known = types.get(inst)
        if known is None:
            raise SspError(f"parameter set: no FMU instance {inst!r}; instances: {', '.join(types)}")
        for var, value in values.items():
            if var not in known:
                raise SspError(f"parameter {inst}.{var}: the FMU has no such parameter; "
                               f"parameters: {', '.join(known)}")
            typ, unit = known[var]
            pe = ET.SubElement(params, _q("ssv:Parameter"), {"name": f"{inst}.{var}" if prefixed else var})
            where = f"parameter {inst}.{var}"
            if typ == "Real":
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise SspError(f"{where} is a Real, got {value!r}")
                attrs = {"value": _xs_double(value)}
                if unit:
                    attrs["unit"] = unit
                    units.add(unit)
                ET.SubElement(pe, _q("ssv:Real"), attrs)
            elif typ == "Integer":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
                    raise SspError(f"{where} is an Integer, got {value!r}")
                ET.SubElement(pe, _q("ssv:Integer"), {"value": str(int(value))})
            elif typ == "Boolean":
                if not isinstance(value, (bool, int)):
                    raise SspError(f"{where} is a Boolean, got {value!r}")
                ET.SubElement(pe, _q("ssv:Boolean"), {"value": "true" if value else "false"})
            elif typ == "String":
                if not isinstance(value, str):
                    raise SspError(f"{where} is a String, got {value!r}")
                ET.SubElement(pe, _q("ssv:String"), {"value": value})
            else:
                raise SspError(f"{where}: FMI type {typ} is not supported")
    if units:
        ue = ET.SubElement(root, _q("ssv:Units"))
        for u in sorted(units):
            un = ET.SubElement(ue, _q("ssc:Unit"), {"name": u})
            ET.SubElement(un, _q("ssc:BaseUnit"), {k: str(v) for k, v in UNIT_BASES.get(u, {}).items()})
    return root


def parse_parameter_set(data: bytes, where: str, prefix: str = "") -> list[tuple[str, Any]]:
    """(name, value) pairs of an ssv:ParameterSet, typed by their ssv element."""
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise SspError(f"{where}: not well-formed XML: {exc}") from None
    if root.tag != _q("ssv:ParameterSet"):
        raise SspError(f"{where}: root element is {root.tag}, expected ssv:ParameterSet")
    return _parameters_of(root, where, prefix)


def _parameters_of(pset: ET.Element, where: str, prefix: str) -> list[tuple[str, Any]]:
    out = []
    for p in pset.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        if not name:
            raise SspError(f"{where}: an ssv:Parameter has no name")
        if prefix and name.startswith(prefix):
            name = name[len(prefix):]
        what = f"{where}: parameter {name}"
        value: Any = None
        for typ in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
            e = p.find(f"ssv:{typ}", NS)
            if e is None:
                continue
            text = e.get("value")
            if text is None:
                raise SspError(f"{what}: ssv:{typ} has no value attribute")
            if typ == "Real":
                value = _from_xs_double(text, what)
            elif typ == "Integer":
                try:
                    value = int(text.strip())
                except ValueError:
                    raise SspError(f"{what}: Integer value {text!r} is not an integer") from None
            elif typ == "Boolean":
                t = text.strip()
                if t not in ("true", "false", "1", "0"):
                    raise SspError(f"{what}: Boolean value {text!r} must be true/false/1/0")
                value = t in ("true", "1")
            elif typ == "String":
                value = text
            else:
                raise SspError(f"{what}: ssv:{typ} values are not supported (Real, Integer, Boolean, String)")
            break
        else:
            raise SspError(f"{what}: no ssv:Real/Integer/Boolean/String value")
        out.append((name, value))
    return out


# ------------------------------------------------------------------ export
def _system_with_parameter_connectors(desc: SystemDescription, parameters, types) -> SystemDescription:
    comps = []
    for c in desc.components:
        extra = tuple(Connector(var, "parameter", types[c.name][var][0],
                                types[c.name][var][1] if types[c.name][var][0] == "Real" else None)
                      for var in parameters.get(c.name, {}))
        keep = tuple(k for k in c.connectors if k.kind != "parameter")
        comps.append(Component(c.name, c.source, keep + extra))
    return replace(desc, components=tuple(comps))


def ssd_xml(desc: SystemDescription, scn: Scenario, parameter_set: Optional[str] = None,
            component_sets: Optional[dict[str, ET.Element]] = None) -> bytes:
    """SystemStructure.ssd of an .ssp: cosim.fmi.system.to_ssd_xml plus the
    scenario's algorithm in the stepping annotation and the scenario annotation.

    ``component_sets`` {instance: ssv:ParameterSet} are bound on their component, inline
    (``ssd:Component/ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues``), the
    form libcosim and FMPy's reader take; ``parameter_set`` (a member name) binds a
    system-level set, as the archives of before issue 32 did."""
    raw = to_ssd_xml(desc, parameter_set=parameter_set)
    for pre, uri in NS.items():
        ET.register_namespace(pre, uri)
    root = ET.fromstring(raw)
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", NS):
        pset = (component_sets or {}).get(comp.get("name"))
        if pset is None:
            continue
        binding = ET.Element(_q("ssd:ParameterBindings"))
        values = ET.SubElement(ET.SubElement(binding, _q("ssd:ParameterBinding"), {"type": PARAMETER_SET_TYPE}),
                               _q("ssd:ParameterValues"))
        values.append(pset)
        # after the connectors (ssd:TElement: Connectors, ElementGeometry, ParameterBindings, ...)
        after = [i for i, e in enumerate(comp) if e.tag in (_q("ssd:Connectors"), _q("ssd:ElementGeometry"))]
        comp.insert(after[-1] + 1 if after else 0, binding)
    anns = root.find("ssd:System/ssd:Annotations", NS)
    for ann in anns.findall("ssc:Annotation", NS):
        if ann.get("type") == ORDER_ANNOTATION:
            ann.find("Stepping").set("algorithm", scn.algorithm)
    meta = {k: v for k, v in scenario_to_dict(scn).items() if k not in ("parameters", "ssv", "source")}
    se = ET.SubElement(ET.SubElement(anns, _q("ssc:Annotation"), {"type": SCENARIO_ANNOTATION}), "Scenario")
    se.text = json.dumps(meta, sort_keys=True)
    ET.indent(root)
    buf = io.BytesIO()
    ET.ElementTree(root).write(buf, encoding="utf-8", xml_declaration=True)
    return buf.getvalue()


def export_ssp(scn: Scenario, out: Path, fmu_dir: Path, system: SystemDescription | None = None,
               parameters_on: str = "components") -> Path:
    """Write ``out`` (.ssp) for scenario ``scn`` with the FMUs of ``fmu_dir``.

    ``parameters_on``: "components" (the default since issue 32) binds each component's
    parameters on that component, inline and unprefixed, which libcosim applies; "system"
    writes the layout of before, one system-level resources/parameters.ssv with
    ``Instance.variable`` names, which libcosim ignores (kept to test that such archives
    are still read)."""
    if parameters_on not in ("components", "system"):
        raise ValueError(f"parameters_on must be 'components' or 'system', got {parameters_on!r}")
    from cosim.flight.runner import system_for
    out = Path(out)
    if out.suffix != ".ssp":
        raise SspError(f"--out {out}: an SSP archive must end in .ssp")
    desc = replace(system_for(scn, system), start_time_s=0.0, stop_time_s=float(scn.stop_time_s),
                   step_size_s=float(scn.step_size_s))
    names = sorted({c.fmu_file[:-4] for c in desc.components})
    types = fmu_parameter_types(fmu_dir, names)
    by_inst = {c.name: types[c.fmu_file[:-4]] for c in desc.components}
    params = scn.fmu_parameters()
    desc = _system_with_parameter_connectors(desc, params, by_inst)
    if parameters_on == "components":
        sets = {inst: parameter_set_element({inst: vals}, by_inst, name=inst, prefixed=False)
                for inst, vals in params.items() if vals}
        ssd, ssv = ssd_xml(desc, scn, component_sets=sets), None
    else:
        ssd, ssv = ssd_xml(desc, scn, parameter_set=SSV_MEMBER), parameter_set_xml(params, by_inst, name=scn.name)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        if ssv is not None:
            zf.writestr(SSV_MEMBER, ssv)
        for src in sorted({c.source for c in desc.components}):
            fmu = Path(fmu_dir) / PurePosixPath(src).name
            if not fmu.exists():
                raise SspError(f"{fmu}: no such FMU (run `ftcekf build`)")
            zf.write(fmu, src)
    atomic_write_bytes(out, buf.getvalue())
    return out


# ------------------------------------------------------------------ read
@dataclass
class SspContents:
    """What an .ssp holds, with its FMUs extracted into ``fmu_dir``."""

    system: SystemDescription
    parameters: dict            # {instance: {variable: value}} from the parameter bindings
    scenario: SspScenario
    fmu_dir: Path
    algorithm: str = "gauss-seidel"


def _member_name(source: str, where: str) -> str:
    s = source.strip()
    if "://" in s or s.startswith(("file:", "/")) or (len(s) > 1 and s[1] == ":"):
        raise SspError(f"{where}: source {source!r} must be a relative path inside the archive")
    p = PurePosixPath(s)
    if ".." in p.parts:
        raise SspError(f"{where}: source {source!r} escapes the archive (refused)")
    return str(PurePosixPath(*[x for x in p.parts if x != "."]))


def _bindings(root: ET.Element, ssp: Path, desc: SystemDescription) -> dict:
    """{instance: {variable: value}} from system- and component-level ParameterBindings.

    System-level values take precedence over component-level ones (SSP 1.0)."""
    comp_names = {c.name for c in desc.components}
    system = root.find("ssd:System", NS)
    found: dict[str, dict[str, Any]] = {}

    def read_binding(b: ET.Element, where: str) -> list[tuple[str, Any]]:
        typ = b.get("type", PARAMETER_SET_TYPE)
        if typ != PARAMETER_SET_TYPE:
            raise SspError(f"{where}: ParameterBinding type {typ!r} is not supported ({PARAMETER_SET_TYPE})")
        if b.find("ssd:ParameterMapping", NS) is not None:
            raise SspError(f"{where}: ParameterMapping is not supported")
        prefix = b.get("prefix", "")
        src = b.get("source")
        if src:
            member = _member_name(src, where)
            return parse_parameter_set(read_member(ssp, member), f"{ssp}!{member}", prefix)
        inline = b.find("ssd:ParameterValues/ssv:ParameterSet", NS)
        if inline is None:
            raise SspError(f"{where}: ParameterBinding has neither a source nor inline ParameterValues")
        return _parameters_of(inline, f"{where} (inline)", prefix)

    for comp in system.findall("ssd:Elements/ssd:Component", NS):
        cname = comp.get("name")
        for b in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            for name, value in read_binding(b, f"{ssp}: component {cname}"):
                found.setdefault(cname, {})[name] = value
    for b in system.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        for name, value in read_binding(b, f"{ssp}: system {system.get('name')}"):
            inst, dot, var = name.partition(".")
            if not dot or not var:
                raise SspError(f"{ssp}: system parameter {name!r} must be named Instance.variable")
            if inst not in comp_names:
                raise SspError(f"{ssp}: parameter {name!r}: no component {inst!r}; components: "
                               f"{', '.join(sorted(comp_names))}")
            found.setdefault(inst, {})[var] = value
    return found


_INVERSE = {  # ssv parameter -> Scenario field (the inverse of Scenario.fmu_parameters)
    ("Sensors", "noise_profile"): "noise_profile", ("Sensors", "gyro_model"): "gyro_model",
    ("Sensors", "gps_rate_hz"): "gps_rate_hz", ("Sensors", "seed"): "seed",
    ("FTCEKF", "mode"): "estimator_mode", ("FTCEKF", "q_preset"): "q_preset",
    ("FTCEKF", "detector_mode"): "detector_mode", ("SMC", "trajectory"): "trajectory",
}
_INVERSE_FAULT = {"fault_sensor": "sensor", "fault_mode": "mode", "fault_axes": "axes",
                  "fault_time_s": "time_s", "fault_magnitude": "magnitude",
                  "fault_probability": "probability"}


def _feedback_of(desc: SystemDescription) -> str:
    from cosim.fmi.wiring import STATES
    feeds = {(c.start_element, c.start_connector, c.end_connector) for c in desc.connections
             if c.end_element == "SMC" and c.end_connector in STATES}
    return "truth" if feeds == {("Quadrotor", s, s) for s in STATES} else "estimate"


def _scenario_of(root: ET.Element, ssp: Path, desc: SystemDescription, params: dict,
                 algorithm: str) -> SspScenario:
    meta: dict = {}
    for ann in root.findall("ssd:System/ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") == SCENARIO_ANNOTATION:
            se = ann.find("Scenario")
            try:
                meta = json.loads(se.text or "{}") if se is not None else {}
            except json.JSONDecodeError as exc:
                raise SspError(f"{ssp}: {SCENARIO_ANNOTATION} annotation is not JSON: {exc}") from None
    allowed = {f.name for f in fields(Scenario)} - {"fault", "extra_faults", "parameters"}
    base = {k: v for k, v in meta.items() if k in allowed}
    fault_fields = {f.name for f in fields(FaultConfig)}
    fault = meta.get("fault") if isinstance(meta.get("fault"), dict) else {}
    fault = {k: v for k, v in fault.items() if k in fault_fields}
    extra = meta.get("extra_faults") or []
    if not isinstance(extra, list) or not all(isinstance(g, dict) for g in extra):
        raise SspError(f"{ssp}: {SCENARIO_ANNOTATION} annotation: extra_faults must be a list of fault tables")
    try:
        # the second and later [[fault]] tables, as FaultConfig like the first (issue 32, item 2)
        extra_faults = tuple(FaultConfig(**{k: v for k, v in g.items() if k in fault_fields}) for g in extra)
        scn = Scenario(**{"name": ssp.stem, **base}, fault=FaultConfig(**fault), extra_faults=extra_faults)
    except TypeError as exc:
        raise SspError(f"{ssp}: {SCENARIO_ANNOTATION} annotation: {exc}") from None
    # the .ssv is authoritative: refresh the fields it determines (if they are valid values)
    for (inst, var), fname in _INVERSE.items():
        if var in params.get(inst, {}):
            cand = replace(scn, **{fname: params[inst][var]})
            try:
                scn = cand.validate()
            except (ScenarioError, TypeError):
                pass
    f = scn.fault
    for var, fname in _INVERSE_FAULT.items():
        if var in params.get("Sensors", {}):
            f = replace(f, **{fname: params["Sensors"][var]})
    scn = replace(scn, fault=f, stop_time_s=desc.stop_time_s - desc.start_time_s,
                  step_size_s=desc.step_size_s, algorithm=algorithm, feedback=_feedback_of(desc))
    return SspScenario(**{fl.name: getattr(scn, fl.name) for fl in fields(Scenario)},
                       ssv=params, source=str(ssp))


def read_ssp(path: str | Path, workdir: Optional[Path] = None) -> SspContents:
    """Read an .ssp archive; its FMUs are copied into ``workdir/fmus``, or (``workdir``
    None) into the per-user cache, once per content digest of the archive
    (:func:`cosim.fmi.archive.cached_folder`: nothing is left in a temporary
    folder).  Every member is checked against the size limits of
    :mod:`cosim.fmi.archive` while it inflates.

    Raises
    ------
    SspError, ArchiveError, SystemError_
        Not a zip / unsafe member names (zip-slip), no SystemStructure.ssd, a
        component source missing from the archive, a malformed parameter set.
    """
    ssp = Path(path)
    if not ssp.exists():
        raise SspError(f"{ssp}: no such file")
    raw = read_member(ssp, "SystemStructure.ssd")
    desc = parse_ssd(raw, f"{ssp}!SystemStructure.ssd")
    if abs(desc.start_time_s) > 0.0:
        raise SspError(f"{ssp}: DefaultExperiment startTime = {desc.start_time_s} s; only 0 is supported")
    root = ET.fromstring(raw)
    algorithm = "gauss-seidel"
    for ann in root.findall("ssd:System/ssd:Annotations/ssc:Annotation", NS):
        st = ann.find("Stepping") if ann.get("type") == ORDER_ANNOTATION else None
        if st is not None and st.get("algorithm"):
            algorithm = st.get("algorithm")
    if algorithm not in ("gauss-seidel", "jacobi"):
        raise SspError(f"{ssp}: stepping algorithm {algorithm!r}: must be gauss-seidel or jacobi")
    members: dict[str, str] = {}
    for c in desc.components:
        member = _member_name(c.source, f"{ssp}: component {c.name}")
        name = PurePosixPath(member).name
        if not name.endswith(".fmu"):
            raise SspError(f"{ssp}: component {c.name}: source {c.source!r} is not an .fmu")
        if members.get(name, member) != member:
            raise SspError(f"{ssp}: components use two different FMUs named {name} "
                           f"({members[name]} and {member})")
        members[name] = member

    def place(folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        for name, member in members.items():
            copy_member(ssp, member, folder / name)

    if workdir is None:
        fmu_dir = cached_folder(_SSP_CACHE, file_digest(ssp), lambda d: place(d / "fmus")) / "fmus"
    else:
        fmu_dir = Path(workdir) / "fmus"
        place(fmu_dir)
    params = _bindings(root, ssp, desc)
    scn = _scenario_of(root, ssp, desc, params, algorithm)
    return SspContents(desc, params, scn, fmu_dir, algorithm)


def run_ssp(path: str | Path, out_dir: Path, stop_time_s: Optional[float] = None,
            seed: Optional[int] = None, tuned: Optional[str] = None, progress=True) -> dict:
    """``ftcekf run system.ssp``: run the archive's system and FMUs with its
    parameter set; write out_dir/results.csv and summary.json.  Returns the summary.

    ``stop_time_s`` replaces the DefaultExperiment stop time, ``seed`` the
    Sensors.seed value, ``tuned`` (a ``ftcekf tune`` TOML file) adds or replaces
    parameter values.
    """
    from cosim.flight.results import check_out_dir
    from cosim.flight.runner import run_scenario
    check_out_dir(Path(out_dir))            # before the archive is read
    c = read_ssp(path)
    scn = c.scenario
    ssv = {k: dict(v) for k, v in scn.ssv.items()}
    if tuned:
        from cosim.flight.scenarios import apply_tuned
        extra = apply_tuned(Scenario(name="tuned"), tuned).parameters
        for inst, vals in extra.items():
            if inst not in {comp.name for comp in c.system.components}:
                raise SspError(f"tuned file {tuned}: no component {inst!r} in {path}")
            ssv.setdefault(inst, {}).update(vals)
    if seed is not None:
        ssv.setdefault("Sensors", {})["seed"] = int(seed)
        scn = replace(scn, seed=int(seed))
    if stop_time_s is not None:
        scn = replace(scn, stop_time_s=float(stop_time_s))
    scn = replace(scn, ssv=ssv).validate()
    return run_scenario(scn, Path(out_dir), c.fmu_dir, system=c.system, progress=progress)


__all__ = ["SspError", "SspScenario", "export_ssp", "read_ssp", "run_ssp", "parameter_set_xml",
           "parse_parameter_set", "ssd_xml", "ArchiveError", "SystemError_"]

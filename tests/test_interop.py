"""FMI/SSP interoperability (issue 5): model descriptions by the FMI 2.0 rules, the
system as an .ssp archive, offline estimation from a sensor log, docs/estimator-fmu.md."""
from __future__ import annotations

import importlib
import json
import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from cli_helpers import assert_one_line_error
from fmpy import read_model_description

from cosim.fmi.build import FMU_SPECS
from cosim.studies.estimate import (LOG_COLUMNS, LOG_NAMES, OUTPUT_COLUMNS, LogError, format_table,
                            generated_block, log_from_results, parse_sensor_log, read_sensor_log,
                            run_estimator, variable_tables)
from cosim.fmi.master import MasterConfig, run_system
from cosim.flight.runner import system_for
from cosim.flight.scenarios import load_scenario
from cosim.flight.ssp_export import SSV_MEMBER, export_ssp, read_ssp

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[1]
NAMES = tuple(FMU_SPECS)
DOC = ROOT / "docs" / "estimator-fmu.md"
EXAMPLE_LOG = ROOT / "examples" / "sensor_log.csv"


def ftcekf(*args, cwd=None):
    return subprocess.run([sys.executable, "-c", "from cosim.cli import main; main()", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


# =============================================================== 1. model descriptions
def _md_xml(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.mark.parametrize("name", NAMES)
def test_model_structure_follows_the_fmi2_rules(fmu_dir, name):
    """Outputs: every output, ascending, dependencies="" (no direct feedthrough);
    InitialUnknowns: exactly the outputs with initial = approx/calculated, ascending;
    calculated outputs carry no start, inputs and parameters do."""
    root = _md_xml(fmu_dir / f"{name}.fmu")
    svs = root.findall("ModelVariables/ScalarVariable")
    outputs = [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "output"]
    assert outputs
    ms = root.find("ModelStructure")
    outs = ms.findall("Outputs/Unknown")
    assert [int(u.get("index")) for u in outs] == outputs
    assert all(u.get("dependencies") == "" for u in outs)
    init_expected = [i + 1 for i, sv in enumerate(svs) if sv.get("causality") == "output"
                     and sv.get("initial") in ("approx", "calculated")]
    inits = ms.findall("InitialUnknowns/Unknown")
    assert [int(u.get("index")) for u in inits] == init_expected == outputs
    assert ms.find("Derivatives") is None
    for sv in svs:
        typ = sv[0]
        if sv.get("causality") == "output" and sv.get("initial") == "calculated":
            assert typ.get("start") is None, sv.get("name")
        if sv.get("causality") in ("input", "parameter"):
            assert typ.get("start") is not None, sv.get("name")
        if sv.get("causality") == "parameter":
            assert sv.get("variability") in ("fixed", "tunable"), sv.get("name")


#: SI decomposition of the units on inputs and outputs, written independently of slave_base.
_SI = {"rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "m": {"m": 1}, "m/s": {"m": 1, "s": -1},
       "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2}, "s": {"s": 1},
       "uT": {"kg": 1, "s": -2, "A": -1, "factor": 1e-6}, "1": {}}


@pytest.mark.parametrize("name", NAMES)
def test_units_are_defined_with_their_si_base(fmu_dir, name):
    root = _md_xml(fmu_dir / f"{name}.fmu")
    defined = {}
    for u in root.findall("UnitDefinitions/Unit"):
        b = u.find("BaseUnit")
        defined[u.get("name")] = {k: float(v) for k, v in (b.attrib if b is not None else {}).items()}
    used = set()
    for sv in root.findall("ModelVariables/ScalarVariable"):
        r = sv.find("Real")
        if r is None:
            continue
        if sv.get("causality") in ("input", "output"):
            assert r.get("unit"), f"{name}.{sv.get('name')} has no unit"
        if r.get("unit"):
            used.add(r.get("unit"))
            assert r.get("unit") in defined, f"{name}.{sv.get('name')}: unit {r.get('unit')} not defined"
    for u in used & set(_SI):
        assert defined[u] == {k: float(v) for k, v in _SI[u].items()}, u


def test_cosimulation_capabilities_default_experiment_and_identity(fmu_dir):
    guids = set()
    for name in NAMES:
        root = _md_xml(fmu_dir / f"{name}.fmu")
        assert root.get("fmiVersion") == "2.0" and root.get("description")
        cs = root.find("CoSimulation")
        assert cs.get("modelIdentifier") == name
        assert cs.get("needsExecutionTool") == "false"
        assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
        assert cs.get("canHandleVariableCommunicationStepSize") == "false"
        de = root.find("DefaultExperiment")
        assert (float(de.get("startTime")), float(de.get("stopTime")), float(de.get("stepSize"))) == \
            (0.0, 200.0, 0.01)
        svs = root.findall("ModelVariables/ScalarVariable")
        names = [sv.get("name") for sv in svs]
        assert len(set(names)) == len(names)
        refs = [(sv[0].tag, sv.get("valueReference")) for sv in svs]
        assert len(set(refs)) == len(refs)
        assert all(sv.get("description") for sv in svs)
        guids.add(root.get("guid"))
    assert len(guids) == len(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_declared_ranges_hold_the_start_values(fmu_dir, name):
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    for v in md.modelVariables:
        lo = float(v.min) if v.min is not None else -math.inf
        hi = float(v.max) if v.max is not None else math.inf
        assert lo <= hi, v.name
        if v.start is not None and v.type in ("Real", "Integer"):
            assert lo <= float(v.start) <= hi, (v.name, v.start, v.min, v.max)


def test_outputs_stay_within_their_declared_ranges_in_a_closed_loop(fmu_dir):
    scn = load_scenario("paper-s2", {"stop_time_s": 8.0, "fault": {"time_s": 5.0}})
    res = run_system(system_for(scn), fmu_dir, MasterConfig(8.0), scn.fmu_parameters())
    assert res.completed, res.end_reason
    checked = 0
    for name in NAMES:
        for v in read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables:
            if v.causality == "output" and (v.min is not None or v.max is not None):
                col = res.column(f"{name}.{v.name}")
                if v.min is not None:
                    assert col.min() >= float(v.min), v.name
                if v.max is not None:
                    assert col.max() <= float(v.max), v.name
                checked += 1
    assert checked >= 13        # the 12 sigma_* and active_mode at least
    assert res.column("FTCEKF.active_mode").max() == 2   # the range [1, 2] was exercised


def test_real_start_values_round_trip_to_the_slaves_defaults(fmu_dir):
    bad = []
    for name, spec in FMU_SPECS.items():
        slave = getattr(importlib.import_module(spec.module), name)(instance_name="t")
        for v in read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables:
            if v.type == "Real" and v.start is not None and float(v.start) != getattr(slave, v.name):
                bad.append(f"{name}.{v.name}")
    assert bad == []


# =============================================================== 4. SSP
@pytest.fixture(scope="module")
def ssp_s2(fmu_dir, tmp_path_factory):
    scn = load_scenario("paper-s2", {"stop_time_s": 3.0})
    return scn, export_ssp(scn, tmp_path_factory.mktemp("ssp") / "system.ssp", fmu_dir)


def test_ssp_archive_holds_the_ssd_the_parameter_set_and_the_four_fmus(ssp_s2, fmu_dir):
    scn, ssp = ssp_s2
    with zipfile.ZipFile(ssp) as z:
        # the parameters are bound on each component inside the .ssd (issue 32): no .ssv member
        assert set(z.namelist()) == {"SystemStructure.ssd"} | {f"resources/{n}.fmu" for n in NAMES}
        for n in NAMES:
            assert z.read(f"resources/{n}.fmu") == (fmu_dir / f"{n}.fmu").read_bytes()


def test_ssd_and_ssv_validate_against_fmpy_xsds_and_read_back(ssp_s2, fmu_dir):
    from lxml import etree
    from fmpy.ssp.ssd import read_ssd, validate_tree
    scn, ssp = ssp_s2
    with zipfile.ZipFile(ssp) as z:
        ssd_raw = z.read("SystemStructure.ssd")
    validate_tree(etree.fromstring(ssd_raw), "SystemStructureDescription.xsd")
    for pset in etree.fromstring(ssd_raw).iter("{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
                                               "ParameterSet"):
        validate_tree(pset, "SystemStructureParameterValues.xsd")       # each component's inline set
    ssd = read_ssd(str(ssp))                       # validates again and reads the bindings
    system = ssd.system
    assert sorted(c.name for c in system.elements) == sorted(NAMES)
    expected = {(c.start_element, c.start_connector, c.end_element, c.end_connector)
                for c in system_for(scn).connections}
    got = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in system.connections}
    assert got == expected and len(system.connections) == len(expected)
    assert not system.parameterBindings
    values = {f"{e.name}.{p.name}": (p.type, p.value) for e in system.elements for b in e.parameterBindings
              for ps in b.parameterValues for p in ps.parameters}
    types = {n: {v.name: v.type for v in read_model_description(str(fmu_dir / f"{n}.fmu")).modelVariables}
             for n in NAMES}
    want = scn.fmu_parameters()
    assert len(values) == sum(len(v) for v in want.values())
    for inst, vals in want.items():
        for var, value in vals.items():
            typ, text = values[f"{inst}.{var}"]
            assert typ == types[inst][var]
            conv = {"Real": float, "Integer": int, "String": str,
                    "Boolean": lambda s: s in ("true", "1")}[typ](text)
            assert conv == value, (inst, var)
    de = ET.fromstring(ssd_raw).find("{http://ssp-standard.org/SSP1/SystemStructureDescription}DefaultExperiment")
    assert float(de.get("stopTime")) == scn.stop_time_s == 3.0


@pytest.mark.parametrize("scenario", ["paper-s2", "truth-feedback"])
def test_run_from_the_ssp_equals_the_builtin_scenario_bit_for_bit(fmu_dir, tmp_path, scenario):
    scn = load_scenario(scenario, {"stop_time_s": 2.0})
    ssp = export_ssp(scn, tmp_path / "s.ssp", fmu_dir)
    c = read_ssp(ssp, tmp_path / "work")
    assert c.scenario.feedback == scn.feedback and c.scenario.fault_time_s == scn.fault_time_s
    a = run_system(system_for(c.scenario, c.system), c.fmu_dir,
                   MasterConfig(c.scenario.stop_time_s, c.scenario.step_size_s, algorithm=c.algorithm),
                   c.parameters)
    b = run_system(system_for(scn), fmu_dir, MasterConfig(2.0), scn.fmu_parameters())
    assert a.completed and b.completed
    assert a.columns == b.columns
    assert np.array_equal(a.data, b.data)


def test_cli_run_of_the_ssp_writes_the_results_of_the_builtin_run(fmu_dir, tmp_path):
    p = ftcekf("export-ssp", "paper-s1", "--stop-time", "2", "--out", tmp_path / "s1.ssp",
               "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    p = ftcekf("run", tmp_path / "s1.ssp", "--out", tmp_path / "a")
    assert p.returncode == 0, p.stderr
    p = ftcekf("run", "paper-s1", "--stop-time", "2", "--out", tmp_path / "b", "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    sa, sb = (json.loads((tmp_path / d / "summary.json").read_text()) for d in "ab")
    skip = {"wall_time_s", "real_time_factor", "scenario_config"}
    assert {k: v for k, v in sa.items() if k not in skip} == {k: v for k, v in sb.items() if k not in skip}


SSD = "SystemStructure.ssd"


def _rewrite_member(ssp: Path, out: Path, member: str, edit) -> Path:
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == member:
                data = edit(data)
            if data is not None:
                zout.writestr(info.filename, data)
    return out


def test_the_parameter_set_is_what_the_run_uses(ssp_s2, fmu_dir, tmp_path):
    """Editing Sensors.seed in the .ssv changes the run into the seed-7 built-in run."""
    scn, ssp = ssp_s2
    edited = _rewrite_member(ssp, tmp_path / "seed7.ssp", SSD, lambda d: re.sub(
        rb'(name="seed">\s*<ssv:Integer value=")1"', rb'\g<1>7"', d))
    assert b'name="seed">\n                    <ssv:Integer value="7"' in zipfile.ZipFile(edited).read(SSD)
    c = read_ssp(edited, tmp_path / "w")
    assert c.parameters["Sensors"]["seed"] == 7 and c.scenario.seed == 7
    a = run_system(c.system, c.fmu_dir, MasterConfig(1.0), c.parameters)
    s7 = load_scenario("paper-s2", {"stop_time_s": 1.0, "seed": 7})
    s1 = load_scenario("paper-s2", {"stop_time_s": 1.0})
    b7 = run_system(system_for(s7), fmu_dir, MasterConfig(1.0), s7.fmu_parameters())
    b1 = run_system(system_for(s1), fmu_dir, MasterConfig(1.0), s1.fmu_parameters())
    assert np.array_equal(a.data, b7.data) and not np.array_equal(a.data, b1.data)


def test_fmpy_own_ssp_simulator_runs_the_archive(ssp_s2):
    from fmpy.ssp.simulation import simulate_ssp
    _, ssp = ssp_s2
    r = simulate_ssp(str(ssp), stop_time=0.3, step_size=0.01)
    assert len(r) == 30 and "FTCEKF.psi_hat" in r.dtype.names
    assert np.isfinite(r["FTCEKF.psi_hat"]).all() and np.isfinite(r["Quadrotor.z"]).all()


@pytest.mark.parametrize("case", ["not_zip", "zip_slip", "no_ssd", "unknown_component", "unknown_variable",
                                  "enumeration", "missing_fmu", "bad_real"])
def test_bad_ssp_archives_give_one_line_errors(ssp_s2, fmu_dir, tmp_path, case):
    _, ssp = ssp_s2
    bad = tmp_path / f"{case}.ssp"
    if case == "not_zip":
        bad.write_text("not a zip")
        needle = "not a zip archive"
    elif case == "zip_slip":
        _rewrite_member(ssp, bad, "none", None)
        with zipfile.ZipFile(bad, "a") as z:
            z.writestr("../evil.txt", "x")
        needle = "escapes the extraction folder"
    elif case == "no_ssd":
        _rewrite_member(ssp, bad, "SystemStructure.ssd", lambda d: None)
        needle = "has no SystemStructure.ssd"
    elif case == "unknown_component":
        old = export_ssp(load_scenario("paper-s2", {"stop_time_s": 3.0}), tmp_path / "old.ssp",
                         fmu_dir, parameters_on="system")      # the layout of before issue 32
        _rewrite_member(old, bad, SSV_MEMBER, lambda d: d.replace(b'name="Sensors.seed"', b'name="Sensorz.seed"'))
        needle = "'Sensorz.seed': no component 'Sensorz'"
    elif case == "unknown_variable":
        _rewrite_member(ssp, bad, SSD, lambda d: d.replace(b'name="seed"', b'name="sead"'))
        needle = "no variable 'sead'"
    elif case == "enumeration":
        _rewrite_member(ssp, bad, SSD, lambda d: re.sub(
            rb'(name="seed">\s*)<ssv:Integer value="1"', rb'\1<ssv:Enumeration value="a"', d))
        needle = "Enumeration values are not supported"
    elif case == "missing_fmu":
        _rewrite_member(ssp, bad, "resources/SMC.fmu", lambda d: None)
        needle = "has no resources/SMC.fmu"
    else:
        _rewrite_member(ssp, bad, SSD, lambda d: re.sub(
            rb'(name="fault_time_s">\s*<ssv:Real value=")[^"]*"', rb'\1thirty"', d))
        needle = "Real value 'thirty' is not a number"
    p = ftcekf("run", bad, "--out", tmp_path / "o")
    assert_one_line_error(p, needle)


def test_export_ssp_refuses_an_output_name_without_ssp_suffix(fmu_dir, tmp_path):
    assert_one_line_error(ftcekf("export-ssp", "--out", tmp_path / "x.zip", "--fmu-dir", fmu_dir), ".ssp")


# =============================================================== 5. offline estimation
@pytest.fixture(scope="module")
def closed_loop(fmu_dir):
    """A closed-loop run whose gyro fails at 4 s (detection and switch inside the run)."""
    scn = load_scenario("paper-s2", {"stop_time_s": 7.0, "fault": {"time_s": 4.0}})
    res = run_system(system_for(scn), fmu_dir, MasterConfig(7.0), scn.fmu_parameters())
    assert res.completed
    return res


def test_standalone_estimator_reproduces_the_closed_loop_estimates(closed_loop, fmu_dir, tmp_path):
    names, log = log_from_results(closed_loop.columns, closed_loop.data)
    (tmp_path / "log.csv").write_bytes(format_table(names, log))          # %.17g: full precision
    p = ftcekf("estimate", tmp_path / "log.csv", "--out", tmp_path / "est.csv", "--fmu-dir", fmu_dir,
               "--mode", "ftcekf", "--q-preset", "not_optimized", "--preset", "paper", "--noise-profile", "paper",
               "--no-align")
    assert p.returncode == 0, p.stderr
    header = (tmp_path / "est.csv").read_text().splitlines()[0].split(",")
    assert header == ["time", *OUTPUT_COLUMNS]
    est = np.loadtxt(tmp_path / "est.csv", delimiter=",", skiprows=1)
    assert est.shape == (len(closed_loop.data), 1 + len(OUTPUT_COLUMNS))
    assert np.array_equal(est[:, 0], closed_loop.column("time"))
    for j, c in enumerate(OUTPUT_COLUMNS, start=1):
        np.testing.assert_allclose(est[:, j], closed_loop.column(f"FTCEKF.{c}"), rtol=0, atol=1e-9, err_msg=c)
    mode = closed_loop.column("FTCEKF.active_mode")
    assert mode[0] == 1 and mode[-1] == 2          # the comparison spans the detection and the switch


def test_estimator_output_depends_on_the_log(closed_loop, fmu_dir):
    """Control for the test above: a perturbed gyro column changes the estimates."""
    names, log = log_from_results(closed_loop.columns, closed_loop.data)
    log[:, names.index("gyro_x")] += 0.01
    sl = parse_sensor_log(format_table(names, log).decode(), "perturbed")
    res = run_estimator(sl, fmu_dir / "FTCEKF.fmu", {"mode": "ftcekf"})
    assert not np.allclose(res.column("phi_hat"), closed_loop.column("FTCEKF.phi_hat"), atol=1e-9)


def test_the_u_columns_of_the_log_are_shifted_by_one_row(closed_loop):
    names, log = log_from_results(closed_loop.columns, closed_loop.data)
    u = closed_loop.column("SMC.u1")
    assert np.array_equal(log[1:, names.index("u1")], u[:-1])
    assert np.array_equal(log[:, names.index("gyro_z")], closed_loop.column("Sensors.gyro_z"))


def test_example_log_is_what_make_sensor_log_writes(fmu_dir, tmp_path):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import make_sensor_log
    finally:
        sys.path.remove(str(ROOT / "examples"))
    out = make_sensor_log.make_log(tmp_path / "log.csv", fmu_dir)
    # the same columns and rows; the values to 1e-9 relative, not bit for bit: the file was written
    # on one machine, and the BLAS kernel numpy's OpenBLAS picks for the CPU (an AMD EPYC against
    # the machine that wrote it) rounds the closed loop's matrix products differently in the last bit
    stale = "examples/sensor_log.csv is stale: regenerate it with `python examples/make_sensor_log.py`"
    new_lines, old_lines = out.read_text().splitlines(), EXAMPLE_LOG.read_text().splitlines()
    assert new_lines[0] == old_lines[0] and len(new_lines) == len(old_lines), stale
    a = np.loadtxt(out, delimiter=",", skiprows=1)
    b = np.loadtxt(EXAMPLE_LOG, delimiter=",", skiprows=1)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=stale)


def test_example_log_through_ftcekf_estimate(fmu_dir, tmp_path):
    log = read_sensor_log(EXAMPLE_LOG)
    assert len(log) == 1001 and log.step_s == 0.01
    p = ftcekf("estimate", EXAMPLE_LOG, "--out", tmp_path / "e.csv", "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    assert "gyro fault declared at t = 6." in p.stdout
    est = np.loadtxt(tmp_path / "e.csv", delimiter=",", skiprows=1)
    cols = ["time", *OUTPUT_COLUMNS]
    assert est.shape == (1001, len(cols))
    mode = est[:, cols.index("active_mode")]
    t_switch = est[int(np.argmax(mode == 2)), 0]
    assert 6.0 < t_switch < 7.0 and mode[-1] == 2


_GOOD = None


def _good_text() -> str:
    global _GOOD
    if _GOOD is None:
        _GOOD = "\n".join(EXAMPLE_LOG.read_text().splitlines()[:6]) + "\n"
    return _GOOD


def _edit_line(text: str, line: int, col: str, value: str) -> str:
    lines = text.splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(col)] = value
    lines[line - 1] = ",".join(cells)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case,needle", [
    ("missing", "missing column(s) gyro_y, u4"),
    ("first", "the first column is 'mag_x', must be 'time'"),
    ("text", "line 3, column gyro_x: 'fast' is not a number"),
    ("backwards", "line 4, column time: 0.005 s is not after the previous row's 0.01 s"),
    ("irregular", "line 6, column time: step 0.02 s differs from the first step 0.01 s; a constant step is required"),
    ("gps_new", "line 3, column gps_new: '2' must be 0 or 1"),
    ("u_nan", "line 4, column u2: 'nan' must be finite"),
    ("header_only", "0 data row(s)"),
    ("empty", "empty file"),
    ("ragged", "line 3 has 17 fields, the header has 18"),
    ("duplicate", "duplicated column(s) mag_x"),
])
def test_bad_logs_are_refused_naming_the_row_and_column(case, needle):
    t = _good_text()
    lines = t.splitlines()
    if case == "missing":
        h = lines[0].split(",")
        keep = [i for i, c in enumerate(h) if c not in ("gyro_y", "u4")]
        t = "\n".join(",".join(ln.split(",")[i] for i in keep) for ln in lines) + "\n"
    elif case == "first":
        h = lines[0].split(",")
        order = [1, 0] + list(range(2, len(h)))
        t = "\n".join(",".join(ln.split(",")[i] for i in order) for ln in lines) + "\n"
    elif case == "text":
        t = _edit_line(t, 3, "gyro_x", "fast")
    elif case == "backwards":
        t = _edit_line(t, 4, "time", "0.005")
    elif case == "irregular":
        t = _edit_line(t, 6, "time", "0.05")
    elif case == "gps_new":
        t = _edit_line(t, 3, "gps_new", "2")
    elif case == "u_nan":
        t = _edit_line(t, 4, "u2", "nan")
    elif case == "header_only":
        t = lines[0] + "\n"
    elif case == "empty":
        t = ""
    elif case == "ragged":
        lines[2] = ",".join(lines[2].split(",")[:-1])
        t = "\n".join(lines) + "\n"
    elif case == "duplicate":
        t = "\n".join(ln + "," + ln.split(",")[1] for ln in lines) + "\n"
    with pytest.raises(LogError) as ei:
        parse_sensor_log(t, "log.csv")
    assert needle in str(ei.value) and str(ei.value).startswith("log.csv")


def test_bad_log_through_the_cli_is_one_line_exit_2(tmp_path, fmu_dir):
    f = tmp_path / "bad.csv"
    f.write_text(_edit_line(_good_text(), 3, "gyro_x", "fast"))
    assert_one_line_error(ftcekf("estimate", f, "--out", tmp_path / "e.csv", "--fmu-dir", fmu_dir),
                          "bad.csv: line 3, column gyro_x")
    assert not (tmp_path / "e.csv").exists()


@pytest.mark.parametrize("args,needle", [
    (["--set", "nope=1"], "FTCEKF.fmu has no parameter 'nope'"),
    (["--set", "R1=-1"], "R1: must be > 0"),
    (["--set", "window=many"], "FTCEKF.window is an Integer, got 'many'"),
    (["--set", "R1"], "expected NAME=VALUE"),
])
def test_bad_estimator_parameters_are_one_line_exit_2(tmp_path, fmu_dir, args, needle):
    f = tmp_path / "log.csv"
    f.write_text(_good_text())
    assert_one_line_error(ftcekf("estimate", f, "--out", tmp_path / "e.csv", "--fmu-dir", fmu_dir, *args),
                          needle)


def test_missing_readings_are_skipped_with_a_warning(fmu_dir, tmp_path):
    t = _edit_line(_edit_line(_good_text(), 3, "mag_x", "nan"), 4, "mag_y", "")
    sl = parse_sensor_log(t, "gap.csv")
    assert math.isnan(sl.values["mag_x"][1]) and math.isnan(sl.values["mag_y"][2])
    lines = []
    res = run_estimator(sl, fmu_dir / "FTCEKF.fmu", log_sink=lines.append)
    assert res.completed and len(res.data) == 5 and np.isfinite(res.data).all()
    assert any("non-finite mag_x reading skipped" in ln for ln in lines)


def test_log_step_is_exact_for_times_written_as_float_products():
    n = 12
    rows = [",".join(["%.17g" % (k * 0.01)] + ["0"] * 12 + ["1", "4.7628", "0", "0", "0"]) for k in range(n)]
    sl = parse_sensor_log(",".join(LOG_NAMES) + "\n" + "\n".join(rows) + "\n")
    assert sl.step_s == 0.01 and len(sl) == n


# =============================================================== 6. docs
def test_doc_variable_tables_match_the_built_fmu(fmu_dir):
    assert generated_block(DOC.read_text()) == variable_tables(fmu_dir / "FTCEKF.fmu"), \
        "docs/estimator-fmu.md is stale: run `python -m cosim.studies.estimate --doc docs/estimator-fmu.md`"


def test_doc_tables_list_every_variable_and_parameter_default(fmu_dir):
    block = generated_block(DOC.read_text())
    md = read_model_description(str(fmu_dir / "FTCEKF.fmu"))
    for v in md.modelVariables:
        row = next(ln for ln in block.splitlines() if ln.startswith(f"| `{v.name}` |"))
        if v.causality == "parameter":      # the schema's table (estimator_fmu.options.options_markdown)
            from estimator_fmu.options import BY_NAME
            start = BY_NAME[v.name].start
            shown = ("true" if start else "false") if isinstance(start, bool) else (
                f"`{start}`" if isinstance(start, str) else f"{start:.6g}" if isinstance(start, float) else str(start))
            assert f"| {shown} |" in row, row
        else:
            assert f"| {v.causality} |" in row and (v.unit is None or f"| {v.unit} |" in row), row


def test_doc_documents_every_log_column_with_its_unit():
    text = DOC.read_text()
    table = text[text.index("### The sensor log"):text.index("### The estimates file")]
    for name, unit, _ in LOG_COLUMNS:
        row = next((ln for ln in table.splitlines() if ln.startswith("|") and f"`{name}`" in ln), None)
        assert row is not None, name
        assert f"| {unit} |" in row or (name == "gps_new" and "| 0/1 |" in row), row


def test_doc_fmpy_script_runs_and_gives_the_estimates_of_ftcekf_estimate(fmu_dir, capsys):
    code = [c for c in re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S) if "FMU2Slave" in c]
    assert len(code) == 1
    src = code[0]
    assert 'fmu_path = "fmus/FTCEKF.fmu"' in src and '"examples/sensor_log.csv"' in src
    src = src.replace('"fmus/FTCEKF.fmu"', repr(str(fmu_dir / "FTCEKF.fmu")))
    src = src.replace('"examples/sensor_log.csv"', repr(str(EXAMPLE_LOG)))
    ns: dict = {}
    exec(compile(src, "docs/estimator-fmu.md", "exec"), ns)
    assert "final roll/pitch/yaw estimate" in capsys.readouterr().out
    ref = run_estimator(read_sensor_log(EXAMPLE_LOG), fmu_dir / "FTCEKF.fmu", {"mode": "ftcekf"})
    expected = np.column_stack([ref.column(c) for c in ("phi_hat", "theta_hat", "psi_hat")])
    assert np.array_equal(ns["estimate"], expected)
    assert bool(ns["fault"]) == bool(ref.column("fault_flag")[-1]) and ns["mode"] == ref.column("active_mode")[-1]


def _doc_block(containing: str, fmu_dir) -> str:
    (src,) = [c for c in re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S) if containing in c]
    assert 'fmu_path = "fmus/FTCEKF.fmu"' in src and '"examples/sensor_log.csv"' in src
    return (src.replace('"fmus/FTCEKF.fmu"', repr(str(fmu_dir / "FTCEKF.fmu")))
            .replace('"examples/sensor_log.csv"', repr(str(EXAMPLE_LOG))))


def test_doc_simulate_fmu_block_agrees_with_the_fmu2slave_loop(fmu_dir, capsys):
    """Issue 32, item 3: fmpy.simulate_fmu with the log as input gave -8.99 deg final roll
    against the loop's -9.22; with the documented one-row shift the two agree."""
    ns: dict = {}
    exec(compile(_doc_block("simulate_fmu(", fmu_dir), "docs/estimator-fmu.md", "exec"), ns)
    assert "final roll/pitch/yaw estimate" in capsys.readouterr().out
    ref = run_estimator(read_sensor_log(EXAMPLE_LOG), fmu_dir / "FTCEKF.fmu", {"mode": "ftcekf"})
    expected = np.column_stack([ref.column(c) for c in ("phi_hat", "theta_hat", "psi_hat")])
    got = ns["sim_estimate"]
    assert got.shape == expected.shape
    assert np.max(np.abs(got - expected)) < 1e-12
    assert np.array_equal(ns["result"]["fault_flag"].astype(bool), ref.column("fault_flag").astype(bool))
    assert np.array_equal(ns["result"]["active_mode"], ref.column("active_mode"))
    # and without the shift they differ (the timing the doc explains)
    unshifted = _doc_block("simulate_fmu(", fmu_dir).replace('log["time"] - h', 'log["time"]')
    ns2: dict = {}
    exec(compile(unshifted, "unshifted", "exec"), ns2)
    assert np.max(np.abs(ns2["sim_estimate"] - expected)) > 1e-3


def test_readme_shows_the_interop_commands():
    text = (ROOT / "README.md").read_text()
    assert "ftcekf estimate examples/sensor_log.csv --out estimates.csv" in text
    assert "ftcekf export-ssp" in text and "system.ssp" in text


def test_estimate_set_q_switches_to_custom_values(fmu_dir, tmp_path):
    """Issue 14: `--set Q4=...` was silently ignored (Q1..Q4 applied only with q_preset = custom).
    Now it flies Q4 with the other Q of --q-preset, says so, and gives other estimates."""
    log = tmp_path / "log.csv"
    log.write_text("\n".join(EXAMPLE_LOG.read_text().splitlines()[:301]) + "\n")
    base = ftcekf("estimate", log, "--out", tmp_path / "a.csv", "--fmu-dir", fmu_dir)
    q4 = ftcekf("estimate", log, "--out", tmp_path / "b.csv", "--fmu-dir", fmu_dir, "--set", "Q4=1e-3")
    assert base.returncode == 0 and q4.returncode == 0, q4.stderr
    assert "Q4 given: q_preset = custom, the other Q from not_optimized" in q4.stderr
    a = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "b.csv", delimiter=",", skiprows=1)
    assert not np.array_equal(a, b)
    # the same Q4 given with every other Q of the preset, explicitly as custom: the same numbers
    from estimator_fmu.config import Q_PRESETS
    q = Q_PRESETS["not_optimized"]
    full = ftcekf("estimate", log, "--out", tmp_path / "c.csv", "--fmu-dir", fmu_dir, "--set", "q_preset=custom",
                  *[a for n, v in zip(("Q1", "Q2", "Q3"), q) for a in ("--set", f"{n}={v!r}")], "--set", "Q4=1e-3")
    assert full.returncode == 0, full.stderr
    np.testing.assert_array_equal(b, np.loadtxt(tmp_path / "c.csv", delimiter=",", skiprows=1))


def test_a_scenario_q_beside_a_preset_is_refused(fmu_dir, tmp_path):
    scn = tmp_path / "q.toml"
    scn.write_text('base = "paper-s2"\nstop_time_s = 0.1\n[parameters.FTCEKF]\nQ4 = 1e-3\n')
    p = ftcekf("run", scn, "--out", tmp_path / "out", "--fmu-dir", fmu_dir)
    assert_one_line_error(p, "Q4 = 0.001", "q_preset = custom")

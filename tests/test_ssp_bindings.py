"""The .ssp's parameters where SSP tools apply them (issue 32, items 1 and 2).

* Each component's parameters are bound on that component (inline ParameterSet,
  names unprefixed): libcosim (libcosimpy, ``CosimExecution.from_ssp_file``) applies
  them, as it did not the system-level ``resources/parameters.ssv`` of before (kept
  readable: an archive of that layout reads and flies the same).
* libcosim flies the exported system: a gyro zero from 2 s is zero there after 2 s, and a
  Jacobi scenario (latencies of 2 periods) stays within 10 % (+0.05 deg) of the
  project's Gauss-Seidel run per axis over [3, 30] s.
* FMPy's ``read_ssd`` reads the component-level sets; its ``simulate_ssp`` applies no
  binding of the archive (docs/estimator-fmu.md says so).
* A two-fault scenario exports to an .ssp that ``ftcekf run`` flies (item 2).

libcosimpy is in the ``interop`` extra; without it the libcosim tests skip, saying so.
"""
from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from cli_helpers import ftcekf_outside

from cosim.fmi.master import MasterConfig, run_system
from cosim.fmi.system import NS
from cosim.flight.runner import run_scenario, system_for
from cosim.flight.scenarios import load_scenario
from cosim.flight.ssp_export import SSV_MEMBER, export_ssp, read_ssp

pytestmark = pytest.mark.fmu

GYRO_ZERO_AT_2 = """
base = "paper-s2"
name = "gz"
stop_time_s = 3.0
[fault]
sensor = "gyro"
mode = "zero"
time_s = 2.0
"""

TWO_FAULTS = """
base = "paper-s2"
name = "two"
stop_time_s = 1.0
[[fault]]
sensor = "gyro"
mode = "zero"
time_s = 0.3
[[fault]]
sensor = "gps"
mode = "stuck"
time_s = 0.6
"""


def _scn(tmp_path, text, name):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return load_scenario(str(p))


def _ssd(ssp) -> ET.Element:
    with zipfile.ZipFile(ssp) as z:
        return ET.fromstring(z.read("SystemStructure.ssd"))


# ----------------------------------------------------------------------- layout
def test_each_component_carries_its_own_parameters(fmu_dir, tmp_path):
    scn = _scn(tmp_path, GYRO_ZERO_AT_2, "gz")
    ssp = export_ssp(scn, tmp_path / "gz.ssp", fmu_dir)
    root = _ssd(ssp)
    assert root.find("ssd:System/ssd:ParameterBindings", NS) is None          # no system-level set
    with zipfile.ZipFile(ssp) as z:
        assert SSV_MEMBER not in z.namelist()
    want = scn.fmu_parameters()
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", NS):
        sets = comp.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet", NS)
        names = [p.get("name") for s in sets for p in s.findall("ssv:Parameters/ssv:Parameter", NS)]
        assert sorted(names) == sorted(want.get(comp.get("name"), {})), comp.get("name")
        assert all("." not in n for n in names)
    from lxml import etree
    from fmpy.ssp.ssd import validate_tree
    with zipfile.ZipFile(ssp) as z:
        validate_tree(etree.fromstring(z.read("SystemStructure.ssd")), "SystemStructureDescription.xsd")
    assert read_ssp(ssp, tmp_path / "w").parameters == {k: v for k, v in want.items() if v}


def test_archives_of_the_system_level_layout_are_still_read(fmu_dir, tmp_path):
    scn = _scn(tmp_path, GYRO_ZERO_AT_2, "gz")
    scn = load_scenario(str(tmp_path / "gz.toml"), {"stop_time_s": 1.0})
    old = export_ssp(scn, tmp_path / "old.ssp", fmu_dir, parameters_on="system")
    new = export_ssp(scn, tmp_path / "new.ssp", fmu_dir)
    with zipfile.ZipFile(old) as z:
        assert SSV_MEMBER in z.namelist() and b'name="Sensors.fault_time_s"' in z.read(SSV_MEMBER)
    a, b = read_ssp(old, tmp_path / "a"), read_ssp(new, tmp_path / "b")
    assert a.parameters == b.parameters == {k: v for k, v in scn.fmu_parameters().items() if v}
    ra = run_system(a.system, a.fmu_dir, MasterConfig(1.0), a.parameters)
    rb = run_system(b.system, b.fmu_dir, MasterConfig(1.0), b.parameters)
    assert np.array_equal(ra.data, rb.data)


# ----------------------------------------------------------------------- item 2
def test_a_two_fault_scenario_exports_to_an_ssp_that_flies(fmu_dir, tmp_path):
    scn = _scn(tmp_path, TWO_FAULTS, "two")
    p = ftcekf_outside(tmp_path, "export-ssp", tmp_path / "two.toml", "--out", tmp_path / "two.ssp",
                       "--fmu-dir", fmu_dir)
    assert p.returncode == 0, p.stderr
    c = read_ssp(tmp_path / "two.ssp", tmp_path / "w")
    assert c.scenario.faults == scn.faults and len(c.scenario.faults) == 2
    p = ftcekf_outside(tmp_path, "run", tmp_path / "two.ssp", "--out", tmp_path / "a")
    assert p.returncode == 0, p.stderr
    b = run_scenario(scn, tmp_path / "b", fmu_dir, progress=False)
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["faults_declared"] == b["faults_declared"]


# ----------------------------------------------------------------------- FMPy
def test_fmpy_reads_the_component_sets_and_its_simulator_runs_the_archive(fmu_dir, tmp_path):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd
    scn = _scn(tmp_path, GYRO_ZERO_AT_2, "gz")
    ssp = export_ssp(scn, tmp_path / "gz.ssp", fmu_dir)
    system = read_ssd(str(ssp)).system
    got = {e.name: {p.name: p.value for b in e.parameterBindings for s in b.parameterValues for p in s.parameters}
           for e in system.elements}
    assert got["Sensors"]["fault_sensor"] == "gyro" and float(got["Sensors"]["fault_time_s"]) == 2.0
    assert set(got["FTCEKF"]) == set(scn.fmu_parameters()["FTCEKF"])
    r = simulate_ssp(str(ssp), stop_time=0.3, step_size=0.01)     # runs; applies no binding (see docs)
    assert len(r) == 30 and np.isfinite(r["FTCEKF.phi_hat"]).all()


# ----------------------------------------------------------------------- libcosim
def _libcosim():
    try:
        from libcosimpy.CosimExecution import CosimExecution  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"libcosimpy is not installed (pip install '.[interop]'): {exc}")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)


def fly_libcosim(ssp: Path, stop_time_s: float, step_s: float, record: dict[str, list[str]]) -> dict:
    """Fly ``ssp`` in libcosim's fixed-step (Jacobi) master; {"time": array, "Inst.var": array}
    of the ``record`` {instance: [variables]} after every step."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp), step_size=int(round(step_s * 1e9)))   # [ns]
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {i.name.decode(): i.index for i in ex.slave_infos()}
    refs = {inst: {v.name.decode(): v.reference for v in ex.slave_variables(index[inst])} for inst in record}
    n = int(round(stop_time_s / step_s))
    out = {f"{i}.{v}": np.empty(n) for i, vs in record.items() for v in vs}
    for k in range(n):
        assert ex.step(), f"libcosim step {k} failed"
        for inst, vs in record.items():
            for v, x in zip(vs, obs.last_real_values(index[inst], [refs[inst][v] for v in vs])):
                out[f"{inst}.{v}"][k] = x
    out["time"] = (np.arange(n) + 1) * step_s
    return out


def test_libcosim_applies_the_fault(fmu_dir, tmp_path):
    _libcosim()
    scn = _scn(tmp_path, GYRO_ZERO_AT_2, "gz")
    ssp = export_ssp(scn, tmp_path / "gz.ssp", fmu_dir)
    r = fly_libcosim(ssp, 3.0, 0.01, {"Sensors": ["gyro_x", "gyro_y", "gyro_z"]})
    t = r["time"]
    after = t >= 2.0 + 0.015
    for a in "xyz":
        assert np.all(r[f"Sensors.gyro_{a}"][after] == 0.0), a
    assert np.any(r["Sensors.gyro_x"][t < 2.0] != 0.0)


def test_libcosim_flies_the_jacobi_ssp_as_the_project_flies_gauss_seidel(fmu_dir, tmp_path):
    _libcosim()
    stop = 30.0
    jac = load_scenario("paper-s2", {"stop_time_s": stop, "algorithm": "jacobi"})
    ssp = export_ssp(jac, tmp_path / "jacobi.ssp", fmu_dir)
    angles = (("roll", "phi"), ("pitch", "theta"), ("yaw", "psi"))
    r = fly_libcosim(ssp, stop, jac.step_size_s, {"Quadrotor": [a for _, a in angles],
                                                  "FTCEKF": [f"{a}_hat" for _, a in angles]})
    w = (r["time"] >= 3.0 - 1e-9) & (r["time"] <= 30.0 + 1e-9)
    gs = run_scenario(load_scenario("paper-s2", {"stop_time_s": stop}), tmp_path / "gs", fmu_dir,
                      progress=False)["rmse_deg"]["[3,30]"]
    for label, a in angles:
        e = (r[f"FTCEKF.{a}_hat"][w] - r[f"Quadrotor.{a}"][w] + math.pi) % (2 * math.pi) - math.pi
        got = math.degrees(math.sqrt(float(np.mean(e ** 2))))
        assert got <= 1.10 * gs[label] + 0.05, (label, got, gs[label])

"""Portability: the FMUs are self-contained.

1. A fresh virtual environment (python -m venv, no system site-packages) gets
   only numpy, scipy (the estimator core uses scipy.linalg.lapack and
   scipy.stats) and fmpy from the package index; the project is NOT installed
   there.  Each FMU is simulated alone with fmpy.simulate_fmu, and the four are
   run as the closed loop by a standalone script that uses only fmpy; the loop
   must give the master's results (same FMUs, same wiring).  About 30 s with a
   warm pip cache; skipped cleanly when pip cannot reach an index.
2. In one interpreter, FMUs and the installed project coexist: every FMU
   imports its own copy of the project modules under its unique
   ``ftcekf_<fmu>_<digest>`` package, never the installed one or another FMU's.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cosim.fmi.build import FMU_SPECS, source_digest
from cosim.fmi.master import MasterConfig, run_system
from cosim.flight.scenarios import load_scenario
from cosim.fmi.system import load_system

pytestmark = pytest.mark.fmu
NAMES = tuple(FMU_SPECS)
PACKAGES = ("numpy", "scipy", "fmpy")
# What pip prints when it cannot connect to an index.  "No matching distribution found" and
# "Could not find a version" are not among them: pip prints those after a connection failure
# too, but also, alone, when an index it reached has no matching version, which is a real
# failure of the test (the project's requirements), not a missing network.
_NETWORK = re.compile(r"(NewConnectionError|ConnectTimeoutError|Max retries exceeded|"
                      r"Temporary failure in name resolution|Name or service not known|"
                      r"Network is unreachable|Connection refused|ConnectionError|ReadTimeout|ProxyError)", re.I)


def _network_failure(pip_output: str) -> str | None:
    """The line of pip's output that shows it could not connect to an index, else None."""
    for line in pip_output.splitlines():
        if _NETWORK.search(line):
            return line.strip()
    return None


def _clean_env(home: Path) -> dict:
    """Environment without the project on any path."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "VIRTUAL_ENV", "CONDA")) and k != "PATH"}
    env["PATH"] = "/usr/bin:/bin"
    env["HOME"] = os.environ.get("HOME", str(home))
    return env


@pytest.fixture(scope="module")
def fresh_python(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fresh_venv")
    venv = root / "venv"
    base = getattr(sys, "_base_executable", None) or sys.executable
    r = subprocess.run([base, "-m", "venv", str(venv)], capture_output=True, text=True, cwd=root)
    if r.returncode != 0:  # e.g. a Python without ensurepip (Debian without python3-venv)
        pytest.skip(f"python -m venv cannot make a virtual environment here: {r.stderr.strip()[-300:]}")
    py = venv / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--disable-pip-version-check", "-q", *PACKAGES],
                       capture_output=True, text=True, cwd=root, env=_clean_env(root), timeout=900)
    if r.returncode != 0:
        out = (r.stdout + r.stderr).strip()
        line = _network_failure(out)
        if line is not None:
            pytest.skip(f"pip cannot reach a package index: {line[-300:]}")
        pytest.fail(f"pip install {' '.join(PACKAGES)} failed:\n{out[-2000:]}")
    return py


PIP_OFFLINE = """\
WARNING: Retrying (Retry(total=4, connect=None, read=None, redirect=None, status=None)) after connection \
broken by 'NewConnectionError('<pip._vendor.urllib3.connection.HTTPSConnection object at 0x7f3c2a1b>: \
Failed to establish a new connection: [Errno -3] Temporary failure in name resolution')': /simple/numpy/
ERROR: Could not find a version that satisfies the requirement numpy (from versions: none)
ERROR: No matching distribution found for numpy
"""
PIP_NO_SUCH_VERSION = """\
ERROR: Could not find a version that satisfies the requirement scipy==0.0.1 (from versions: 1.15.3, 1.17.1)
ERROR: No matching distribution found for scipy==0.0.1
"""


def test_only_a_connection_failure_of_pip_skips():
    assert "Temporary failure in name resolution" in _network_failure(PIP_OFFLINE)
    assert _network_failure(PIP_NO_SUCH_VERSION) is None       # an index answered: fail, not skip
    assert _network_failure("ERROR: Could not install packages due to an OSError: "
                            "[Errno 28] No space left on device") is None


def _run(py: Path, script: str, cwd: Path, *args) -> subprocess.CompletedProcess:
    f = cwd / "script.py"
    f.write_text(textwrap.dedent(script))
    return subprocess.run([str(py), "-I", str(f), *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=_clean_env(cwd), timeout=600)


def test_fresh_venv_has_only_numpy_scipy_fmpy_and_not_the_project(fresh_python, tmp_path):
    r = _run(fresh_python, """
        import importlib.util, json, sys
        names = ["numpy", "scipy", "fmpy", "pythonfmu", "cosim", "plant_fmu", "sensors_fmu",
                 "estimator_fmu", "controller_fmu", "fmi_support"]
        print(json.dumps({n: importlib.util.find_spec(n) is not None for n in names}))
        """, tmp_path)
    assert r.returncode == 0, r.stderr
    found = json.loads(r.stdout)
    assert found["numpy"] and found["scipy"] and found["fmpy"]
    assert not any(found[n] for n in ("pythonfmu", "cosim", "plant_fmu", "sensors_fmu", "estimator_fmu",
                                      "controller_fmu", "fmi_support")), found


@pytest.mark.parametrize("name", NAMES)
def test_each_fmu_simulates_in_the_fresh_venv(fresh_python, fmu_dir, tmp_path, name):
    r = _run(fresh_python, """
        import json, sys
        import numpy as np
        from fmpy import simulate_fmu
        res = simulate_fmu(sys.argv[1], stop_time=0.5, step_size=0.01, output_interval=0.01,
                           fmi_type="CoSimulation")
        mods = sorted(m for m in sys.modules if m.startswith("ftcekf_"))
        leaked = [m for m in ("plant_fmu", "sensors_fmu", "estimator_fmu", "controller_fmu", "fmi_support")
                  if m in sys.modules]
        vals = np.array([list(r)[1:] for r in res], dtype=float)
        print(json.dumps({"rows": len(res), "finite": bool(np.isfinite(vals).all()),
                          "modules": mods, "leaked": leaked}))
        """, tmp_path, fmu_dir / f"{name}.fmu")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["rows"] == 51 and out["finite"]
    prefix = f"ftcekf_{name.lower()}_{source_digest(FMU_SPECS[name])[:10]}"
    assert f"{prefix}.fmi_support.slave_base" in out["modules"]
    assert out["leaked"] == []


CLOSED_LOOP = """
    # Standalone Gauss-Seidel closed loop with fmpy only (no project code).
    import json, sys
    import numpy as np
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    cfg = json.load(open(sys.argv[1]))
    h, n_steps, order = cfg["step"], cfg["n_steps"], cfg["order"]
    fmus, mv, outs = {}, {}, {}
    for n in order:
        path = cfg["fmus"][n]
        md = read_model_description(path)
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=n, instanceName=n)
        f.instantiate()
        fmus[n], mv[n] = f, {v.name: v for v in md.modelVariables}
        outs[n] = [v for v in md.modelVariables if v.causality == "output"]
    bus = {}
    def setv(n, v, x):
        f = fmus[n]
        {"Real": lambda: f.setReal([v.valueReference], [float(x)]),
         "Integer": lambda: f.setInteger([v.valueReference], [int(x)]),
         "Boolean": lambda: f.setBoolean([v.valueReference], [bool(x)]),
         "String": lambda: f.setString([v.valueReference], [str(x)])}[v.type]()
    def push(n):
        for a, b, c in cfg["connections"]:
            if c[0] == n and (a, b) in bus:
                setv(n, mv[n][c[1]], bus[(a, b)])
    def pull(n):
        f = fmus[n]
        for v in outs[n]:
            g = {"Real": f.getReal, "Integer": f.getInteger, "Boolean": f.getBoolean}[v.type]
            bus[(n, v.name)] = g([v.valueReference])[0]
    for n in order:
        fmus[n].setupExperiment(startTime=0.0)
        fmus[n].enterInitializationMode()
        for k, x in cfg["parameters"].get(n, {}).items():
            setv(n, mv[n][k], x)
    for n in order:
        push(n); fmus[n].exitInitializationMode(); pull(n)
    cols = [(n, v.name) for n in order for v in outs[n]]
    rows = [[bus[c] for c in cols]]
    for k in range(n_steps):
        for n in order:
            push(n)
            fmus[n].doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            pull(n)
        rows.append([bus[c] for c in cols])
    for f in fmus.values():
        f.terminate(); f.freeInstance()
    np.save(cfg["out"], np.array(rows, dtype=float))
    json.dump([f"{a}.{b}" for a, b in cols], open(cfg["out"] + ".json", "w"))
"""


def test_closed_loop_in_the_fresh_venv_matches_the_master(fresh_python, fmu_dir, tmp_path):
    scn = load_scenario("paper-s2", {"stop_time_s": 2.0})
    system = load_system()
    params = scn.fmu_parameters()
    cfg = {"step": 0.01, "n_steps": 200, "order": list(system.order),
           "fmus": {c.name: str(fmu_dir / c.fmu_file) for c in system.components},
           "connections": [[c.start_element, c.start_connector, [c.end_element, c.end_connector]]
                           for c in system.connections],
           "parameters": params, "out": str(tmp_path / "loop.npy")}
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    r = _run(fresh_python, CLOSED_LOOP, tmp_path, tmp_path / "cfg.json")
    assert r.returncode == 0, r.stderr[-2000:]
    fresh = np.load(tmp_path / "loop.npy")
    cols = json.loads((tmp_path / "loop.npy.json").read_text())
    ref = run_system(system, fmu_dir, MasterConfig(2.0), params)
    assert ref.completed
    expected = np.column_stack([ref.column(c) for c in cols])
    assert fresh.shape == expected.shape == (201, len(cols))
    assert np.isfinite(fresh).all()
    # same FMUs, same wiring, same numpy/scipy wheels: identical to within rounding
    np.testing.assert_allclose(fresh, expected, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ one interpreter
def test_two_fmus_and_the_installed_project_coexist_in_one_interpreter(fmu_dir):
    """FTCEKF.fmu and Sensors.fmu both bundle plant_fmu and sensors_fmu; with the
    installed project imported too, three distinct module copies are used."""
    import plant_fmu.dynamics
    import sensors_fmu.models
    scn = load_scenario("paper-s2", {"stop_time_s": 1.0})
    res = run_system(load_system(), fmu_dir, MasterConfig(1.0), scn.fmu_parameters())
    assert res.completed
    pre = {n: f"ftcekf_{n.lower()}_{source_digest(FMU_SPECS[n])[:10]}" for n in NAMES}
    copies = {}
    for n in ("Quadrotor", "Sensors", "FTCEKF", "SMC"):
        mod = sys.modules.get(f"{pre[n]}.plant_fmu.dynamics")
        assert mod is not None, f"{n}.fmu did not import its own plant_fmu.dynamics"
        copies[n] = mod
    installed = sys.modules["plant_fmu.dynamics"]
    assert installed is plant_fmu.dynamics
    files = {Path(m.__file__).resolve() for m in copies.values()} | {Path(installed.__file__).resolve()}
    assert len(files) == 5                          # four bundled copies + the installed one
    # the installed project (src/ in an editable install, site-packages otherwise) is not a bundled copy
    assert "resources" not in Path(installed.__file__).resolve().parts
    assert not any(p in installed.__file__ for p in pre.values())
    for n, m in copies.items():
        assert pre[n] in m.__file__ and "resources" in Path(m.__file__).parts
    # the estimator's field constant is its own copy, equal in value to the installed one
    est_models = sys.modules[f"{pre['FTCEKF']}.sensors_fmu.models"]
    assert est_models is not sys.modules[f"{pre['Sensors']}.sensors_fmu.models"]
    assert est_models is not sensors_fmu.models
    assert tuple(est_models.MAG_FIELD_EARTH_UT) == tuple(sensors_fmu.models.MAG_FIELD_EARTH_UT)


def test_bundled_package_name_carries_the_source_digest(fmu_dir):
    import zipfile
    for n in NAMES:
        digest = source_digest(FMU_SPECS[n])
        with zipfile.ZipFile(fmu_dir / f"{n}.fmu") as z:
            init = z.read(f"resources/ftcekf_{n.lower()}_{digest[:10]}/__init__.py").decode()
            slave = z.read("resources/slavemodule.txt").decode().strip()
        assert f'SOURCE_DIGEST = "{digest}"' in init
        assert slave.startswith(f"ftcekf_{n.lower()}_{digest[:10]}")


# ------------------------------------------------------------------ a non-Python host
HOST_C = r"""
/* Minimal non-Python FMI 2.0 co-simulation host (docs/non-python-hosts.md).
   usage: host <unzipdir> <modelIdentifier> <guid> <valueReference> <steps>
   Steps 0.01 s from t = 0 with the start values and prints one Real output. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>
typedef void *C;
typedef struct {
  void (*logger)(void *, const char *, int, const char *, const char *, ...);
  void *(*alloc)(size_t, size_t);
  void (*free)(void *);
  void (*stepFinished)(void *, int);
  void *env;
} Callbacks;
static void logger(void *e, const char *inst, int st, const char *cat, const char *msg, ...) {
  fprintf(stderr, "[%d] %s: %s\n", st, inst, msg);
}
int main(int argc, char **argv) {
  char lib[4096], uri[4096];
  if (argc < 6) return 64;
  snprintf(lib, sizeof lib, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
  snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
  void *h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
  if (!h) { printf("DLOPEN_FAILED %s\n", dlerror()); return 3; }
  C (*inst)(const char *, int, const char *, const char *, const Callbacks *, int, int) =
      (C (*)(const char *, int, const char *, const char *, const Callbacks *, int, int))dlsym(h, "fmi2Instantiate");
  int (*setup)(C, int, double, double, int, double) = (int (*)(C, int, double, double, int, double))dlsym(h, "fmi2SetupExperiment");
  int (*enter)(C) = (int (*)(C))dlsym(h, "fmi2EnterInitializationMode");
  int (*exitm)(C) = (int (*)(C))dlsym(h, "fmi2ExitInitializationMode");
  int (*step)(C, double, double, int) = (int (*)(C, double, double, int))dlsym(h, "fmi2DoStep");
  int (*getr)(C, const unsigned *, size_t, double *) = (int (*)(C, const unsigned *, size_t, double *))dlsym(h, "fmi2GetReal");
  int (*term)(C) = (int (*)(C))dlsym(h, "fmi2Terminate");
  void (*freei)(C) = (void (*)(C))dlsym(h, "fmi2FreeInstance");
  Callbacks cb = {logger, calloc, free, NULL, NULL};
  C c = inst("host", 1 /* fmi2CoSimulation */, argv[3], uri, &cb, 0, 0);
  if (!c) { printf("INSTANTIATE_FAILED\n"); fflush(stdout); _exit(4); }
  int s = setup(c, 0, 0.0, 0.0, 0, 0.0) | enter(c) | exitm(c);
  unsigned vr = (unsigned)atoi(argv[4]);
  int n = atoi(argv[5]);
  for (int k = 0; k < n && s == 0; k++) s = step(c, k * 0.01, 0.01, 1);
  double v = 0.0;
  s |= getr(c, &vr, 1, &v);
  printf("STATUS %d VALUE %.17g\n", s, v);
  term(c);
  freei(c);
  fflush(stdout);
  /* pythonfmu 0.7.0 finalizes Python at unload; with numpy loaded that can abort the
     process at exit, after every FMI call has returned: leave with _exit. */
  _exit(s);
}
"""


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    import shutil
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the non-Python host")
    d = tmp_path_factory.mktemp("c_host")
    (d / "host.c").write_text(HOST_C)
    r = subprocess.run([cc, "-O1", "-o", str(d / "host"), str(d / "host.c"), "-ldl"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return d / "host"


def _libpython() -> Path:
    import sysconfig
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        pytest.skip("this Python is built without a shared libpython: non-Python hosts cannot load the FMUs")
    lib = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
    assert lib.exists(), lib
    return lib


@pytest.mark.parametrize("name,variable", [("Quadrotor", "z"), ("Sensors", "mag_x"), ("FTCEKF", "psi_hat"),
                                           ("SMC", "u1")])
def test_a_c_host_runs_each_fmu_with_libpython_preloaded(c_host, fresh_python, fmu_dir, tmp_path, name, variable):
    """The facts of docs/non-python-hosts.md: the binary does not link libpython (dlopen
    fails on a Py* symbol), LD_LIBRARY_PATH does not help, LD_PRELOAD of libpython +
    PYTHONHOME + PYTHONPATH (numpy, scipy) does, and the value equals fmpy's."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from cosim.fmi.archive import extract_fmu
    lib = _libpython()
    fmu = fmu_dir / f"{name}.fmu"
    md = read_model_description(str(fmu))
    vr = next(v.valueReference for v in md.modelVariables if v.name == variable)
    d = extract_fmu(fmu, tmp_path / "x")
    argv = [str(c_host), str(d), name, md.guid, str(vr), "100"]
    site = subprocess.run([str(fresh_python), "-c", "import numpy, os; print(os.path.dirname(os.path.dirname("
                           "numpy.__file__)))"], capture_output=True, text=True, check=True).stdout.strip()
    # the BLAS kernel choice travels with the host's environment, as it would for a user: on a
    # machine with OPENBLAS_CORETYPE set, a host without it runs OpenBLAS's kernels for the
    # detected CPU and the estimate differs in its last digits (seen: psi_hat -1.0471975511965812
    # against -1.0471975511965719), a difference of machines, not of hosts
    blas = {k: v for k, v in os.environ.items() if k.startswith(("OPENBLAS_", "GOTO", "OMP_", "MKL_"))}
    base = {"PATH": "/usr/bin:/bin", **blas}
    bare = subprocess.run(argv, capture_output=True, text=True, env=base, timeout=120)
    assert bare.returncode == 3 and re.search(r"undefined symbol: _?Py", bare.stdout), bare.stdout
    libpath = subprocess.run(argv, capture_output=True, text=True, timeout=120,
                             env={**base, "LD_LIBRARY_PATH": str(lib.parent)})
    assert libpath.returncode == 3 and "undefined symbol" in libpath.stdout
    env = {**base, "LD_PRELOAD": str(lib), "PYTHONHOME": sys.base_prefix, "PYTHONPATH": site}
    ok = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300)
    assert ok.returncode == 0 and ok.stdout.startswith("STATUS 0 VALUE "), (ok.stdout, ok.stderr[-2000:])
    value = float(ok.stdout.split()[-1])
    f = FMU2Slave(guid=md.guid, unzipDirectory=str(extract_fmu(fmu, tmp_path / "y")),
                  modelIdentifier=name, instanceName="ref")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    for k in range(100):
        f.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
    expected = f.getReal([vr])[0]
    f.terminate()
    f.freeInstance()
    assert value == expected

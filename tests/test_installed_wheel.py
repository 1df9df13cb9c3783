"""The wheel, installed as a user installs it, has every module its commands import.

The wheel is built (``pip wheel --no-deps``) from a copy of the checkout's files (not from
the checkout itself: setuptools' build/ folder there may hold modules of an earlier build
that the wheel would pick up), installed with its dependencies from the package index into
a fresh virtual environment, and every ``ftcekf`` command is run by the installed console
script from a folder outside the checkout, with no Python path pointing at it: every
subcommand's ``--help``, then a few seconds of real work for build, run, estimate,
export-ssp and run of the archive, campaign (2 runs, with the FMU cross-check) and tune.

Skipped only when pip cannot reach the package index (tests/venv_helpers.py).  About a
minute with a warm pip cache, most of it the installation.
"""
from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from venv_helpers import NETWORK_ERROR, clean_env, make_venv, pip

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

pytestmark = pytest.mark.fmu
REPO = Path(__file__).resolve().parents[1]
#: Never copied into the build folder: build products, environments, caches, results.
NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", "venv", "build", "dist", "*.egg-info", "__pycache__",
                                    ".pytest_cache", ".hypothesis", "results", "*.fmu", ".coverage*")


def _package_files(tree: Path) -> list[str]:
    """Every file of the project's packages in a copy of the checkout, as its path in
    site-packages (cosim/... as is, src/<package>/... without src/)."""
    files = []
    for base, top in ((tree, tree / "cosim"), (tree / "src", tree / "src")):
        for f in top.rglob("*"):
            rel = f.relative_to(base)
            if f.is_file() and "__pycache__" not in rel.parts and not rel.parts[0].endswith(".egg-info"):
                files.append(rel.as_posix())
    return files


class Installed:
    """The virtual environment with the wheel installed, the copy of the checkout it was
    built from, and a work folder outside the checkout."""

    def __init__(self, python: Path, src: Path, work: Path):
        self.python, self.src, self.work = python, src, work
        self.ftcekf = python.parent / "ftcekf"
        self.cache = work.parent / "cache"          # the per-user cache of these commands

    def run(self, *args, timeout: float = 300) -> subprocess.CompletedProcess:
        """``ftcekf ARGS`` in the work folder."""
        return subprocess.run([str(self.ftcekf), *map(str, args)], capture_output=True, text=True,
                              cwd=self.work, env={**clean_env(self.work), "FTCEKF_CACHE_DIR": str(self.cache)},
                              timeout=timeout)

    def ok(self, *args, timeout: float = 300) -> subprocess.CompletedProcess:
        r = self.run(*args, timeout=timeout)
        assert r.returncode == 0, f"ftcekf {' '.join(map(str, args))}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
        return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    root = tmp_path_factory.mktemp("installed_wheel")
    assert REPO not in root.parents
    src, dist = root / "checkout", root / "dist"
    shutil.copytree(REPO, src, ignore=NOT_SOURCE)
    python = make_venv(root)
    pip(python, "wheel", "--no-deps", "-q", "-w", str(dist), str(src), cwd=root)
    wheels = sorted(dist.glob("ftcekf_cosim-*.whl"))
    assert len(wheels) == 1, wheels
    # --no-compile: a quarter fewer files to write and delete (imports compile what they use)
    pip(python, "install", "-q", "--no-compile", str(wheels[0]), cwd=root)
    work = root / "work"
    work.mkdir()
    yield Installed(python, src, work)
    shutil.rmtree(root, ignore_errors=True)      # ~0.5 GB, mostly the dependencies


@pytest.fixture(scope="module")
def fmus(installed) -> Path:
    """``ftcekf build`` with its default folder: outside the checkout, the per-user cache, once
    per version, said where (issue 32, item 8; no fmus/ in the folder the command runs in)."""
    r = installed.ok("build")
    d = installed.cache / "fmus" / "0.1.0"
    for name in ("Quadrotor", "Sensors", "FTCEKF", "SMC"):
        assert (d / f"{name}.fmu").stat().st_size > 0
        assert f"built {d}/{name}.fmu" in r.stdout, r.stdout
    assert not (installed.work / "fmus").exists()
    return d


def test_the_project_is_imported_from_the_venv_not_the_checkout(installed):
    """Every package of the checkout imports, from the venv's site-packages; every file is there."""
    sources = _package_files(installed.src)
    packages = sorted(str(Path(rel).parent).replace("/", ".") for rel in sources if rel.endswith("/__init__.py"))
    assert {"cosim.cli", "cosim.studies.campaign", "estimator_fmu"} <= set(packages)   # found them
    r = subprocess.run([str(installed.python), "-c",
                        "import importlib, json, sys, sysconfig\n"
                        "print(json.dumps({'site': sysconfig.get_paths()['purelib'],"
                        " 'files': {m: importlib.import_module(m).__file__ for m in sys.argv[1:]}}))", *packages],
                       capture_output=True, text=True, cwd=installed.work, env=clean_env(installed.work))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    site = Path(out["site"]).resolve()
    for mod, f in out["files"].items():
        f = Path(f).resolve()
        assert site in f.parents and REPO not in f.parents, (mod, f)
    missing = [rel for rel in sources if not (site / rel).is_file()]
    assert missing == [], missing                    # modules and package data (the SSD)


def _readme_commands() -> set[str]:
    cmds = set(re.findall(r"^\| `ftcekf ([a-z][a-z-]*)", (REPO / "README.md").read_text(), re.M))
    assert len(cmds) >= 9, cmds                      # the table is there and parsed
    return cmds


def test_every_command_answers_help(installed):
    top = installed.ok("--help").stdout
    listed = re.findall(r"^  ([a-z][a-z-]*)  ", top.split("Commands:", 1)[1], re.M)
    assert set(listed) >= _readme_commands(), (sorted(listed), sorted(_readme_commands()))
    for cmd in listed:
        r = installed.ok(cmd, "--help")
        assert r.stdout.startswith(f"Usage: ftcekf {cmd} "), r.stdout
    assert installed.ok("--version").stdout.strip().endswith("0.1.0")


def test_build_writes_the_four_fmus(fmus):
    assert sorted(p.name for p in fmus.iterdir()) == ["FTCEKF.fmu", "Quadrotor.fmu", "SMC.fmu", "Sensors.fmu"]


def _columns(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def test_run_and_the_exported_ssp_give_the_same_flight(installed, fmus):
    installed.ok("run", "paper-s2", "--stop-time", 2, "--out", "s2")
    s = json.loads((installed.work / "s2" / "summary.json").read_text())
    assert s["completed"] and s["stop_time_s"] == 2.0 and s["end_time_s"] == pytest.approx(2.0)
    cols = _columns(installed.work / "s2" / "results.csv")
    assert len(cols["time"]) == 201 and cols["time"][-1] == pytest.approx(2.0)

    r = installed.ok("export-ssp", "paper-s2", "--stop-time", 2, "--out", "s2.ssp")
    assert "4 FMUs" in r.stdout and (installed.work / "s2.ssp").stat().st_size > 0
    installed.ok("run", "s2.ssp", "--out", "s2-ssp")
    assert ((installed.work / "s2-ssp" / "results.csv").read_bytes()
            == (installed.work / "s2" / "results.csv").read_bytes())


def test_estimate_on_a_slice_of_the_example_log(installed, fmus):
    """7 s of the example log (the gyro fails at 6 s): one estimate per row, the switch to CEKF2 after 6 s."""
    lines = (REPO / "examples" / "sensor_log.csv").read_text().splitlines(keepends=True)[:702]
    (installed.work / "log.csv").write_text("".join(lines))
    installed.ok("estimate", "log.csv", "--out", "est.csv")
    est = _columns(installed.work / "est.csv")
    assert len(est["time"]) == 701 and est["time"][-1] == pytest.approx(7.0)
    switched = [t for t, m in zip(est["time"], est["active_mode"]) if m == 2]
    assert switched and 6.0 < switched[0] < 6.5 and est["fault_flag"][-1] == 1


def test_campaign_of_two_runs_with_the_fmu_cross_check(installed, fmus):
    r = installed.ok("campaign", REPO / "examples" / "campaigns" / "00_smoke.toml", "--runs", 1,
                     "--workers", 2, "--verify-fmu", 1, "--quiet", "--out", "camp")
    camp = installed.work / "camp"
    assert sorted(p.name for p in (camp / "runs").iterdir()) == ["d00000-c000.json", "d00000-c001.json"]
    for f in (camp / "runs").iterdir():
        m = json.loads(f.read_text())["metrics"]
        assert m["error"] == "" and m["completed"], (f.name, m)
    rows = list(csv.DictReader(open(camp / "runs.csv", newline="")))
    assert len(rows) == 2
    v = json.loads((camp / "verify_fmu.json").read_text())
    assert len(v["runs"]) == 1 and v["all_identical"], v
    for name in ("campaign.json", "report.md", "summary.json", "rmse.png"):
        assert (camp / name).stat().st_size > 0, name
    assert "bit-identical" in r.stdout
    installed.ok("campaign-report", "camp")


def test_tune_with_a_tiny_budget_and_fly_its_result(installed, fmus):
    r = installed.ok("tune", "filter", "--wolves", 3, "--iterations", 1, "--horizon", 2, "--check-time", 2,
                     "--quiet", "--out", "tuned.toml")
    assert "after 6 evaluations" in r.stdout, r.stdout
    tuned = tomllib.loads((installed.work / "tuned.toml").read_text())
    assert tuned["meta"]["evaluations"] == 6 and tuned["parameters"]["FTCEKF"]["q_preset"] == "custom"
    for name in ("report.md", "convergence.png"):
        assert (installed.work / "tuned_report" / name).stat().st_size > 0, name
    installed.ok("run", "paper-s2", "--stop-time", 2, "--tuned", "tuned.toml", "--out", "s2-tuned")
    s = json.loads((installed.work / "s2-tuned" / "summary.json").read_text())
    assert s["completed"] and s["scenario_config"]["parameters"]["FTCEKF"] == tuned["parameters"]["FTCEKF"]


# ---------------------------------------------------------------- when the test skips
#: Abridged pip 23-24 outputs: the index unreachable, and an index that answered but has no fitting version.
PIP_OFFLINE = """WARNING: Retrying (Retry(total=4, connect=None, read=None, redirect=None, status=None)) after \
connection broken by 'NewConnectionError('<pip._vendor.urllib3.connection.HTTPSConnection object at 0x7f>: \
Failed to establish a new connection: [Errno -3] Temporary failure in name resolution')': /simple/numpy/
ERROR: Could not find a version that satisfies the requirement numpy>=1.24 (from versions: none)
ERROR: No matching distribution found for numpy>=1.24"""
PIP_NO_VERSION = """ERROR: Ignored the following versions that require a different python version: 2.5.0 Requires-Python >=3.12
ERROR: Could not find a version that satisfies the requirement numpy==0.0.1 (from versions: 1.3.0, 2.4.6)
ERROR: No matching distribution found for numpy==0.0.1"""


def test_only_a_connection_error_counts_as_offline():
    assert NETWORK_ERROR.search(PIP_OFFLINE)
    assert not NETWORK_ERROR.search(PIP_NO_VERSION)


def test_a_version_pip_cannot_find_fails_instead_of_skipping(tmp_path):
    """One look-up on the real index (skipped, like the wheel test, if it cannot be reached)."""
    with pytest.raises(pytest.fail.Exception, match="No matching distribution found for numpy==0.0.1"):
        pip(Path(sys.executable), "download", "--no-deps", "-d", str(tmp_path), "numpy==0.0.1", cwd=tmp_path,
            timeout=300)

"""Reliability (issue 6): bad input, faulty FMUs, interrupted runs lose nothing.

* every FMU refuses bad parameters at initialization with a message naming the
  variable and the allowed range; the master reports "<Instance>:
  initialization failed: <message>" and the CLI exits 2;
* the call-sequence checks (doStep start time, step size) through fmpy;
* run-time non-finite inputs: estimator skips and says so once, controller
  holds, plant discards with the reason;
* the master stops at the failing step, names the FMU, the time and the
  reason, keeps every row; an interrupted run (SIGINT, SIGKILL) never leaves a
  truncated or corrupt result file; exit codes 0 / 1 / 2;
* archives: zip-slip and missing modelDescription.xml refused, temporary
  folders removed, also after a failing run.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import one_error_line

from cosim.fmi.archive import ArchiveError, atomic_write_bytes, extract_fmu, read_member
from cosim.fmi.master import BadParameter, MasterConfig, _Instance, run_system
from cosim.flight.results import read_csv
from cosim.flight.runner import run_scenario
from cosim.flight.scenarios import load_scenario
from cosim.fmi.system import load_system

pytestmark = pytest.mark.fmu
H = 0.01
REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------- helpers
def ftcekf(*args, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO)


def write_toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path




@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """tempfile's folder for this test only, so leftovers can be counted."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


class FmuUnderTest:
    """One FMU through fmpy (the master's raw instance, with its log capture)."""

    def __init__(self, fmu_dir: Path, name: str, where: Path):
        self.logs: list[str] = []
        self.inst = _Instance(name, Path(fmu_dir) / f"{name}.fmu", where / name, self.logs.append)
        self.vr = {v.name: v.valueReference for v in self.inst.md.modelVariables}

    def init(self, **params):
        f = self.inst.fmu
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        for k, v in params.items():
            self.inst.set_parameter(k, v)
        f.exitInitializationMode()

    def set(self, **reals):
        self.inst.fmu.setReal([self.vr[k] for k in reals], list(reals.values()))

    def get(self, *names):
        return self.inst.fmu.getReal([self.vr[n] for n in names])

    def step(self, t, h=H) -> int:
        # the master's own fmi2DoStep pointer: the raw status, where fmpy's doStep would raise
        return self.inst.raw["fmi2DoStep"](self.inst.c_raw, ctypes.c_double(t), ctypes.c_double(h), 1)

    def close(self):
        if not self.inst.fatal:
            self.inst.fmu.terminate()
            self.inst.fmu.freeInstance()


@pytest.fixture
def open_fmu(fmu_dir, tmp_path):
    made = []

    def _open(name):
        f = FmuUnderTest(fmu_dir, name, tmp_path / f"unzip{len(made)}")
        made.append(f)
        return f
    yield _open
    for f in made:
        f.close()


# -------------------------------------------- 1. parameters at initialization
BAD_PARAMETERS = [
    ("Quadrotor", "m", 0.0, "m = 0.0: must be > 0"),
    ("Quadrotor", "Ix", float("nan"), "Ix = nan: must be a finite number"),
    ("Quadrotor", "Kfdx", -1e-3, "Kfdx = -0.001: must be >= 0"),
    ("Quadrotor", "phi_0", 2.0, "phi_0 = 2.0: must be in (-pi/2, pi/2) rad"),
    ("Quadrotor", "z_dot_0", 1e3, "z_dot_0 = 1000.0: must be in [-200, 200] m/s"),
    ("Sensors", "step_size_s", 0.0, "step_size_s = 0.0: must be finite and > 0 s"),
    ("Sensors", "step_size_s", -0.01, "step_size_s = -0.01: must be finite and > 0 s"),
    ("Sensors", "fault_mode", "boom", "fault_mode = 'boom': must be one of ("),
    ("Sensors", "fault_axes", "xw", "fault_axes = 'xw': must be a non-empty subset of 'xyz'"),
    ("Sensors", "fault_probability", 1.5, "fault_probability: must be in [0, 1], got 1.5"),
    ("Sensors", "sigma_gyro_rad_s", -0.1, "sigma_gyro_rad_s = -0.1: must be a finite number >= 0.0 [rad/s]"),
    ("FTCEKF", "R2", -0.05, "R2: must be > 0, got -0.05"),
    ("FTCEKF", "Q1", -1.0, "Q1 = -1.0: must be a finite number >= 0.0 [rad2]"),
    ("FTCEKF", "mu", 0.0, "mu: must be > 0, got 0.0"),
    ("FTCEKF", "step_size_s", 0.0, "step_size_s = 0.0: must be finite and > 0 s"),
    ("FTCEKF", "P0", float("inf"), "P0: must be finite, got inf"),
    ("SMC", "k_phi", 0.0, "k_phi = 0.0: must be a finite number > 0"),
    ("SMC", "step_size_s", -0.01, "step_size_s = -0.01: must be a finite number > 0"),
    ("SMC", "m", 0.0, "m = 0.0: must be > 0"),
    ("SMC", "hover_z", float("nan"), "hover_z = nan: must be a finite number [m]"),
    ("SMC", "trajectory", "circle", "trajectory = 'circle': must be one of ('helix', 'hover')"),
]


@pytest.mark.parametrize("inst,name,value,message", BAD_PARAMETERS,
                         ids=[f"{i}.{n}={v!r}" for i, n, v, _ in BAD_PARAMETERS])
def test_bad_parameter_refused_by_the_fmu_with_name_and_range(open_fmu, inst, name, value, message):
    f = open_fmu(inst)
    f.init(**{name: value})
    errors = [ln for ln in f.logs if ln.startswith("[error]")]
    assert errors == [f"[error] {inst}: {message}"] or (len(errors) == 1 and message in errors[0]), f.logs
    # the instance refuses to step, with the reason
    f.logs.clear()
    f.step(0.0)
    assert any("without a successful initialization" in ln for ln in f.logs if ln.startswith("[error]"))


@pytest.mark.parametrize("inst,name,value,message", BAD_PARAMETERS[::3],
                         ids=[f"{i}.{n}" for i, n, _, _ in BAD_PARAMETERS[::3]])
def test_master_reports_initialization_failure(fmu_dir, inst, name, value, message):
    with pytest.raises(BadParameter) as e:
        run_system(load_system(), fmu_dir, MasterConfig(0.1), {inst: {name: value}})
    assert str(e.value).startswith(f"{inst}: initialization failed: ")
    assert message in str(e.value)


@pytest.mark.parametrize("section,line,needle", [
    ("Quadrotor", "m = 0.0", "Quadrotor: initialization failed: m = 0.0: must be > 0"),
    ("FTCEKF", "mu = -1.0", "FTCEKF: initialization failed: mu: must be > 0, got -1.0"),
    ("Sensors", 'fault_axes = "q"', "Sensors: initialization failed: fault_axes = 'q': must be a non-empty"),
    ("SMC", "sigma_z = 0.0", "SMC: initialization failed: sigma_z = 0.0: must be a finite number > 0"),
])
def test_cli_bad_fmu_parameter_exits_2_with_the_fmu_message(tmp_path, fmu_dir, section, line, needle):
    toml = write_toml(tmp_path / "s.toml", f'stop_time_s = 0.5\n[parameters.{section}]\n{line}\n')
    out = tmp_path / "o"
    p = ftcekf("run", str(toml), "--out", str(out), "--fmu-dir", str(fmu_dir))
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert one_error_line(p) == f"ftcekf: error: {needle}" or needle in one_error_line(p)
    assert not (out / "results.csv").exists()       # bad input: nothing written


# ------------------------------------------------ doStep call sequence (fmpy)
@pytest.mark.parametrize("name", ["Quadrotor", "Sensors", "FTCEKF", "SMC"])
def test_dostep_wrong_start_time_or_step_is_an_error(open_fmu, name):
    f = open_fmu(name)
    f.init()
    assert f.step(0.0) == 0                                       # ok
    assert f.step(0.5) != 0                                       # expected 0.01
    err = [ln for ln in f.logs if ln.startswith("[error]")]
    assert err and f"{name}: doStep currentCommunicationPoint = 0.5 s, expected 0.01 s" in err[-1]
    for h in (0.0, -0.01):
        g = open_fmu(name)
        g.init()
        assert g.step(0.0, h) != 0
        err = [ln for ln in g.logs if ln.startswith("[error]")]
        assert err == [f"[error] {name}: doStep communicationStepSize = {h!r} s, must be > 0"], g.logs
        assert g.step(0.0) != 0                                   # latched: no further step


# --------------------------------------------- non-finite inputs at run time
def test_plant_discards_with_reason_on_non_finite_input_and_envelope(open_fmu):
    f = open_fmu("Quadrotor")
    f.init()
    f.set(u1=float("nan"))
    assert f.step(0.0) == 2                                        # fmi2Discard
    assert any(ln.startswith("[discard] Quadrotor: t = 0.01 s: non-finite input") for ln in f.logs), f.logs
    g = open_fmu("Quadrotor")
    g.init()
    g.set(u1=200.0)                                                # ~ 40 g upwards
    statuses = []
    for k in range(100):
        statuses.append(g.step(k * H))
        if statuses[-1] != 0:
            break
    assert statuses[0] == 0 and statuses[-1] == 2 and len(statuses) > 10
    msg = [ln for ln in g.logs if ln.startswith("[discard]")][0]
    assert "state left the physical envelope (|z_dot| =" in msg and "m/s > 200" in msg
    # the state before the failing step is kept
    assert math.isfinite(g.get("z_dot")[0]) and g.get("z_dot")[0] <= 200.0


def test_controller_holds_last_command_on_non_finite_feedback(open_fmu):
    f = open_fmu("SMC")
    f.init()
    for k in range(5):
        assert f.step(k * H) == 0
    u_before = f.get("u1", "u2", "u3", "u4")
    f.set(theta=float("nan"))
    assert f.step(5 * H) == 0
    assert f.get("u1", "u2", "u3", "u4") == u_before
    warn = [ln for ln in f.logs if ln.startswith("[warning] SMC:")]
    assert len(warn) == 1 and "theta" in warn[0] and "holding the last command" in warn[0]
    assert f.step(6 * H) == 0                                      # still bad: logged once only
    assert len([ln for ln in f.logs if ln.startswith("[warning]")]) == 1
    hold = f.inst.fmu.getBoolean([f.vr["hold_flag"]])[0]
    assert hold


def test_estimator_skips_nan_gyro_and_says_so_once(fmu_dir):
    """A Sensors "nan" gyro fault from 1 s: the FTCEKF FMU warns once per
    channel, keeps estimating, and the run completes."""
    params = {"Sensors": {"fault_sensor": "gyro", "fault_mode": "nan", "fault_axes": "xz",
                          "fault_time_s": 1.0}}
    res = run_system(load_system(), fmu_dir, MasterConfig(3.0), params)
    assert res.completed, res.end_reason
    # (FTCEKF.fmu with nothing set flies the robust preset, which notes the wind states it left off)
    warn = [ln for ln in res.logs if ln.startswith("[warning] FTCEKF:") and "robust:" not in ln]
    assert len(warn) == 2, warn
    assert any("non-finite gyro_x reading skipped" in w for w in warn)
    assert any("non-finite gyro_z reading skipped" in w for w in warn)
    assert not any("gyro_y" in w for w in warn)
    t = res.column("time")
    assert np.isnan(res.column("Sensors.gyro_x")[t > 1.0 + 1e-9]).all()
    for v in ("phi_hat", "theta_hat", "psi_hat"):
        assert np.isfinite(res.column(f"FTCEKF.{v}")).all()


# -------------------------------------- 2. master: stop, name, keep the rows
HUGE_FAULT = """base = "paper-s1"
name = "huge-fault"
stop_time_s = 20.0
[fault]
sensor = "gyro"
mode = "bias"
magnitude = 1000.0
time_s = 1.0
"""


def check_rows(results: Path, end_time_s: float):
    cols, data = read_csv(results)
    n = int(round(end_time_s / H)) + 1
    assert data.shape == (n, len(cols))
    assert np.allclose(data[:, 0], np.arange(n) * H, atol=1e-9, rtol=0)
    assert np.isfinite(data[:, [i for i, c in enumerate(cols) if c.startswith("Quadrotor.")]]).all()
    return cols, data


def test_plant_envelope_exit_ends_run_early_with_fmu_time_and_reason(tmp_path, fmu_dir):
    toml = write_toml(tmp_path / "huge.toml", HUGE_FAULT)
    out = tmp_path / "o"
    p = ftcekf("run", str(toml), "--out", str(out), "--fmu-dir", str(fmu_dir))
    assert p.returncode == 1, (p.stdout, p.stderr)
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False
    m = re.match(r"Quadrotor fmi2DoStep returned discard at t = ([0-9.]+) s: \[discard\] Quadrotor: "
                 r"t = ([0-9.]+) s: (roll|pitch) angle left \(-pi/2, pi/2\)", s["end_reason"])
    assert m, s["end_reason"]
    t_fail = float(m.group(1))
    assert 1.0 < t_fail < 20.0 and abs(float(m.group(2)) - (t_fail + H)) < 1e-6
    assert s["end_time_s"] == pytest.approx(t_fail)
    check_rows(out / "results.csv", t_fail)
    assert "ENDED EARLY" in p.stdout and f"end reason: {s['end_reason']}" in p.stdout
    assert any("angle left" in ln for ln in s["fmu_log_tail"])


def test_fmu_error_during_stepping_ends_run_with_its_log_line(fmu_dir):
    """Sensors discretised at 0.02 s, master at 0.01 s: the Sensors FMU refuses
    the first doStep with fmi2Error; the initial row is kept."""
    res = run_system(load_system(), fmu_dir, MasterConfig(1.0), {"Sensors": {"step_size_s": 0.02, "gps_rate_hz": 50.0}})
    assert not res.completed
    assert res.end_reason == ("Sensors fmi2DoStep returned error at t = 0 s: [error] Sensors: "
                              "communicationStepSize = 0.01 s: must equal step_size_s = 0.02 s")
    assert res.data.shape[0] == 1 and res.end_time_s == 0.0
    # the plant stepped before the sensors in that step, but no row is half-written
    assert np.isfinite(res.data).all()


def test_master_exception_keeps_rows(fmu_dir, private_tmp):
    def progress(k):
        if k == 50:
            raise RuntimeError("progress callback failed")
    res = run_system(load_system(), fmu_dir, MasterConfig(2.0), progress=progress)
    assert not res.completed
    assert res.end_reason == "master error at t = 0.49 s: RuntimeError: progress callback failed"
    assert res.data.shape[0] == 51 and res.end_time_s == pytest.approx(0.5)
    assert list(private_tmp.iterdir()) == []


def test_sigint_in_process_stops_between_steps(fmu_dir, private_tmp):
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT has a non-default handler in this process")

    def progress(k):
        if k == 30:
            os.kill(os.getpid(), signal.SIGINT)
    res = run_system(load_system(), fmu_dir, MasterConfig(2.0), progress=progress)
    assert not res.completed
    assert res.end_reason == "interrupted by the user (SIGINT) at t = 0.3 s"
    assert res.data.shape[0] == 31
    assert not any("[fatal]" in ln for ln in res.logs)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler      # restored
    assert list(private_tmp.iterdir()) == []


def _start_run(out: Path, fmu_dir: Path, env: dict):
    p = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "paper-s2", "--out", str(out),
                          "--fmu-dir", str(fmu_dir), "--force"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=REPO,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err: list[str] = []

    def reader():
        while True:
            c = p.stderr.read(64)
            if not c:
                return
            err.append(c)
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    return p, err, th


def _wait_for_progress(p, err, steps: int, timeout_s: float = 300.0) -> int:
    """Wait until the run's progress bar shows >= ``steps`` steps of 20000."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        done = [int(n) for n in re.findall(r"(\d+)/20000", "".join(err))]
        if done and max(done) >= steps:
            assert max(done) < 20000, "the run finished before it could be interrupted"
            return max(done)
        assert p.poll() is None, "".join(err)
        time.sleep(0.05)
    raise AssertionError("no progress")


def _private_env(tmp_path) -> tuple[dict, Path]:
    t = tmp_path / "proc_tmp"
    t.mkdir()
    env = dict(os.environ, TMPDIR=str(t))
    return env, t


def test_sigkill_mid_run_leaves_the_old_results_intact(tmp_path, fmu_dir):
    """A SIGKILL mid-flight: the older results.csv/summary.json pair stays as it was,
    results.partial.csv holds the rows flown (at most one chunk behind the step the
    progress bar showed), nothing is left in the temporary folder, and a new run
    into the folder is refused (exit 2) rather than mixed with those rows."""
    from cosim.fmi.master import CHUNK_ROWS
    from cosim.flight.results import iter_csv_blocks
    out = tmp_path / "o"
    p = ftcekf("run", "paper-s2", "--out", str(out), "--stop-time", "1.0", "--fmu-dir", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    assert set(before) == {"results.csv", "summary.json"}
    env, ptmp = _private_env(tmp_path)
    proc, err, th = _start_run(out, fmu_dir, env)
    seen = _wait_for_progress(proc, err, 1000)
    proc.kill()
    proc.wait(timeout=60)
    th.join(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    from cosim.flight.results import _locked_by_another
    t_end = time.monotonic() + 60       # the results writer process drains the pipe, then exits
    while _locked_by_another(out / "results.partial.csv") and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not _locked_by_another(out / "results.partial.csv")
    done = [int(n) for n in re.findall(r"(\d+)/20000", "".join(err))]
    after = {f.name: f.read_bytes() for f in out.iterdir()}
    partial = after.pop("results.partial.csv")
    assert after == before                                  # the old pair untouched, no temp file
    assert list(ptmp.iterdir()) == []                       # nothing left in the temporary folder
    data = np.vstack([b for _, b in iter_csv_blocks(out / "results.partial.csv")])
    assert partial.endswith(b"\n")                         # whole rows only
    # at most one chunk behind the last step the bar showed before the kill (the bar lags)
    assert max(done) - CHUNK_ROWS <= len(data) - 1 and seen <= max(done)
    assert np.allclose(data[:, 0], np.arange(len(data)) * H, atol=1e-9, rtol=0)
    cols, old = read_csv(out / "results.csv")
    assert old.shape == (101, len(cols)) and json.loads(after["summary.json"])["completed"] is True
    again = ftcekf("run", "paper-s2", "--out", str(out), "--stop-time", "1.0", "--fmu-dir", str(fmu_dir))
    assert again.returncode == 2
    line = one_error_line(again)
    assert f"results.partial.csv holds {len(data)} rows up to t = {data[-1, 0]:g} s" in line, line
    assert {f.name: f.read_bytes() for f in out.iterdir()} == {**before, "results.partial.csv": partial}


def test_sigint_mid_run_writes_partial_results_and_exits_1(tmp_path, fmu_dir):
    out = tmp_path / "o"
    p = ftcekf("run", "paper-s2", "--out", str(out), "--stop-time", "1.0", "--fmu-dir", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    env, ptmp = _private_env(tmp_path)
    proc, err, th = _start_run(out, fmu_dir, env)
    _wait_for_progress(proc, err, 1000)
    proc.send_signal(signal.SIGINT)
    # stderr belongs to the reader thread: read only stdout here (communicate() would read
    # stderr too, racing the thread and possibly closing the pipe under it)
    stdout = proc.stdout.read()
    proc.wait(timeout=300)
    th.join(timeout=10)
    assert proc.returncode == 1, (stdout, "".join(err))
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False
    m = re.fullmatch(r"interrupted by the user \(SIGINT\) at t = ([0-9.]+) s", s["end_reason"])
    assert m, s["end_reason"]
    t_stop = float(m.group(1))
    assert 10.0 <= t_stop < 200.0 and s["end_time_s"] == pytest.approx(t_stop)
    check_rows(out / "results.csv", t_stop)
    assert "ENDED EARLY" in stdout and "interrupted by the user (SIGINT)" in stdout
    assert "Traceback" not in "".join(err) and "fatal" not in "".join(err)
    assert list(ptmp.iterdir()) == []                       # temporary folders removed
    # every row flown is in results.csv, which the summary names, flagged as interrupted
    assert s["interrupted"] is True and s["results_rows"] == int(round(t_stop / H)) + 1
    assert sorted(f.name for f in out.iterdir()) == ["results.csv", "summary.json"]
    from cosim.flight.results import check_pair
    assert check_pair(out) is None


def test_atomic_write_failure_keeps_old_file(tmp_path, monkeypatch):
    target = tmp_path / "results.csv"
    target.write_bytes(b"time\n0\n")

    def boom(fd):
        raise OSError("disk full")
    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"time\n0\n0.01\n")
    assert target.read_bytes() == b"time\n0\n"
    assert [f.name for f in tmp_path.iterdir()] == ["results.csv"]      # no temp file left


# ---------------------------------------------------------- exit codes (CLI)
def test_exit_codes_0_1_2_with_messages(tmp_path, fmu_dir):
    ok = ftcekf("run", "nominal", "--out", str(tmp_path / "a"), "--stop-time", "0.5",
                "--fmu-dir", str(fmu_dir))
    assert ok.returncode == 0 and "nominal: completed at t = 0.5 s" in ok.stdout, ok.stderr
    early = ftcekf("run", str(write_toml(tmp_path / "h.toml", HUGE_FAULT)), "--out", str(tmp_path / "b"),
                   "--fmu-dir", str(fmu_dir))
    assert early.returncode == 1 and "huge-fault: ENDED EARLY at t = " in early.stdout
    assert "end reason: Quadrotor fmi2DoStep returned discard" in early.stdout
    bad = ftcekf("run", "paper-s2", "--out", str(tmp_path / "c"), "--stop-time", "-1",
                 "--fmu-dir", str(fmu_dir))
    assert bad.returncode == 2
    assert one_error_line(bad) == "ftcekf: error: scenario 'paper-s2': stop_time_s = -1.0, must be a number > 0"
    odd = ftcekf("run", "paper-s2", "--out", str(tmp_path / "d"), "--stop-time", "0.125",
                 "--fmu-dir", str(fmu_dir))
    assert odd.returncode == 2 and "is not a multiple of the step 0.01 s" in one_error_line(odd)


# ------------------------------------------------------------- 3. archives
def _zip(path: Path, entries: dict) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(zipfile.ZipInfo(name), data)
    return path


MD = b'<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0"/>'


@pytest.mark.parametrize("entry", ["../evil.txt", "/abs_evil.txt", "resources/../../evil.txt",
                                   "C:/evil.txt", "..\\evil.txt"])
def test_zip_slip_refused_nothing_written(tmp_path, entry):
    fmu = _zip(tmp_path / "evil.fmu", {"modelDescription.xml": MD, entry: b"pwned"})
    dest = tmp_path / "x" / "unzip"
    with pytest.raises(ArchiveError) as e:
        extract_fmu(fmu, dest)
    assert str(e.value) == f"{fmu}: entry {entry!r} escapes the extraction folder (refused)"
    assert not dest.exists()
    assert not (tmp_path / "x" / "evil.txt").exists() and not (tmp_path / "evil.txt").exists()
    with pytest.raises(ArchiveError, match="escapes the extraction folder"):
        read_member(fmu, "modelDescription.xml")


def test_archive_without_model_description_or_not_a_zip(tmp_path):
    fmu = _zip(tmp_path / "nomd.fmu", {"binaries/x.so": b"\0"})
    with pytest.raises(ArchiveError, match=r"nomd.fmu: not an FMU, it has no modelDescription.xml"):
        extract_fmu(fmu, tmp_path / "u")
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"this is not a zip")
    with pytest.raises(ArchiveError, match=r"junk.fmu: not a zip archive"):
        extract_fmu(junk, tmp_path / "u2")
    with pytest.raises(ArchiveError, match=r"missing.fmu: no such file"):
        extract_fmu(tmp_path / "missing.fmu", tmp_path / "u3")


def _fmu_dir_with(tmp_path, fmu_dir, name, fmu_bytes_path) -> Path:
    d = tmp_path / "fmus"
    shutil.copytree(fmu_dir, d)
    shutil.copy(fmu_bytes_path, d / f"{name}.fmu")
    return d


def test_master_refuses_malicious_fmu_and_cleans_up(tmp_path, fmu_dir, private_tmp):
    evil = _zip(tmp_path / "evil.fmu", {"modelDescription.xml": MD, "../../escaped.txt": b"x"})
    d = _fmu_dir_with(tmp_path, fmu_dir, "Sensors", evil)
    with pytest.raises(ArchiveError, match=r"Sensors.fmu: entry '../../escaped.txt' escapes the extraction"):
        run_system(load_system(), d, MasterConfig(0.1))
    assert list(private_tmp.iterdir()) == []
    assert not list(tmp_path.rglob("escaped.txt"))


def test_master_refuses_fmu_with_broken_model_description(tmp_path, fmu_dir, private_tmp):
    broken = _zip(tmp_path / "b.fmu", {"modelDescription.xml": b"<fmiModelDescription"})
    d = _fmu_dir_with(tmp_path, fmu_dir, "SMC", broken)
    with pytest.raises(ArchiveError, match=r"SMC.fmu: invalid modelDescription.xml"):
        run_system(load_system(), d, MasterConfig(0.1))
    assert list(private_tmp.iterdir()) == []


def test_cli_malicious_fmu_exits_2(tmp_path, fmu_dir):
    evil = _zip(tmp_path / "evil.fmu", {"modelDescription.xml": MD, "/etc/evil": b"x"})
    d = _fmu_dir_with(tmp_path, fmu_dir, "FTCEKF", evil)
    p = ftcekf("run", "paper-s2", "--out", str(tmp_path / "o"), "--stop-time", "0.1", "--fmu-dir", str(d))
    assert p.returncode == 2
    line = one_error_line(p)
    assert line == f"ftcekf: error: {d / 'FTCEKF.fmu'}: entry '/etc/evil' escapes the extraction folder (refused)"


def test_temporary_folders_removed_after_good_and_failing_runs(tmp_path, fmu_dir, private_tmp):
    scn = load_scenario("paper-s2", {"stop_time_s": 0.5})
    s = run_scenario(scn, tmp_path / "ok", fmu_dir, progress=False)
    assert s["completed"] is True
    assert list(private_tmp.iterdir()) == []
    huge = load_scenario(str(write_toml(tmp_path / "h.toml", HUGE_FAULT)))
    s = run_scenario(huge, tmp_path / "early", fmu_dir, progress=False)
    assert s["completed"] is False and "Quadrotor fmi2DoStep returned discard" in s["end_reason"]
    assert list(private_tmp.iterdir()) == []
    with pytest.raises(BadParameter, match="SMC: initialization failed: k_z = 0.0"):
        run_system(load_system(), fmu_dir, MasterConfig(0.1), {"SMC": {"k_z": 0.0}})
    assert list(private_tmp.iterdir()) == []
    with pytest.raises(BadParameter, match="FMU Sensors has no variable 'nosuch'"):
        run_system(load_system(), fmu_dir, MasterConfig(0.1), {"Sensors": {"nosuch": 1.0}})
    assert list(private_tmp.iterdir()) == []


def test_cli_exit_skips_c_exit_handlers_once_an_fmu_binary_is_loaded(tmp_path, fmu_dir):
    """pythonfmu 0.7.0 binaries may corrupt the heap in their library destructor
    at exit (SIGABRT, exit code 134): the CLI runs the Python exit handlers,
    flushes and leaves with os._exit(code)."""
    code = (
        "import atexit, sys\n"
        "from cosim.cli import group as cli\n"
        "assert not cli._fmu_binaries_loaded()\n"
        "from cosim.fmi.master import MasterConfig, run_system\n"
        "from cosim.fmi.system import load_system\n"
        f"run_system(load_system(), {str(fmu_dir)!r}, MasterConfig(0.05))\n"
        "assert cli._fmu_binaries_loaded()\n"
        "atexit.register(lambda: print('python exit handler ran'))\n"
        "sys.stdout.write('no newline, still flushed')\n"
        "cli._exit_process(3)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 3, p.stderr
    assert p.stdout.startswith("no newline, still flushed") and "python exit handler ran" in p.stdout

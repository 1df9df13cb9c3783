"""Checks before flying and a full disk (issue 15, items 2 and 3).

* ``--out`` that cannot be created or written, an absurd ``--stop-time``, a disk too
  small for the table: exit 2 and one line, before any FMU is built or stepped.
* The disk fills anyway while flying: a clean stop, results.partial.csv kept with
  whole rows only, no summary.json made that would pair with it.

The small disk is a real tmpfs of a few MB mounted by the test when it runs as root
(``mount -t tmpfs -o size=...``); elsewhere the tests fall back to a faked free-space
function and an ``os.write`` that fails with ENOSPC past a byte budget (the
``disk`` fixture says which: its ``kind`` is "tmpfs" or "fake").
"""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import assert_one_line_error

import cosim.flight.results as results
from cosim.flight.results import OutputError, check_pair, iter_csv_blocks, read_csv
from cosim.flight.runner import run_scenario
from cosim.flight.scenarios import load_scenario

REPO = Path(__file__).resolve().parents[1]
H = 0.01


def ftcekf(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, timeout=600, env=env)


class Disk:
    def __init__(self, path: Path, kind: str, size: int):
        self.path, self.kind, self.size = path, kind, size


@pytest.fixture
def disk(tmp_path, monkeypatch, request):
    """A folder on a disk of ``size`` bytes (a tmpfs, or a faked one)."""
    size = getattr(request, "param", 3 * 2**20)
    mnt = tmp_path / f"mnt-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    mounted = False
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                           capture_output=True, text=True)
        mounted = p.returncode == 0
    if mounted:
        yield Disk(mnt, "tmpfs", size)
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
        return
    # fallback: free space as the budget, os.write failing with ENOSPC beyond it
    budget = {"left": size}
    real_write = os.write

    def write(fd, data):
        if budget["left"] < len(data):
            raise OSError(errno.ENOSPC, "No space left on device (simulated)")
        budget["left"] -= len(data)
        return real_write(fd, data)
    monkeypatch.setattr(results.os, "write", write)
    monkeypatch.setattr(results, "free_bytes", lambda folder: budget["left"])
    yield Disk(mnt, "fake", size)


# ------------------------------------------------------------------ before flying (CLI)
@pytest.mark.parametrize("out,needle", [
    ("/proc/ftcekf-x", "--out /proc/ftcekf-x: cannot create the folder"),
    ("/proc/self", "--out /proc/self: cannot write in the folder"),
])
def test_unwritable_out_is_refused_before_building_or_flying(tmp_path, out, needle):
    fmus = tmp_path / "no-fmus-yet"            # would be built (seconds) if the check came later
    p = ftcekf("run", "paper-s2", "--out", out, "--fmu-dir", fmus)
    assert_one_line_error(p, needle)
    assert "built" not in p.stdout and not fmus.exists()


def test_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    p = ftcekf("run", "paper-s2", "--out", f, "--fmu-dir", tmp_path / "nofmu")   # click's own check
    assert p.returncode == 2 and "Invalid value for '--out'" in p.stderr and "is a file" in p.stderr
    with pytest.raises(OutputError, match=f"--out {f}: exists and is not a folder"):
        results.check_out_dir(f)


@pytest.mark.parametrize("stop", ["1e9", "1e300"])
def test_absurd_stop_time_names_the_limit(tmp_path, stop):
    p = ftcekf("run", "paper-s2", "--out", tmp_path / "o", "--stop-time", stop, "--fmu-dir", tmp_path / "nofmu")
    assert_one_line_error(p, f"stop time {float(stop):g} s is", "steps of 0.01 s; results.csv holds at most "
                          "1e+09 steps (its time column has 10 significant digits)")
    assert not (tmp_path / "nofmu").exists()


def test_check_storable_at_the_limit():
    assert results.check_storable(1e7, 0.01) == 10**9
    with pytest.raises(OutputError):
        results.check_storable(1e7 + 0.01, 0.01)


def test_table_larger_than_the_free_space_is_refused_before_the_first_step(tmp_path, fmu_dir):
    """The real check on the real disk, with the free space reported as 1 MB (no mount needed)."""
    env = dict(os.environ)
    code = ("import sys, cosim.flight.results as r\n"
            "r.free_bytes = lambda folder: 1_000_000\n"
            "from cosim.cli import main\n"
            "sys.argv = ['ftcekf', *sys.argv[1:]]\n"
            "main()\n")
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-c", code, "run", "paper-s2", "--out", str(out), "--fmu-dir",
                        str(fmu_dir)], capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert_one_line_error(p, f"--out {out}: results.csv of 20001 rows x", "columns may take up to",
                          "MB, its disk has 1.0 MB free")
    assert not out.exists()              # nothing flown, the folder it made removed (issue 32, item 11)
    assert "paper-s2:" not in p.stdout and "step/s" not in p.stderr


@pytest.mark.parametrize("disk", [1 * 2**20], indirect=True)
def test_small_disk_exits_2_before_flying(disk, fmu_dir):
    if disk.kind == "tmpfs":
        p = ftcekf("run", "paper-s2", "--out", disk.path / "o", "--fmu-dir", fmu_dir)
        assert_one_line_error(p, "results.csv of 20001 rows", "its disk has 1.0 MB free")
    else:
        with pytest.raises(OutputError, match="results.csv of 20001 rows .* its disk has 1.0 MB free"):
            run_scenario(load_scenario("paper-s2"), disk.path / "o", fmu_dir, progress=False)
    # nothing flown; the command removes the folder it made (issue 32, item 11), the library call not
    assert not (disk.path / "o").exists() or list((disk.path / "o").iterdir()) == []


# ------------------------------------------------------------------ the disk fills while flying
@pytest.mark.parametrize("disk", [3 * 2**20], indirect=True)
def test_disk_filling_while_flying_stops_cleanly_and_keeps_the_partial_file(disk, fmu_dir, monkeypatch):
    out = disk.path / "o"
    monkeypatch.setattr(results, "free_bytes", lambda folder: 10**12)   # the estimate is fooled
    s = run_scenario(load_scenario("paper-s2", {"stop_time_s": 90.0}), out, fmu_dir, progress=False)
    assert s["completed"] is False
    assert "No space left on device" in s["end_reason"] and "results.partial.csv" in s["end_reason"]
    assert s["results_file"] == "results.partial.csv"
    assert sorted(p.name for p in out.iterdir()) == ["results.partial.csv"]   # no summary to pair with
    raw = (out / "results.partial.csv").read_bytes()
    assert raw.endswith(b"\n") and len(raw) == s["results_bytes"]
    cols, data = read_csv(raw)                     # whole rows only, whole chunks (500 rows)
    assert len(data) == s["results_rows"] and len(data) % 500 == 0 and len(data) >= 500
    assert np.allclose(data[:, 0], np.arange(len(data)) * H, atol=1e-9, rtol=0)
    assert s["end_time_s"] == pytest.approx(data[-1, 0])
    assert 1.0 < data[-1, 0] < 90.0, disk.kind
    # a later run into the folder is refused, not mixed with these rows
    with pytest.raises(OutputError, match=f"results.partial.csv holds {len(data)} rows"):
        run_scenario(load_scenario("paper-s2", {"stop_time_s": 1.0}), out, fmu_dir, progress=False)


# ------------------------------------------------------------------ the pair
def test_a_crash_between_summary_and_rename_leaves_no_pair(tmp_path, fmu_dir, monkeypatch):
    out = tmp_path / "o"
    run_scenario(load_scenario("paper-s2", {"stop_time_s": 0.5}), out, fmu_dir, progress=False)
    assert check_pair(out) is None
    import cosim.flight.runner as runner

    real_replace = os.replace

    def die(src, dst):
        if Path(src).name == "results.partial.csv":
            raise KeyboardInterrupt                 # the process dies right after summary.json
        return real_replace(src, dst)
    monkeypatch.setattr(runner.os, "replace", die)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(load_scenario("paper-s2", {"stop_time_s": 0.3}), out, fmu_dir, progress=False)
    # the older results.csv went first: the new summary never stands next to the old table
    assert sorted(p.name for p in out.iterdir()) == ["results.partial.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["stop_time_s"] == 0.3
    assert check_pair(out) == f"{out / 'results.csv'}: missing"


def test_a_partial_file_locked_by_a_live_run_is_named_as_such(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    w = results.CsvChunkWriter(out / "results.partial.csv", ["time", "a"])
    try:
        with pytest.raises(OutputError, match="another run is writing results.partial.csv there now"):
            results.check_out_dir(out)
    finally:
        w.close()
    with pytest.raises(OutputError, match="holds 0 rows of a run that did not finish"):
        results.check_out_dir(out)


def test_estimate_refuses_an_unwritable_out_before_reading_the_log(tmp_path, fmu_dir):
    p = ftcekf("estimate", tmp_path / "missing.csv", "--out", "/proc/ftcekf-x/e.csv", "--fmu-dir", fmu_dir)
    assert_one_line_error(p, "--out /proc/ftcekf-x: cannot create the folder")

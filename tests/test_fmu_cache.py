"""The per-user FMU cache (issue 15, item 4): each FMU is extracted once per content
digest, concurrent runs share it safely, a killed extraction leaves nothing that a later
one keeps, ``ftcekf clean`` empties it, and runs leave nothing in the temporary folder."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import cosim.fmi.archive as archive
from cosim.fmi.archive import cached_folder, extracted_fmu, file_digest
from cosim.fmi.master import MasterConfig, run_system
from cosim.fmi.system import load_system

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    c = tmp_path / "cache"
    monkeypatch.setenv("FTCEKF_CACHE_DIR", str(c))
    return c


def _entries(c: Path, kind: str = "fmu-v1") -> list[str]:
    d = c / kind
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def test_each_fmu_is_extracted_once_per_digest(cache, fmu_dir, monkeypatch):
    calls = []
    real = archive.extract_fmu
    monkeypatch.setattr(archive, "extract_fmu", lambda p, d: (calls.append(Path(p).name), real(p, d))[1])
    for _ in range(2):
        res = run_system(load_system(), fmu_dir, MasterConfig(0.05))
        assert res.completed
    assert sorted(calls) == ["FTCEKF.fmu", "Quadrotor.fmu", "SMC.fmu", "Sensors.fmu"]   # once each
    want = sorted(file_digest(fmu_dir / f"{n}.fmu") for n in ("Quadrotor", "Sensors", "FTCEKF", "SMC"))
    assert _entries(cache) == want
    assert oct((cache).stat().st_mode & 0o777) == "0o700"


def test_racing_extractions_agree_on_one_complete_folder(cache, tmp_path):
    """Eight threads fill the same entry at once (each slowly): one folder wins, every
    caller gets it complete, no temporary folder is left."""
    def fill(d: Path):
        time.sleep(0.2)
        (d / "a").write_text("1")
        time.sleep(0.05)
        (d / "b").write_text("2")
    got, errors = [], []

    def worker():
        try:
            f = cached_folder("test-v1", "abc", fill)
            got.append((f, sorted(p.name for p in f.iterdir())))
        except Exception as exc:  # pragma: no cover - the test fails below
            errors.append(exc)
    threads = [threading.Thread(target=worker) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert {f for f, _ in got} == {cache / "test-v1" / "abc"}
    assert all(names == ["a", "b"] for _, names in got)
    assert _entries(cache, "test-v1") == ["abc"]


def test_two_runs_at_once_share_the_cache(tmp_path, fmu_dir):
    env = dict(os.environ, FTCEKF_CACHE_DIR=str(tmp_path / "cache"), TMPDIR=str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    procs = [subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "paper-s2", "--stop-time", "1",
                               "--out", str(tmp_path / f"o{k}"), "--fmu-dir", str(fmu_dir)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
             for k in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    a, b = ((tmp_path / f"o{k}" / "results.csv").read_bytes() for k in range(2))
    assert a == b
    assert len(_entries(tmp_path / "cache")) == 4            # four FMUs, one folder each
    assert list((tmp_path / "tmp").iterdir()) == []           # nothing in the temporary folder


def test_a_killed_extraction_is_swept_by_the_next(cache, fmu_dir):
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()                                                   # a pid that is gone
    stale = cache / "fmu-v1" / f".tmp-{p.pid}-x"
    stale.mkdir(parents=True)
    (stale / "half").write_text("x")
    d = extracted_fmu(fmu_dir / "SMC.fmu")
    assert d.is_dir() and not stale.exists()
    assert _entries(cache) == [file_digest(fmu_dir / "SMC.fmu")]


def test_least_recently_used_entries_are_evicted(cache, monkeypatch):
    monkeypatch.setattr(archive, "MAX_CACHE_ENTRIES", 2)
    for k, name in enumerate(("a", "b", "c")):
        cached_folder("test-v1", name, lambda d: (d / "x").write_text("1"))
        os.utime(cache / "test-v1" / name, (1000.0 + k, 1000.0 + k))
    assert _entries(cache, "test-v1") == ["b", "c"]
    cached_folder("test-v1", "b", lambda d: None)             # used again: most recent
    cached_folder("test-v1", "d", lambda d: (d / "x").write_text("1"))
    assert _entries(cache, "test-v1") == ["b", "d"]


def test_ftcekf_clean_empties_the_cache_and_runs_refill_it(cache, fmu_dir, tmp_path):
    extracted_fmu(fmu_dir / "SMC.fmu")
    env = dict(os.environ)
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "clean"], capture_output=True, text=True, env=env,
                       cwd=REPO, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("removed 1 cached folder(s)") and str(cache) in p.stdout
    assert _entries(cache) == []
    assert extracted_fmu(fmu_dir / "SMC.fmu").is_dir()


def test_a_cache_of_another_user_or_unwritable_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("FTCEKF_CACHE_DIR", "/proc/ftcekf-cache")
    with pytest.raises(archive.ArchiveError, match="FMU cache /proc/ftcekf-cache: cannot create it"):
        archive.cache_root()
    if os.geteuid() == 0:
        other = tmp_path / "other"
        other.mkdir()
        os.chown(other, 12345, 12345)
        monkeypatch.setenv("FTCEKF_CACHE_DIR", str(other))
        with pytest.raises(archive.ArchiveError, match="belongs to another user"):
            archive.cache_root()


def test_two_builds_at_once_into_one_folder(tmp_path):
    """Two processes building the same missing FMU into one folder (two `ftcekf run` at once
    after an update): a lock makes them build one at a time, both succeed, one FMU is left."""
    import subprocess
    import sys
    code = ("import sys; from pathlib import Path; from cosim.fmi.build import build_all; "
            "print(len(build_all(Path(sys.argv[1]), names=['SMC'])))")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert sorted(int(o[0].strip()) for o in outs) == [0, 1]      # the second found it built
    assert sorted(f.name for f in tmp_path.iterdir()) == ["SMC.fmu"]

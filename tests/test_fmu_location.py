"""Where the commands build and find the FMUs without --fmu-dir (issue 32, item 8).

In the project's checkout: its fmus/ (the design's place).  Anywhere else: the per-user
cache (``$FTCEKF_CACHE_DIR``, else ``~/.cache/ftcekf``), once per project version, said
where when built, reused by the next command in any other folder, emptied by
``ftcekf clean``; never a new ./fmus in the folder a command runs in.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from cli_helpers import ftcekf_outside

from cosim.fmi.build import checkout_root, default_fmu_dir, project_version

pytestmark = pytest.mark.fmu
REPO = Path(__file__).resolve().parents[1]
LOG = REPO / "examples" / "sensor_log.csv"


def test_in_the_checkout_the_fmus_folder_of_the_checkout(monkeypatch, tmp_path):
    assert checkout_root() == REPO
    assert default_fmu_dir(REPO) == REPO / "fmus" == default_fmu_dir(REPO / "docs")
    monkeypatch.setenv("FTCEKF_CACHE_DIR", str(tmp_path / "cache"))
    assert default_fmu_dir(tmp_path) == tmp_path / "cache" / "fmus" / project_version()


def test_outside_the_checkout_the_cache_once_per_version(tmp_path):
    env = {**os.environ, "FTCEKF_CACHE_DIR": str(tmp_path / "cache")}
    built = tmp_path / "cache" / "fmus" / project_version()
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    p = ftcekf_outside(a, "estimate", LOG, "--out", "e.csv", "--quiet", env=env)
    assert p.returncode == 0, p.stderr
    assert f"built {built}/FTCEKF.fmu" in p.stdout, p.stdout            # said where
    assert (built / "FTCEKF.fmu").is_file() and not (a / "fmus").exists()
    q = ftcekf_outside(b, "estimate", LOG, "--out", "e.csv", "--quiet", env=env)
    assert q.returncode == 0 and "built" not in q.stdout, q.stdout       # found, not built again
    assert not (b / "fmus").exists()
    c = ftcekf_outside(b, "clean", env=env)
    assert c.returncode == 0 and f"from {tmp_path / 'cache'}" in c.stdout, c.stdout
    assert not (built / "FTCEKF.fmu").exists()


def test_fmu_dir_still_chooses_the_folder(tmp_path, fmu_dir):
    p = ftcekf_outside(tmp_path, "estimate", LOG, "--out", "e.csv", "--quiet", "--fmu-dir", fmu_dir,
                       env={**os.environ, "FTCEKF_CACHE_DIR": str(tmp_path / "cache")})
    assert p.returncode == 0, p.stderr
    assert "built" not in p.stdout and not (tmp_path / "cache" / "fmus").exists()

"""A campaign writes what it says it wrote (issue 32, item 6): without pyarrow (a plain
``pip install``) runs.parquet is not claimed, the line says why it was skipped, and no stale
runs.parquet stays next to the new runs.csv."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from cli_helpers import ftcekf_outside

SPEC = """[campaign]
name = "tiny"
runs = 1
seed = 5
[fixed]
duration_s = 4.0
fault_sensor = "gyro"
[grid]
fault_mode = ["none"]
"""


@pytest.fixture()
def spec(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(SPEC)
    return p


def _no_pyarrow_env(tmp_path) -> dict:
    """An environment where ``import pyarrow`` fails, as after a plain ``pip install .``."""
    block = tmp_path / "block"
    (block / "pyarrow").mkdir(parents=True)
    (block / "pyarrow" / "__init__.py").write_text("raise ImportError('blocked by the test', name='pyarrow')\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(block), *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_without_pyarrow_parquet_is_not_claimed(tmp_path, spec):
    out = tmp_path / "c"
    out.mkdir()
    (out / "runs.parquet").write_bytes(b"stale")          # e.g. from an earlier install with pyarrow
    p = ftcekf_outside(tmp_path, "campaign", spec, "--out", out, "--workers", "1", "--quiet",
                       "--no-report", env=_no_pyarrow_env(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "runs.parquet," not in p.stdout and f"-> {out}/runs.csv" in p.stdout, p.stdout
    assert "runs.parquet not written: pyarrow is not installed" in p.stdout
    assert (out / "runs.csv").is_file() and not (out / "runs.parquet").exists()


def test_with_pyarrow_both_tables_are_written(tmp_path, spec):
    pytest.importorskip("pyarrow")
    out = tmp_path / "c"
    p = ftcekf_outside(tmp_path, "campaign", spec, "--out", out, "--workers", "1", "--quiet", "--no-report")
    assert p.returncode == 0, p.stderr
    assert f"-> {out}/runs.parquet, {out}/runs.csv" in p.stdout
    assert (out / "runs.parquet").stat().st_size > 100 and (out / "runs.csv").is_file()

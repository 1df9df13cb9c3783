"""The user's paths and messages (issue 32, items 10, 12 and 16), through the installed
``ftcekf`` command run outside the checkout.

* 10: an --out that cannot be written is named as given (never the temporary file the
  atomic write goes through), and ``calibrate`` finds it out before computing.
* 12: a usage error of the command-line library is one line; an unknown ``--set`` name
  gives the nearest matches, not the list of every parameter.
* 16: the files written atomically get the mode the user's umask gives (0o666 & ~umask),
  as results.csv does, not mkstemp's 0o600.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from cli_helpers import assert_one_line_error, ftcekf_outside

from cosim.fmi.archive import OutputPathError, atomic_write_bytes, check_writable_file

REPO = Path(__file__).resolve().parents[1]
LOG = REPO / "examples" / "sensor_log.csv"


@pytest.fixture()
def blocker(tmp_path) -> Path:
    """A file where a folder is expected (refuses writes under it, also for root)."""
    f = tmp_path / "afile"
    f.write_text("x")
    return f


# ----------------------------------------------------------------------- 10: messages
@pytest.mark.parametrize("cmd", [["static-log", "--duration", "1"], ["calibrate", str(LOG)],
                                 ["export-ssp", "nominal"]])
def test_an_unwritable_out_is_named_as_given(tmp_path, blocker, cmd):
    target = blocker / "x.out"
    p = ftcekf_outside(tmp_path, *cmd, "--out", target, "--fmu-dir", tmp_path / "fmus") \
        if cmd[0] == "export-ssp" else ftcekf_outside(tmp_path, *cmd, "--out", target)
    assert_one_line_error(p, str(target), "afile is a file, not a folder")
    assert ".tmp" not in p.stderr
    assert "built" not in p.stdout and not (tmp_path / "fmus").exists()   # refused before building


def test_the_write_helper_names_the_target(tmp_path, blocker):
    with pytest.raises(OutputPathError, match=f"^{blocker / 'y.csv'}: cannot write there "
                                              r"\(.*afile is a file, not a folder\)$") as e:
        atomic_write_bytes(blocker / "y.csv", b"1")
    assert isinstance(e.value, OSError)           # the callers that handle a full disk still see it
    with pytest.raises(OutputPathError, match="is a folder, not a file"):
        check_writable_file(tmp_path)
    assert check_writable_file(tmp_path / "new" / "z.toml") == tmp_path / "new" / "z.toml"
    assert (tmp_path / "new").is_dir() and not list((tmp_path / "new").iterdir())


def test_calibrate_checks_its_out_before_computing(tmp_path, blocker, monkeypatch):
    import cosim.studies.calibrate as cal
    from click.testing import CliRunner
    from cosim.cli import main
    called = []
    monkeypatch.setattr(cal, "calibrate", lambda *a, **k: called.append(1))
    r = CliRunner().invoke(main, ["calibrate", str(LOG), "--out", str(blocker / "c.toml")])
    assert r.exit_code == 2 and not called, r.output


# ----------------------------------------------------------------------- 12: usage errors
@pytest.mark.parametrize("args, needle", [
    (["run"], "ftcekf run: Missing argument 'SCENARIO' (see 'ftcekf run --help')"),
    (["run", "nominal", "--out", "o", "--bogus"], "No such option '--bogus'"),
    (["run", "nominal", "--out", "o", "--stop-time", "x"], "'--stop-time': 'x' is not a valid float"),
    (["nope"], "ftcekf: No such command 'nope'"),
])
def test_usage_errors_are_one_line(tmp_path, args, needle):
    p = ftcekf_outside(tmp_path, *args)
    assert_one_line_error(p, needle)


def test_an_unknown_set_name_gives_the_nearest(tmp_path):
    p = ftcekf_outside(tmp_path, "estimate", LOG, "--out", tmp_path / "e.csv", "--set", "R11=1",
                       "--fmu-dir", tmp_path / "fmus")
    assert_one_line_error(p, "FTCEKF.fmu has no parameter 'R11'; did you mean R1")
    assert len(p.stderr) < 200, p.stderr


# ----------------------------------------------------------------------- 16: file modes
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_writes_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
        with open(tmp_path / "plain", "w"):
            pass
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "a.json").stat().st_mode)
    assert mode == 0o666 & ~umask == stat.S_IMODE((tmp_path / "plain").stat().st_mode)


def test_command_outputs_are_not_private(tmp_path):
    p = ftcekf_outside(tmp_path, "static-log", "--out", tmp_path / "s.csv", "--duration", "1",
                       env={**os.environ})
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE((tmp_path / "s.csv").stat().st_mode) == 0o666 & ~_current_umask()


def _current_umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m

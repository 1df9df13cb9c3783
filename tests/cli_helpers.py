"""Checks shared by the command-line tests: bad input gives one line on stderr and exit code 2."""


def one_error_line(p) -> str:
    """The single non-empty stderr line of a finished ``subprocess.run`` (no traceback)."""
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    return lines[0]


def assert_one_line_error(p, *needles):
    """Exit code 2 and one stderr line containing every one of ``needles``."""
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    line = one_error_line(p)
    for n in needles:
        assert n in line, line


def ftcekf_outside(cwd, *args, env=None, timeout=900):
    """The installed ``ftcekf`` console script (next to this interpreter), run in ``cwd``
    (a folder outside the checkout), as a user runs it."""
    import subprocess
    import sys
    from pathlib import Path
    exe = Path(sys.executable).with_name("ftcekf")
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=timeout)

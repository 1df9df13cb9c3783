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

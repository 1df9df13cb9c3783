"""No test measures its own speed (issue 32, item 18): a wall-time bound makes CI depend on
the machine.  Speed belongs in bench/ (bench/bench_cores.py has the two former timed tests);
a test may count calls, never time them.  ``time.time``/``time.monotonic`` stay allowed for
deadlines (waiting for a child process), which this check does not look at: it flags any
``assert`` whose expression uses a name bound from a clock reading (perf_counter,
process_time, thread_time, time, monotonic), directly or through arithmetic.
"""
from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent
CLOCKS = {"perf_counter", "perf_counter_ns", "process_time", "process_time_ns", "thread_time",
          "time", "time_ns", "monotonic", "monotonic_ns"}


def _is_clock_call(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr in CLOCKS and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "time")


def timed_assertions(source: str) -> list[int]:
    """Line numbers of asserts that compare a clock-derived value."""
    tree = ast.parse(source)
    lines = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        timed: set[str] = set()
        for node in ast.walk(fn):                 # names bound from a clock, transitively
            if isinstance(node, ast.Assign):
                uses = any(_is_clock_call(n) or (isinstance(n, ast.Name) and n.id in timed)
                           for n in ast.walk(node.value))
                if uses:
                    timed |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        for node in ast.walk(fn):
            if isinstance(node, ast.Assert) and any(
                    _is_clock_call(n) or (isinstance(n, ast.Name) and n.id in timed)
                    for n in ast.walk(node.test)):
                lines.append(node.lineno)
    return lines


def test_the_check_finds_a_timed_assertion():
    src = ("import time\ndef test_x():\n    t0 = time.perf_counter()\n    work()\n"
           "    dt = time.perf_counter() - t0\n    per = dt / 10\n    assert per < 1.0\n")
    assert timed_assertions(src) == [7]
    assert timed_assertions("def test_y():\n    n = count()\n    assert n == 1\n") == []


def test_no_test_asserts_a_wall_time():
    found = {p.name: timed_assertions(p.read_text()) for p in sorted(TESTS.glob("*.py"))}
    found = {k: v for k, v in found.items() if v}
    assert not found, f"timed assertions (move them to bench/): {found}"

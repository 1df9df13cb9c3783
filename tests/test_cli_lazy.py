"""The ``ftcekf`` group loads a command's module only when that command is asked for.

cosim/cli/__init__.py names the module of every command (COMMAND_MODULES); these tests
check that table against what the modules register, and that ``ftcekf run`` does not
import the tuning, campaign or calibration machinery (about 0.1 s of its start-up).
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import cosim.cli as cli_pkg
from cosim.cli.group import COMMAND_MODULES

CLI_DIR = Path(cli_pkg.__file__).parent


def _registered() -> dict[str, str]:
    """command name -> module, read from the ``@main.command(...)`` decorators (ast)."""
    found = {}
    for path in sorted(CLI_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef):
                continue
            for dec in node.decorator_list:
                call = dec if isinstance(dec, ast.Call) else None
                func = call.func if call else dec
                if isinstance(func, ast.Attribute) and func.attr == "command" and \
                        isinstance(func.value, ast.Name) and func.value.id == "main":
                    name = (call.args[0].value if call and call.args
                            else node.name.replace("_", "-"))
                    found[name] = path.stem
    return found


def test_table_matches_the_modules():
    assert COMMAND_MODULES == _registered()


def test_help_lists_every_command():
    from click.testing import CliRunner
    res = CliRunner().invoke(cli_pkg.main, ["--help"])
    assert res.exit_code == 0, res.output
    for name in COMMAND_MODULES:
        assert f"  {name} " in res.output, name


def test_run_imports_no_study_machinery(tmp_path):
    """``ftcekf run --help`` in a fresh interpreter: the flights module only."""
    code = ("import sys, json\n"
            "from cosim.cli import main\n"
            "try:\n"
            "    main(['run', '--help'], standalone_mode=False)\n"
            "except SystemExit:\n"
            "    pass\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('cosim', 'estimator_fmu')))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout
    mods = json.loads(out.splitlines()[-1])
    assert "cosim.cli.flights" in mods
    for heavy in ("cosim.cli.tune", "cosim.studies.tuning", "cosim.flight.coreloop", "cosim.cli.campaign",
                  "cosim.studies.campaign", "cosim.cli.calibrate", "estimator_fmu.ftcekf"):
        assert heavy not in mods, heavy


def test_unknown_command_is_bad_input():
    from click.testing import CliRunner
    res = CliRunner().invoke(cli_pkg.main, ["no-such-command"])
    assert res.exit_code == 2
    assert "No such command" in res.output

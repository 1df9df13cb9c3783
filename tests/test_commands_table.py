"""README's command table is the one the commands give (issue 32, item 17).

The table between ``<!-- commands-table:begin -->`` and ``<!-- commands-table:end -->`` in
README.md must equal :func:`cosim.cli.table.commands_table` (regenerate it with
``python -m cosim.cli.table --write README.md``), which lists every command with every
option it has; ``run --help`` lists the built-in scenarios and ``clean --help`` says where
the cache is.
"""
from __future__ import annotations

from pathlib import Path

import click
from click.testing import CliRunner

from cosim.cli import main
from cosim.cli.table import commands_table, replace_table, table_in

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_table_is_the_generated_one():
    assert table_in(README.read_text()) == commands_table(), \
        "README's command table is stale: python -m cosim.cli.table --write README.md"


def test_the_table_names_every_option_of_every_command():
    table = commands_table()
    ctx = click.Context(main, info_name="ftcekf")
    rows = {ln.split("`")[1].split()[1]: ln for ln in table.splitlines()[2:]}
    assert set(rows) == set(main.list_commands(ctx))
    for name in rows:
        cmd = main.get_command(ctx, name)
        for p in cmd.params:
            if isinstance(p, click.Option):
                assert p.opts[0] in rows[name], (name, p.opts[0])
    # the ones the issue found missing
    for name, opt in (("run", "--params"), ("run", "--tuned"), ("run", "--fmu-dir"), ("export-ssp", "--stop-time"),
                      ("export-ssp", "--seed"), ("export-ssp", "--tuned"), ("campaign", "--no-report"),
                      ("campaign", "--quiet"), ("estimate", "--set"), ("estimate", "--params"),
                      ("estimate", "--quiet")):
        assert opt in rows[name], (name, opt)


def test_the_markers_are_required_and_kept():
    text = "a\n<!-- commands-table:begin -->\nold\n<!-- commands-table:end -->\nb\n"
    assert replace_table(text, "new\n") == "a\n<!-- commands-table:begin -->\nnew\n<!-- commands-table:end -->\nb\n"
    assert table_in(replace_table(text, "new\n")) == "new\n"


def test_run_help_lists_the_builtin_scenarios_and_clean_help_the_cache():
    from cosim.flight.scenarios import BUILTIN
    r = CliRunner().invoke(main, ["run", "--help"], terminal_width=400)
    assert r.exit_code == 0
    for name in BUILTIN:
        assert name in r.output, name
    c = CliRunner().invoke(main, ["clean", "--help"], terminal_width=400)
    assert "$FTCEKF_CACHE_DIR" in c.output and "~/.cache/ftcekf" in c.output

"""README's command table, generated from the click commands themselves (issue 32, item 17).

:func:`commands_table` renders every command of the ``ftcekf`` group with every option it
has and the first paragraph of its help; README.md holds it between the markers
:data:`BEGIN` and :data:`END` (tests/test_commands_table.py checks that the two agree).
``python -m cosim.cli.table`` prints it, ``python -m cosim.cli.table --write README.md``
puts it between the markers.
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

BEGIN = "<!-- commands-table:begin -->"
END = "<!-- commands-table:end -->"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _option(ctx: click.Context, p: click.Option) -> str:
    if p.is_flag:
        s = "/".join([p.opts[0], *p.secondary_opts[:1]]) if p.secondary_opts else p.opts[0]
    else:
        s = f"{p.opts[0]} {p.make_metavar(ctx)}"
    if p.multiple:
        s += " ..."
    s = s.replace("|", "\\|")                   # a '|' inside a cell ends it in Markdown
    return f"`{s}`" if p.required else f"`[{s}]`"


def _first_paragraph(cmd: click.Command) -> str:
    text = (cmd.help or "").split("\n\n")[0]
    return _cell(text)


def commands_table() -> str:
    """The Markdown table: one row per command (``ftcekf NAME ARGS``), its options (required
    ones bare, optional ones in brackets, with click's metavars) and what it does."""
    from cosim.cli import main
    ctx = click.Context(main, info_name="ftcekf")
    rows = ["| command | options | what it does |", "|---|---|---|"]
    for name in main.list_commands(ctx):
        cmd = main.get_command(ctx, name)
        sub = click.Context(cmd, info_name=name, parent=ctx)
        args = " ".join(p.make_metavar(sub) for p in cmd.params if isinstance(p, click.Argument))
        opts = " ".join(_option(sub, p) for p in cmd.params
                        if isinstance(p, click.Option) and not p.hidden and p.name != "help")
        usage = _cell(f"ftcekf {name} {args}".strip())
        rows.append(f"| `{usage}` | {opts} | {_first_paragraph(cmd)} |")
    return "\n".join(rows) + "\n"


def replace_table(text: str, table: str) -> str:
    """``text`` with the part between the markers replaced by ``table``; ValueError without them."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"no {BEGIN} ... {END} markers")
    return text[:i + len(BEGIN)] + "\n" + table + text[j:]


def table_in(text: str) -> str:
    """The part of ``text`` between the markers (without the newline after the first)."""
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"no {BEGIN} ... {END} markers")
    return text[i + len(BEGIN):j].lstrip("\n")


def _main(argv: list[str]) -> int:
    table = commands_table()
    if argv[:1] == ["--write"] and len(argv) == 2:
        p = Path(argv[1])
        p.write_text(replace_table(p.read_text(), table))
        print(f"wrote the command table into {p}")
        return 0
    if argv:
        print("usage: python -m cosim.cli.table [--write README.md]", file=sys.stderr)
        return 2
    sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))

"""``ftcekf clean``: empty the per-user FMU cache.

Registered on the ``ftcekf`` group of :mod:`cosim.cli.group`.  The cache
(:func:`cosim.fmi.archive.cache_root`: $FTCEKF_CACHE_DIR, else
$XDG_CACHE_HOME/ftcekf, else ~/.cache/ftcekf) holds each FMU extracted once
per content digest and the FMUs of the .ssp archives run; a run that finds
its entry missing extracts it again.
"""
from __future__ import annotations

import click

from cosim.cli.group import main


@main.command()
def clean():
    """Empty the per-user FMU cache: $FTCEKF_CACHE_DIR, else $XDG_CACHE_HOME/ftcekf, else
    ~/.cache/ftcekf.  It holds the FMUs extracted once per content digest, those of the .ssp
    archives run and the FMUs built for commands run outside the project's checkout
    (fmus/VERSION); it refills on the next run."""
    from cosim.fmi.archive import clean_cache
    root, n, size = clean_cache()
    click.echo(f"removed {n} cached folder(s), {size / 1e6:.1f} MB, from {root}")


__all__ = ["clean"]

"""``ftcekf campaign`` and ``ftcekf campaign-report``: Monte Carlo campaigns (cosim.studies.campaign).

Registered on the ``ftcekf`` group of :mod:`cosim.cli.group`.
Exit codes: 0 done, 1 interrupted (finished runs kept: rerun with --resume) or
an FMU cross-check mismatch, 2 bad input.
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

from cosim.cli.group import FMU_DIR_HELP, fmu_dir_of, main


@main.command()
@click.argument("spec_file", metavar="SPEC.toml", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--runs", type=int, default=None,
              help="Random draws N (each flown in every grid cell) [default: the spec's campaign.runs].")
@click.option("--workers", type=int, default=None,
              help="Local worker processes [default: the CPU count]; 1 runs in this process.")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run on this Dask distributed scheduler instead of local processes.")
@click.option("--resume", is_flag=True, help="Keep the runs already in --out and fly only the missing ones.")
@click.option("--verify-fmu", "verify_k", type=int, default=0, show_default=True,
              help="Afterwards re-fly K FMU-expressible runs through the four FMUs and compare.")
@click.option("--fmu-dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--no-report", is_flag=True, help="Do not write report.md and the figures.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def campaign(spec_file, out_dir, runs, workers, scheduler, resume, verify_k, fmu_dir, no_report, quiet):
    """Fly a Monte Carlo campaign described by SPEC.toml (see docs/campaigns.md)."""
    from cosim.studies.campaign.runner import CampaignInterrupted, execute, verify_fmu
    from cosim.studies.campaign.spec import load_spec
    if workers is not None and scheduler is not None:
        raise ValueError("--workers and --scheduler are exclusive: the scheduler's workers fly the runs")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if runs is not None and runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    if verify_k < 0:
        raise ValueError(f"--verify-fmu must be >= 0, got {verify_k}")
    spec = load_spec(spec_file)
    out = Path(out_dir)
    try:
        o = execute(spec, out, draws=runs, workers=workers, scheduler=scheduler, resume=resume,
                    progress=not quiet, echo=click.echo)
    except CampaignInterrupted as exc:
        click.echo(f"ftcekf: {exc}", err=True)
        sys.exit(1)
    from cosim.studies.campaign.store import parquet_skipped
    skipped = parquet_skipped()
    tables = f"{out}/runs.csv" if skipped else f"{out}/runs.parquet, {out}/runs.csv"
    click.echo(f"{o.ran} runs flown in {o.wall_time_s:.1f} s ({o.already_done} were on disk, "
               f"{o.failed} errors) -> {tables}")
    if skipped:
        click.echo(f"  {skipped}")
    code = 0
    if verify_k:
        v = verify_fmu(spec, out, verify_k, fmu_dir_of(fmu_dir), draws=runs, echo=click.echo)
        if v["runs"] and not v["all_identical"]:
            click.echo("ftcekf: FMU cross-check: the FMU and core paths differ (verify_fmu.json)", err=True)
            code = 1
        elif not v["runs"]:
            click.echo("verify-fmu: no FMU-expressible run in this campaign")
    if not no_report:
        code = max(code, _report(out))
    sys.exit(code)


def _report(out: Path) -> int:
    """Write the campaign's report; an internal failure is exit 1 with its reason (never 2)."""
    from cosim.studies.campaign.report import ReportError, write_report
    try:
        write_report(out, echo=click.echo)
    except ReportError as exc:
        click.echo(f"ftcekf: error: {exc}", err=True)
        return 1
    return 0


@main.command("campaign-report")
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
def campaign_report(directory):
    """Rebuild the table, report.md and the figures of the campaign in DIRECTORY."""
    from cosim.studies.campaign.store import RunStore
    if RunStore(Path(directory)).read_manifest() is None:
        raise ValueError(f"{directory}: no campaign.json (not a campaign folder)")
    sys.exit(_report(Path(directory)))

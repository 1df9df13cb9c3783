"""``ftcekf build``, ``run``, ``reproduce`` and ``report``: building the FMUs and flying them.

Registered on the ``ftcekf`` group of :mod:`cosim.cli.group`.
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

from cosim.cli.group import FMU_DIR_HELP, fmu_dir_of, main, overrides, print_summary


@main.command()
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--force", is_flag=True, help="Rebuild even if up to date.")
@click.option("--write-ssd", is_flag=True,
              help="Also regenerate cosim/fmi/data/SystemStructure.ssd from the built FMUs (developers).")
def build(out_dir, force, write_ssd):
    """Build Quadrotor.fmu, Sensors.fmu, FTCEKF.fmu and SMC.fmu (only those older than their
    sources, unless --force)."""
    from cosim.fmi.build import FMU_SPECS, build_all
    out_dir = fmu_dir_of(out_dir)
    built = build_all(Path(out_dir), force=force, progress=lambda n: click.echo(f"built {out_dir}/{n}.fmu"))
    if not built:
        click.echo(f"{', '.join(f'{n}.fmu' for n in FMU_SPECS)} up to date in {out_dir}/")
    if write_ssd:
        from cosim.fmi.system import to_ssd_xml
        from cosim.fmi.wiring import make_default_system
        import cosim.fmi.system as _system
        dest = Path(_system.__file__).parent / "data" / "SystemStructure.ssd"
        dest.write_bytes(to_ssd_xml(make_default_system(Path(out_dir))))
        click.echo(f"wrote {dest}")


@main.command()
@click.argument("scenario")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--stop-time", type=float, default=None, help="Stop time [s] (default: the scenario's).")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the scenario's).")
@click.option("--fmu-dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--tuned", type=click.Path(dir_okay=False), default=None,
              help="Parameter override file written by `ftcekf tune`.")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="Sensors/FTCEKF parameter file written by `ftcekf calibrate`.")
@click.option("--force", is_flag=True,
              help="Replace the results.csv and summary.json of an earlier run in --out "
                   "(without it such a folder is refused).")
def run(scenario, out_dir, stop_time, seed, fmu_dir, tuned, params_file, force):
    """Fly one SCENARIO through the FMUs: a built-in scenario ({builtin}), a .toml scenario
    file (its keys: cosim/flight/scenarios.py) or an .ssp archive written by `ftcekf
    export-ssp`.  Writes OUT/results.csv and OUT/summary.json."""
    from cosim.flight.results import check_no_results, removed_if_left_empty
    check_no_results(Path(out_dir), force)
    with removed_if_left_empty(Path(out_dir)):
        if scenario.endswith(".ssp"):  # the system, parameters and FMUs of an `ftcekf export-ssp` archive
            code = run_ssp_command(scenario, out_dir, stop_time, seed, tuned)
        else:
            code = _run_scenario_command(scenario, out_dir, stop_time, seed, fmu_dir, tuned, params_file)
    sys.exit(code)


def _builtin_names() -> str:
    from cosim.flight.scenarios import BUILTIN
    return ", ".join(BUILTIN)


run.help = run.help.replace("{builtin}", _builtin_names())      # `run --help` lists them


def _run_scenario_command(scenario, out_dir, stop_time, seed, fmu_dir, tuned, params_file) -> int:
    from cosim.flight.runner import ensure_fmus, preflight, run_scenario
    from cosim.flight.scenarios import load_scenario
    scn = load_scenario(scenario, overrides(stop_time, seed))
    if tuned:
        from cosim.flight.scenarios import apply_tuned
        scn = apply_tuned(scn, tuned)
    from cosim.flight.params_file import apply_params
    scn = apply_params(scn, params_file)
    preflight(scn, Path(out_dir))          # --out and the step count, before building or flying
    fmu_dir = fmu_dir_of(fmu_dir)
    ensure_fmus(fmu_dir, echo=click.echo)
    s = run_scenario(scn, Path(out_dir), fmu_dir)
    print_summary(s, out_dir)
    return 0 if s["completed"] else 1


@main.command()
@click.option("--out", "out_dir", default="results/paper", show_default=True, type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=1, show_default=True, help="Noise seed of every scenario.")
@click.option("--fmu-dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--stop-time", type=float, default=None, help="Shorter flights for a quick look [s].")
@click.option("--tuned", type=click.Path(dir_okay=False), default=None,
              help="Tuned Q override file (from `ftcekf tune filter`).")
def reproduce(out_dir, seed, fmu_dir, stop_time, tuned):
    """Re-create Table 5 and Figs 5-15 of the paper in OUT, with report.md, then the failure
    of each sensor beyond the paper (OUT/beyond/, fig 17)."""
    from cosim.studies.reproduce import reproduce as _rep
    code = _rep(Path(out_dir), seed=seed, fmu_dir=fmu_dir_of(fmu_dir), stop_time_s=stop_time,
                tuned=tuned, echo=click.echo)
    sys.exit(code)


@main.command()
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
def report(directory):
    """Re-draw the figures and report.md from the results in DIRECTORY, without simulating:
    a `ftcekf reproduce` folder (Table 5, Figs 5-17, beyond the paper) or a `ftcekf run`
    folder (that flight's figures and numbers, also from the results.partial.csv of a killed
    run); exit 1 with the reason if a figure cannot be drawn (report.md still written)."""
    from cosim.cli.group import _fail
    from cosim.studies.reproduce import ReportError, write_report
    try:
        path = write_report(Path(directory), echo=click.echo)
    except ReportError as exc:          # an internal failure, not bad input: exit 1 with the reason
        _fail(str(exc), 1)
    click.echo(f"wrote {path}")


def run_ssp_command(path: str, out_dir: str, stop_time, seed, tuned) -> int:
    """Body of ``ftcekf run system.ssp``; returns the exit code."""
    from cosim.flight.ssp_export import run_ssp
    s = run_ssp(path, Path(out_dir), stop_time_s=stop_time, seed=seed, tuned=tuned)
    print_summary(s, out_dir)
    return 0 if s["completed"] else 1

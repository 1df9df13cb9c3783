"""``ftcekf export-ssp`` and ``ftcekf estimate`` (FMI/SSP interoperability).

Registered on the ``ftcekf`` group of :mod:`cosim.cli.group`.
Bad input -> one line on standard error, exit code 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

from cosim.cli.group import FMU_DIR_HELP, fmu_dir_of, main, overrides

_ESTIMATOR_MODES = ("ftcekf", "cekf1")
_Q_PRESETS = ("not_optimized", "optimized")
#: the sensor profiles of Sensors.fmu (sensors_fmu.models.NOISE_PROFILES; not imported: the CLI loads lazily)
_NOISE_PROFILES = ("realistic", "mems", "paper")


@main.command("export-ssp")
@click.argument("scenario", default="paper-s2")
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False),
              help="SSP archive to write (.ssp).")
@click.option("--fmu-dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--stop-time", type=float, default=None, help="Stop time [s] (default: the scenario's).")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the scenario's).")
@click.option("--tuned", type=click.Path(dir_okay=False), default=None,
              help="Parameter override file written by `ftcekf tune`.")
def export_ssp_cmd(scenario, out_file, fmu_dir, stop_time, seed, tuned):
    """Write SCENARIO (default paper-s2) as an SSP 1.0 archive (e.g. --out system.ssp): the
    four FMUs and SystemStructure.ssd, each component's parameters bound on it, which
    libcosim applies (docs/non-python-hosts.md); `ftcekf run system.ssp --out DIR` flies it."""
    from cosim.flight.runner import ensure_fmus
    from cosim.flight.scenarios import load_scenario
    from cosim.flight.ssp_export import export_ssp
    from cosim.fmi.archive import check_writable_file
    scn = load_scenario(scenario, overrides(stop_time, seed))
    check_writable_file(Path(out_file))            # before building the FMUs
    if tuned:
        from cosim.flight.scenarios import apply_tuned
        scn = apply_tuned(scn, tuned)
    fmu_dir = fmu_dir_of(fmu_dir)
    ensure_fmus(fmu_dir, echo=click.echo)
    p = export_ssp(scn, Path(out_file), fmu_dir)
    n = sum(len(v) for v in scn.fmu_parameters().values())
    click.echo(f"wrote {p} ({scn.name}: 4 FMUs, {n} parameters, stop time {scn.stop_time_s:g} s); "
               f"run it with `ftcekf run {p} --out DIR`")


@main.command()
@click.argument("log_file", metavar="LOG.csv", type=click.Path(dir_okay=False))
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False),
              help="Estimates CSV to write.")
@click.option("--fmu-dir", default=None, type=click.Path(file_okay=False), help=FMU_DIR_HELP)
@click.option("--mode", type=click.Choice(_ESTIMATOR_MODES), default="ftcekf", show_default=True,
              help="ftcekf: switch to CEKF2 on a gyro fault; cekf1: CEKF1 only.")
@click.option("--q-preset", type=click.Choice(_Q_PRESETS), default=None,
              help="Process noise Q of Table 5 (default: the preset's; paper: not_optimized).")
@click.option("--preset", type=click.Choice(("robust", "paper", "auto")), default="robust", show_default=True,
              help="Estimator preset (docs/estimator-fmu.md): robust for a log of a real or foreign vehicle, "
                   "paper for the paper's scheme; --set and --params values override its entries.")
@click.option("--noise-profile", type=click.Choice(_NOISE_PROFILES), default="realistic", show_default=True,
              help="Sensor profile the estimator assumes (FTCEKF noise_profile: matched R, quantization, GPS "
                   "latency); the default of `ftcekf static-log`.")
@click.option("--align/--no-align", default=True, show_default=True,
              help="Start from the log's first readings (heading from the magnetometer, position and "
                   "velocity from the GPS) instead of the paper's X0 (yaw -60 deg); *0_hat given by --set or "
                   "--params win.")
@click.option("--set", "assignments", multiple=True, metavar="NAME=VALUE",
              help="Any other FTCEKF.fmu parameter (repeatable), e.g. --set detector_mode=paper.")
@click.option("--quiet", is_flag=True, help="Do not print the FMU's warnings nor the progress bar.")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="Parameter file written by `ftcekf calibrate` (its [parameters.FTCEKF], before --set).")
def estimate(log_file, out_file, fmu_dir, mode, q_preset, preset, noise_profile, align, assignments, quiet,
             params_file):
    """Feed a recorded sensor LOG.csv through FTCEKF.fmu alone; write the estimates,
    standard deviations, fault flag and active mode per sample (docs/estimator-fmu.md)."""
    from cosim.flight.results import removed_if_left_empty
    with removed_if_left_empty(Path(out_file).parent):    # not left behind by an error below
        _estimate(log_file, out_file, fmu_dir, mode, q_preset, preset, noise_profile, align, assignments, quiet,
                  params_file)


def _estimate(log_file, out_file, fmu_dir, mode, q_preset, preset, noise_profile, align, assignments, quiet,
              params_file):
    from cosim.fmi.build import build_all
    from cosim.flight.results import check_writable_dir
    from cosim.studies.estimate import estimate_to_file, parse_assignments, scan_sensor_log
    check_writable_dir(Path(out_file).parent)     # before reading the log
    log = scan_sensor_log(log_file)                # validated in one pass, read again while estimating
    params = {"mode": mode, "preset": preset, "noise_profile": noise_profile,
              **({"q_preset": q_preset} if q_preset else {})}
    from cosim.flight.params_file import estimator_params
    from cosim.studies.estimate import initial_alignment
    given = {**estimator_params(params_file), **parse_assignments(assignments)}
    if align:
        params.update(initial_alignment(log))
    params.update(given)
    from estimator_fmu.config import Q_PRESETS
    given_q = [n for n in ("Q1", "Q2", "Q3", "Q4") if n in params]
    if given_q and params.get("q_preset", "not_optimized") in Q_PRESETS:
        # a Q given on its own switches to custom values, the others from the chosen preset
        base = params.get("q_preset", "not_optimized")
        for n, v in zip(("Q1", "Q2", "Q3", "Q4"), Q_PRESETS[base]):
            params.setdefault(n, repr(v))
        params["q_preset"] = "custom"
        click.echo(f"{', '.join(given_q)} given: q_preset = custom, the other Q from {base}", err=True)
    fmu_dir = fmu_dir_of(fmu_dir)
    build_all(fmu_dir, names=["FTCEKF"], progress=lambda n: click.echo(f"built {fmu_dir / n}.fmu"))
    # warnings (e.g. a skipped non-finite reading) as they come; errors end up in the one-line message
    notes = []

    def sink(line):
        if line.startswith("[warning] FTCEKF: robust:"):      # the preset's note: with the summary below
            notes.append(line.split("robust: ", 1)[1])
        elif line.startswith("[warning]") and not quiet:
            click.echo(line, err=True)
    from tqdm import tqdm
    bar = None

    def progress(n_rows):
        nonlocal bar
        if bar is None:            # at the first block, so that set-up errors print alone
            bar = tqdm(total=len(log), desc=Path(log_file).name, unit="sample", mininterval=0.5,
                       leave=True, disable=quiet)
        bar.update(n_rows)
    try:
        res = estimate_to_file(log, out_file, fmu_dir / "FTCEKF.fmu", params, log_sink=sink,
                               progress=progress)
    finally:
        if bar is not None:
            bar.close()
    det = (f", gyro fault declared at t = {res.detection_time_s:.6g} s"
           if res.detection_time_s is not None else "")
    click.echo(f"{log_file}: {res.n_rows} of {len(log)} samples (h = {log.step_s:g} s) -> {out_file}{det}")
    click.echo(f"  estimator preset {preset}, noise profile {params.get('noise_profile', noise_profile)}"
               + "".join(f"; {n}" for n in notes))
    if not res.completed:
        click.echo(f"  ended early: {res.end_reason}")
        sys.exit(1)


__all__ = ["export_ssp_cmd", "estimate"]

"""The ``ftcekf`` command line.

Exit codes: 0 done, 1 simulation ended early, 2 bad input.

A process that has loaded a pythonfmu 0.7.0 FMU binary may corrupt its heap
while exiting (the binary's library destructor resets a C++ static that the
C++ exit handlers have already destroyed), which turns exit code 0/1/2 into
134 (SIGABRT) now and then, after every result file has been written.  Run
from the command line, ``ftcekf`` therefore ends with the Python exit
handlers followed by ``os._exit(code)`` once an FMU binary is mapped.
"""
from __future__ import annotations

import atexit
import os
import sys
from pathlib import Path

import click

from cosim.archive import ArchiveError
from cosim.build import BuildError
from cosim.master import MasterError
from cosim.scenarios import ScenarioError
from cosim.system import SystemError_

BAD_INPUT = (ScenarioError, SystemError_, ArchiveError, BuildError, MasterError, ValueError)


def _fail(msg: str, code: int = 2):
    click.echo(f"ftcekf: error: {msg}", err=True)
    sys.exit(code)


def _fmu_binaries_loaded() -> bool:
    """Whether an FMU shared library (``<fmu>/binaries/<platform>/``) is mapped."""
    try:
        with open("/proc/self/maps") as f:
            return "/binaries/linux64/" in f.read()
    except OSError:          # not Linux: assume so
        return True


def _exit_process(code) -> None:
    """Leave with ``code`` (SystemExit semantics); skip the C-level exit
    handlers if an FMU binary is loaded (see the module docstring)."""
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    if not _fmu_binaries_loaded():
        sys.exit(code)
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


class _Group(click.Group):
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if args is not None or not standalone_mode:   # called from Python (CliRunner, tests)
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            super().main(args, prog_name, complete_var, standalone_mode, **extra)
            code = 0
        except SystemExit as exc:
            code = exc.code
        _exit_process(code)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except BAD_INPUT as exc:
            _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        except FileNotFoundError as exc:
            _fail(f"{exc.filename}: no such file")


@click.group(cls=_Group)
@click.version_option(package_name="ftcekf-cosim")
def main():
    """Fault-tolerant EKF attitude estimation for a quadrotor as FMI 2.0 FMUs."""


@main.command()
@click.option("--out", "out_dir", default="fmus", show_default=True, type=click.Path(file_okay=False),
              help="Folder for the FMUs.")
@click.option("--force", is_flag=True, help="Rebuild even if up to date.")
@click.option("--write-ssd", is_flag=True,
              help="Also regenerate cosim/data/SystemStructure.ssd from the built FMUs (developers).")
def build(out_dir, force, write_ssd):
    """Build Quadrotor.fmu, Sensors.fmu, FTCEKF.fmu and SMC.fmu."""
    from cosim.build import FMU_SPECS, build_all
    built = build_all(Path(out_dir), force=force, progress=lambda n: click.echo(f"built {out_dir}/{n}.fmu"))
    if not built:
        click.echo(f"{', '.join(f'{n}.fmu' for n in FMU_SPECS)} up to date in {out_dir}/")
    if write_ssd:
        from cosim.system import to_ssd_xml
        from cosim.wiring import make_default_system
        dest = Path(__file__).parent / "data" / "SystemStructure.ssd"
        dest.write_bytes(to_ssd_xml(make_default_system(Path(out_dir))))
        click.echo(f"wrote {dest}")


def _overrides(stop_time, seed):
    o = {}
    if stop_time is not None:
        o["stop_time_s"] = float(stop_time)
    if seed is not None:
        o["seed"] = int(seed)
    return o


@main.command()
@click.argument("scenario")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--stop-time", type=float, default=None, help="Stop time [s] (default: the scenario's).")
@click.option("--seed", type=int, default=None, help="Noise seed (default: the scenario's).")
@click.option("--fmu-dir", default="fmus", show_default=True, type=click.Path(file_okay=False))
@click.option("--tuned", type=click.Path(dir_okay=False), default=None,
              help="Parameter override file written by `ftcekf tune`.")
def run(scenario, out_dir, stop_time, seed, fmu_dir, tuned):
    """Fly one SCENARIO (paper-s1, paper-s2, ..., a .toml file, or an .ssp archive) through the FMUs."""
    if scenario.endswith(".ssp"):  # the system, parameters and FMUs of an `ftcekf export-ssp` archive
        from cosim.cli_interop import run_ssp_command
        sys.exit(run_ssp_command(scenario, out_dir, stop_time, seed, tuned))
    from cosim.runner import ensure_fmus, run_scenario
    from cosim.scenarios import load_scenario
    scn = load_scenario(scenario, _overrides(stop_time, seed))
    if tuned:
        from cosim.scenarios import apply_tuned
        scn = apply_tuned(scn, tuned)
    ensure_fmus(Path(fmu_dir), echo=click.echo)
    s = run_scenario(scn, Path(out_dir), Path(fmu_dir))
    _print_summary(s, out_dir)
    sys.exit(0 if s["completed"] else 1)


def _print_summary(s: dict, out_dir) -> None:
    click.echo(f"{s['scenario']}: {'completed' if s['completed'] else 'ENDED EARLY'} at t = "
               f"{s.get('end_time_s')} s ({s['wall_time_s']:.2f} s wall) -> {out_dir}/results.csv")
    if not s["completed"]:
        click.echo(f"  end reason: {s['end_reason']}")
    for w, v in (s.get("rmse_deg") or {}).items():
        if v["roll"] is not None:
            click.echo(f"  RMSE {w:8s} roll {v['roll']:.3f}  pitch {v['pitch']:.3f}  "
                       f"yaw {v['yaw']:.3f}  magnitude {v['magnitude']:.3f} deg")
    if s.get("detection_time_s") is not None:
        click.echo(f"  fault declared at t = {s['detection_time_s']:.2f} s")


@main.command()
@click.option("--out", "out_dir", default="results/paper", show_default=True, type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=1, show_default=True, help="Noise seed of every scenario.")
@click.option("--fmu-dir", default="fmus", show_default=True, type=click.Path(file_okay=False))
@click.option("--stop-time", type=float, default=None, help="Shorter flights for a quick look [s].")
@click.option("--tuned", type=click.Path(dir_okay=False), default=None,
              help="Tuned Q override file (from `ftcekf tune filter`).")
def reproduce(out_dir, seed, fmu_dir, stop_time, tuned):
    """Re-create Table 5 and Figs 5-15 of the paper in OUT."""
    from cosim.reproduce import reproduce as _rep
    code = _rep(Path(out_dir), seed=seed, fmu_dir=Path(fmu_dir), stop_time_s=stop_time,
                tuned=tuned, echo=click.echo)
    sys.exit(code)


@main.command()
@click.argument("directory", type=click.Path(file_okay=False, exists=True))
def report(directory):
    """Re-draw figures and report.md from existing results in DIRECTORY."""
    from cosim.reproduce import write_report
    path = write_report(Path(directory), echo=click.echo)
    click.echo(f"wrote {path}")


from cosim import cli_tune  # noqa: E402,F401  (registers `ftcekf tune`)
from cosim import cli_interop  # noqa: E402,F401  (registers `ftcekf export-ssp`, `ftcekf estimate`)
from cosim import cli_campaign  # noqa: E402,F401  (registers `ftcekf campaign`)

if __name__ == "__main__":  # pragma: no cover
    # `python -m cosim.cli`: run the group of the imported module `cosim.cli`,
    # on which the sub-command modules above registered their commands.
    from cosim.cli import main as _main
    _main()

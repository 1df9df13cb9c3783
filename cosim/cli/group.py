"""The ``ftcekf`` command group and what every command shares.

The commands live in the sibling modules (flights, interop, tune, campaign, clean,
calibrate), each registering on :data:`main`.  :mod:`cosim.cli` names, in
:data:`COMMAND_MODULES`, which module registers which command; the group
imports a command's module only when that command is asked for (``ftcekf run``
does not pay for the tuning and campaign machinery), and all of them for the
command list of ``ftcekf --help``.  This module imports no command module.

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

from cosim.fmi.archive import ArchiveError
from cosim.fmi.build import BuildError
from cosim.fmi.master import MasterError
from cosim.flight.scenarios import ScenarioError
from cosim.fmi.system import SystemError_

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


#: command name -> the cosim.cli module that registers it (filled by cosim/cli/__init__.py;
#: tests/test_cli_lazy.py checks it against what the modules register)
COMMAND_MODULES: dict[str, str] = {}


class _Group(click.Group):
    def _load(self, module: str) -> None:
        import importlib
        importlib.import_module(f"cosim.cli.{module}")

    def get_command(self, ctx, cmd_name):
        if cmd_name not in self.commands and cmd_name in COMMAND_MODULES:
            self._load(COMMAND_MODULES[cmd_name])
        return super().get_command(ctx, cmd_name)

    def list_commands(self, ctx):
        for module in sorted(set(COMMAND_MODULES.values())):
            self._load(module)
        return super().list_commands(ctx)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        code = self._main_one_line(args, prog_name, complete_var, **extra)
        if args is not None:                           # called from Python (CliRunner, tests)
            sys.exit(code)
        _exit_process(code)

    def _main_one_line(self, args, prog_name, complete_var, **extra) -> int:
        """click's standalone main, with a usage error as one line on standard error
        (``ftcekf: error: COMMAND: what is wrong (COMMAND --help)``, exit 2) instead of
        click's four (usage, hint, blank, error)."""
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            if isinstance(exc, getattr(click.exceptions, "NoArgsIsHelpError", ())):
                exc.show()                             # `ftcekf` alone: the help, as click prints it
                return exc.exit_code
            where = exc.ctx.command_path if exc.ctx is not None else "ftcekf"
            click.echo(f"ftcekf: error: {where}: {exc.format_message().rstrip('.')} "
                       f"(see '{where} --help')", err=True)
            return exc.exit_code
        except click.ClickException as exc:
            click.echo(f"ftcekf: error: {exc.format_message()}", err=True)
            return exc.exit_code
        except click.Abort:
            click.echo("Aborted!", err=True)
            return 1
        except SystemExit as exc:
            return exc.code
        return rv if isinstance(rv, int) else 0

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


#: Help of every --fmu-dir option (and of `build --out`).
FMU_DIR_HELP = ("Folder of the FMUs, built there first if missing or stale [default: fmus/ of the "
                "project's checkout when run inside it, else fmus/VERSION in the per-user cache that "
                "`ftcekf clean` empties: $FTCEKF_CACHE_DIR, else $XDG_CACHE_HOME/ftcekf, else ~/.cache/ftcekf].")


def fmu_dir_of(value) -> Path:
    """The --fmu-dir given, else :func:`cosim.fmi.build.default_fmu_dir`."""
    from cosim.fmi.build import default_fmu_dir
    return Path(value) if value else default_fmu_dir()


def overrides(stop_time, seed):
    o = {}
    if stop_time is not None:
        o["stop_time_s"] = float(stop_time)
    if seed is not None:
        o["seed"] = int(seed)
    return o


def print_summary(s: dict, out_dir) -> None:
    click.echo(f"{s['scenario']}: {'completed' if s['completed'] else 'ENDED EARLY'} at t = "
               f"{s.get('end_time_s')} s ({s['wall_time_s']:.2f} s wall) -> {out_dir}/results.csv")
    if not s["completed"]:
        click.echo(f"  end reason: {s['end_reason']}")
    if s.get("estimator_preset"):
        over = s.get("estimator_preset_overrides") or {}
        click.echo(f"  estimator preset {s['estimator_preset']}"
                   + (": " + ", ".join(f"{k} = {v!r}" for k, v in over.items()) if over else ""))
    for w, v in (s.get("rmse_deg") or {}).items():
        if v["roll"] is not None:
            click.echo(f"  RMSE {w:8s} roll {v['roll']:.3f}  pitch {v['pitch']:.3f}  "
                       f"yaw {v['yaw']:.3f}  magnitude {v['magnitude']:.3f} deg")
    for a in s.get("rmse_after_faults_deg") or ():
        if a.get("roll") is not None:
            part = f" (to t = {a['partial_to_s']:g} s)" if a.get("partial_to_s") is not None else ""
            click.echo(f"  RMSE {a['window']} after {a['sensor']} {a['mode']}{part}: roll {a['roll']:.3f}  "
                       f"pitch {a['pitch']:.3f}  yaw {a['yaw']:.3f}  magnitude {a['magnitude']:.3f} deg")
    for sensor, f in (s.get("false_alarms") or {}).items():
        if f["count"]:
            click.echo(f"  false alarm: {sensor} declared {f['count']} time(s) without its fault, first at "
                       f"t = {f['first_time_s']:.2f} s (test: {f['test']})")
    det = s.get("detection_time_s")
    declared = s.get("faults_declared") or ()
    # the gyro detector's declaration is printed once: as the gyro's event when it is one
    if det is not None and not any(e["sensor"] == "gyro" and abs(e["time_s"] - det) < 1e-9 for e in declared):
        click.echo(f"  fault declared at t = {det:.2f} s")
    events = sorted([(e["time_s"], 0, e) for e in declared]
                    + [(e["time_s"], 1, e) for e in s.get("faults_cleared") or ()], key=lambda x: x[:2])
    for t, cleared, e in events:
        if cleared:
            by = f"; declared by {e['declared_by']}" if e.get("declared_by") else ""
            click.echo(f"  {e['sensor']} cleared (re-admitted) at t = {t:.2f} s (test: {e['test'] or 'n/a'}{by})")
        else:
            click.echo(f"  {e['sensor']} declared faulty at t = {t:.2f} s (test: {e['test'] or 'n/a'})")

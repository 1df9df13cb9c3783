"""Run a scenario through the four FMUs and write its result files.

The output folder (``--out``), all before the first step: it exists or is
created and a file can be created in it; no results.partial.csv of an
unfinished run is there (the new run is refused, exit 2: rows already flown
are never mixed with new ones nor deleted); the flight's step count fits
results.csv; its size fits the disk's free space (checked once the columns
are known, before the first step).

While flying, rows go to results.partial.csv, a chunk at a time
(:data:`cosim.fmi.master.CHUNK_ROWS` rows, written and fsync'ed as they
come): a SIGKILL or a power loss leaves that file, at most one chunk behind.
A run that ends under control (completed, a failing FMU, Ctrl-C) is made
whole in this order:

1. an older results.csv in the folder is removed;
2. summary.json is written atomically (temporary file, fsync, rename); it
   names results.csv and gives its byte and row counts;
3. results.partial.csv is renamed to results.csv, and the folder fsync'ed.

So results.csv never stands next to a summary.json that is not its own: if
the process dies between the steps, results.csv is absent and
results.partial.csv still there (:func:`cosim.flight.results.check_pair`
tells a whole pair).  Ctrl-C gives a summary with ``completed: false`` and
``interrupted: true``.  If the disk fills while flying, the run stops at that
chunk, results.partial.csv is cut back to its last whole row and kept, no
summary.json is written (an older pair stays as it was) and the summary
returned says so.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Optional

from cosim.fmi.archive import fsync_folder
from cosim.fmi.build import build_all
from cosim.fmi.master import MasterConfig, RunResult, run_system
from cosim.flight.results import (PARTIAL_NAME, RESULTS_NAME, SUMMARY_NAME, ResultsSink, check_out_dir,
                                  check_storable, write_json)
from cosim.flight.scenarios import Scenario, scenario_to_dict
from cosim.fmi.system import SystemDescription, load_system
from cosim.fmi.wiring import rewire_feedback

DEFAULT_FMU_DIR = Path("fmus")


def ensure_fmus(fmu_dir: Path = DEFAULT_FMU_DIR, echo: Optional[Callable[[str], None]] = None) -> list[Path]:
    """Build the FMUs that are missing or older than their sources."""
    return build_all(Path(fmu_dir), progress=(lambda n: echo(f"built {Path(fmu_dir) / n}.fmu")) if echo else None)


def system_for(scn: Scenario, system: SystemDescription | None = None) -> SystemDescription:
    system = load_system() if system is None else system
    return rewire_feedback(system, scn.feedback)


def preflight(scn: Scenario, out_dir: Path) -> int:
    """The checks that need no FMU (see the module docstring); returns the step count.
    Raises :class:`cosim.flight.results.OutputError` (exit code 2)."""
    n_steps = check_storable(scn.stop_time_s, scn.step_size_s)
    check_out_dir(out_dir)
    return n_steps


def run_scenario(scn: Scenario, out_dir: Path, fmu_dir: Path = DEFAULT_FMU_DIR,
                 system: SystemDescription | None = None, progress: bool | Callable = True,
                 log_sink=None, fsync: bool = True, writer: Optional[str] = None) -> dict:
    """Fly ``scn``; write out_dir/results.csv and out_dir/summary.json (see the module docstring).

    Returns the summary dict.  A run that ends early still writes every row it
    computed and a summary with completed = false and the reason.
    """
    out_dir = Path(out_dir)
    n_steps = preflight(scn, out_dir)
    sysd = system_for(scn, system)
    cb = None
    state = {"last": 0, "bar": None}
    if progress is True:
        from tqdm import tqdm

        def cb(k):
            # created at the first step, so set-up errors print alone
            if state["bar"] is None:
                state["bar"] = tqdm(total=n_steps, desc=scn.name, unit="step", mininterval=0.5,
                                    leave=True)
            if k - state["last"] >= 500 or k == n_steps:
                state["bar"].update(k - state["last"])
                state["last"] = k
    elif callable(progress):
        cb = progress
    faults = [[f.sensor, f.mode, float(f.time_s)] for f in scn.faults if f.sensor != "none"]
    sink = ResultsSink(out_dir, scn.fault_time_s, fsync=fsync, writer=writer, faults=faults)
    t0 = time.perf_counter()
    try:
        res: RunResult = run_system(sysd, fmu_dir, MasterConfig(scn.stop_time_s, scn.step_size_s,
                                                                 algorithm=scn.algorithm),
                                    scn.fmu_parameters(), progress=cb, log_sink=log_sink, sink=sink)
    except BaseException:
        # refused before the first step (bad parameter, no disk space ...): the
        # partial file, if it was opened, holds the header only
        sink.close()
        if sink.opened and sink.rows == 0:
            sink.partial_path.unlink(missing_ok=True)
        raise
    finally:
        if state["bar"] is not None:
            state["bar"].close()
    sink.close()
    wall = time.perf_counter() - t0
    summary = {
        "scenario": scn.name,
        "description": scn.description,
        "seed": scn.seed,
        "stop_time_s": scn.stop_time_s,
        "step_size_s": scn.step_size_s,
        "noise_profile": scn.noise_profile,
        # the estimator's named setting and every FTCEKF value the scenario flies off it
        "estimator_preset": scn.resolved_estimator_preset,
        "estimator_preset_overrides": scn.preset_overrides(),
        "fault_time_s": scn.fault_time_s,
        "completed": res.completed,
        "interrupted": res.interrupted,
        "end_reason": res.end_reason,
        "wall_time_s": wall,
        "real_time_factor": (res.end_time_s / wall) if wall > 0 else None,
    }
    summary.update(sink.metrics())
    summary["scenario_config"] = scenario_to_dict(scn)
    summary["units"] = {"time": "s", **res.units}
    summary["fmu_log_tail"] = res.logs[-20:]
    if sink.error is not None:
        reason = res.end_reason if not res.completed else \
            f"the results could not be written ({sink.error.strerror or sink.error})"
        summary["completed"] = False
        summary["end_reason"] = (f"{reason}; the rows up to t = {summary.get('end_time_s')} s are "
                                 f"kept in {out_dir / PARTIAL_NAME} (no summary.json written)")
        summary.update(results_file=PARTIAL_NAME, results_rows=sink.rows, results_bytes=sink.bytes)
        return summary
    summary.update(results_file=RESULTS_NAME, results_rows=sink.rows, results_bytes=sink.bytes)
    try:
        (out_dir / RESULTS_NAME).unlink(missing_ok=True)        # 1. an older table goes first
        write_json(out_dir / SUMMARY_NAME, summary)               # 2. the summary, atomically
        os.replace(out_dir / PARTIAL_NAME, out_dir / RESULTS_NAME)  # 3. the table, renamed
        fsync_folder(out_dir)
    except OSError as exc:
        summary["completed"] = False
        summary["end_reason"] = (f"{res.end_reason}; then the result files could not be completed "
                                 f"({exc.strerror or exc}): the rows are kept in {out_dir / PARTIAL_NAME}")
        summary["results_file"] = PARTIAL_NAME
    return summary

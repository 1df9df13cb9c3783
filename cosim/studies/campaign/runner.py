"""Run a campaign: local worker processes or a Dask cluster, streaming each result to
the output folder (:mod:`cosim.studies.campaign.store`) the moment it arrives; and the
cross-check of some runs through the four FMUs.

Every run is one :func:`cosim.flight.coreloop.simulate` flight (the FMUs' core code,
bit-identical to the FMU system, tests/test_coreloop.py) with both filters'
estimates recorded, so CEKF1, CEKF2 and the FTCEKF output are scored on the
same flight (the controller flies on the FTCEKF output;
:mod:`cosim.studies.campaign.metrics`).
"""
from __future__ import annotations

import json
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cosim.fmi.archive import atomic_write_bytes
from cosim.studies.campaign.metrics import flight_metrics
from cosim.studies.campaign.params import RunParams, make_params
from cosim.studies.campaign.spec import CampaignSpec, RunSpec
from cosim.studies.campaign.store import CampaignError, RunStore, _jsonable, code_digest, prepare, rebuild_table


class CampaignInterrupted(RuntimeError):
    """Stopped before every run finished; the finished ones are on disk."""

    def __init__(self, done: int, total: int):
        super().__init__(f"interrupted: {done} of {total} runs on disk; finish with --resume")
        self.done, self.total = done, total


# ================================================================== one run (worker side)
def run_params(params: dict) -> RunParams:
    return make_params(params, "run")


def run_task(task: dict) -> dict:
    """Fly one run (worker side).  ``task = {"run_id", "draw", "cell", "cell_label", "params_hash",
    "params"}``; returns the record written to runs/<run_id>.json.  Never raises for a run
    that fails: the error is recorded in the metrics."""
    from cosim.flight.coreloop import simulate
    t0 = time.perf_counter()
    rec = {k: task.get(k, "") for k in ("run_id", "draw", "cell", "cell_label", "case_label", "params_hash")}
    rec["params"] = task["params"]
    try:
        p = run_params(task["params"])
        r = simulate(p.loop_config(), record=True, record_filters=True)
        mon = None
        if "monitor_statistic" in r.extra:
            mon = {"statistic": r.extra["monitor_statistic"], "reason": r.extra["monitor_reason"],
                   "detection_time_s": r.extra["monitor_detection_time_s"]}
        m = flight_metrics(p, r.t, r.x_true, {"ftcekf": r.x_hat, "cekf1": r.extra["x_cekf1"],
                                             "cekf2": r.extra["x_cekf2"]}, r.statistic, r.completed,
                           r.end_reason, r.detection_time_s, r.extra["detector_reason"], r.ref_pos, mon,
                           r.extra["events"], r.extra["detection_known_s"])
        m["error"] = ""
    except Exception as exc:  # a bug or an invalid value: keep the campaign going, record it
        m = {"completed": False, "end_reason": f"error: {type(exc).__name__}: {exc}", "error": repr(exc)}
    m["wall_time_s"] = time.perf_counter() - t0
    m["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    rec["metrics"] = m
    return rec


def task_of(r: RunSpec) -> dict:
    return {"run_id": r.run_id, "draw": r.draw, "cell": r.cell, "cell_label": r.cell_label,
            "case_label": r.case_label, "params_hash": r.params_hash(), "params": r.params.to_dict()}


# ================================================================== execution
@dataclass
class Outcome:
    total: int
    already_done: int
    ran: int
    failed: int
    wall_time_s: float
    out_dir: Path



def _iter_local(tasks: list[dict], workers: int):
    """Yield results as they finish from a local process pool (or in-process for workers = 1)."""
    if workers <= 1:
        for t in tasks:
            yield run_task(t)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed
    ex = ProcessPoolExecutor(max_workers=workers)
    try:
        futs = [ex.submit(run_task, t) for t in tasks]
        for f in as_completed(futs):
            yield f.result()
    finally:
        ex.shutdown(wait=False, cancel_futures=True)


def _iter_dask(tasks: list[dict], scheduler: str):
    """Yield results as they finish on a Dask distributed cluster at ``scheduler``."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover
        raise CampaignError("--scheduler needs dask.distributed: pip install 'ftcekf-cosim[campaign]'") from exc
    try:
        client = Client(scheduler, timeout=20, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    futs = []
    try:
        futs = client.map(run_task, tasks, key=[f"ftcekf-run-{t['run_id']}-{t['params_hash']}" for t in tasks],
                          pure=False)
        for f in as_completed(futs, loop=client.loop):
            yield f.result()
    finally:
        try:
            client.cancel([f for f in futs if not f.done()])
        finally:
            client.close()


def execute(spec: CampaignSpec, out_dir: Path, draws: Optional[int] = None, workers: Optional[int] = None,
            scheduler: Optional[str] = None, resume: bool = False, progress: bool = True,
            stop_after: Optional[int] = None, echo: Callable[[str], None] = print,
            table_every_s: float = 30.0) -> Outcome:
    """Fly every missing run of ``spec`` and stream the results to ``out_dir``.

    ``workers``: local processes (default: the CPU count; 1 = in this process).
    ``scheduler``: a Dask scheduler address (``tcp://host:port``), then ``workers`` is ignored.
    ``stop_after``: stop (as if interrupted) after that many new runs (tests); raises
    :class:`CampaignInterrupted`, as does Ctrl-C.
    """
    out_dir = Path(out_dir)
    runs, done, store = prepare(spec, out_dir, draws, resume)
    pending = [task_of(r) for r in runs if r.run_id not in done]
    total = len(runs)
    t0 = time.perf_counter()
    if workers is None:
        workers = os.cpu_count() or 1
    where = f"Dask scheduler {scheduler}" if scheduler else (f"{workers} local worker process(es)"
                                                             if workers > 1 else "this process")
    echo(f"campaign {spec.name}: {total} runs ({len(done)} already on disk, {len(pending)} to fly) on {where}"
         f" -> {out_dir}")
    hist = (store.read_manifest() or {}).get("code_digest_history")
    if hist and pending:
        echo(f"warning: the core/campaign code changed since runs were stored ({hist[-1]} -> {code_digest()}); "
             "old and new runs may differ")
    bar = None
    if progress and pending:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=len(done), unit="run", desc=spec.name, smoothing=0.05,
                   dynamic_ncols=True)
    ran = failed = fas = missed = 0
    last_table = time.monotonic()
    interrupted = False
    gen = _iter_dask(pending, scheduler) if scheduler else _iter_local(pending, workers)
    try:
        for rec in gen:
            store.write_run(rec)
            ran += 1
            m = rec["metrics"]
            failed += bool(m.get("error"))
            fas += bool(m.get("false_alarm"))
            missed += bool(m.get("missed"))
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"false alarms {fas}, missed {missed}, errors {failed}", refresh=False)
            if time.monotonic() - last_table > table_every_s:
                rebuild_table(out_dir)
                last_table = time.monotonic()
            if stop_after is not None and ran >= stop_after:
                interrupted = True
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if hasattr(gen, "close"):
            gen.close()
        if bar is not None:
            bar.close()
        rebuild_table(out_dir)
    on_disk = len(done) + ran
    if interrupted:
        raise CampaignInterrupted(on_disk, total)
    return Outcome(total, len(done), ran, failed, time.perf_counter() - t0, out_dir)


# ================================================================== FMU cross-check
#: Metrics that exist on the core path only (not FMU outputs): skipped by the FMU cross-check.
_CORE_ONLY = ("rmse_cekf1", "rmse_cekf2", "cekf1_", "cekf2_", "monitor_")
#: The every-sensor layer's metrics come from the estimator's events (FTCEKF.events), which the FMU
#: system's results do not carry whole (their tests): recomputed from the core path only.
_CORE_ONLY += ("declared_", "ft_false", "isolation_", "fault_detect", "fault2_detect", "crashed", "pos_err_tf")


def verify_fmu(spec: CampaignSpec, out_dir: Path, k: int, fmu_dir: Path, draws: Optional[int] = None,
               echo: Callable[[str], None] = print) -> dict:
    """Re-fly ``k`` FMU-expressible runs of the campaign through the four FMUs
    (cosim.fmi.master.run_system with the run's Scenario parameters) and compare
    with the core path: the FTCEKF estimate arrays and every FTCEKF metric.

    Runs are taken evenly spaced over the campaign's FMU-expressible runs
    (trajectory helix or hover, no gusts) in cell-major order, so they cover the
    grid cells.  Writes ``out_dir/verify_fmu.json``.  CEKF1/CEKF2 estimates are
    not FMU outputs: only the FTCEKF output is compared.
    """
    from cosim.flight.coreloop import simulate
    from cosim.fmi.master import MasterConfig, run_system
    from cosim.flight.runner import ensure_fmus, system_for
    from plant_fmu.params import STATE_NAMES

    runs = spec.expand(draws)
    # cell-major order, so evenly spaced picks cover the grid cells (and the draws within them)
    cand = sorted((r for r in runs if r.params.fmu_expressible()[0]), key=lambda r: (r.cell, r.draw))
    skipped = {}
    for r in runs:
        ok, why = r.params.fmu_expressible()
        if not ok:
            skipped[why] = skipped.get(why, 0) + 1
    out = {"requested": k, "expressible_runs": len(cand), "not_expressible": skipped, "runs": []}
    if k <= 0 or not cand:
        RunStore(out_dir).dir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(Path(out_dir) / "verify_fmu.json", (json.dumps(out, indent=2) + "\n").encode())
        return out
    idx = sorted(set(np.linspace(0, len(cand) - 1, min(k, len(cand))).round().astype(int).tolist()))
    ensure_fmus(Path(fmu_dir), echo=echo)
    for i in idx:
        r = cand[i]
        p = r.params
        scn = p.scenario()
        t0 = time.perf_counter()
        res = run_system(system_for(scn), Path(fmu_dir), MasterConfig(scn.stop_time_s, scn.step_size_s),
                         scn.fmu_parameters())
        wall_fmu = time.perf_counter() - t0
        cols = res.columns
        col = {c: j for j, c in enumerate(cols)}
        d = res.data
        t = d[:, 0]
        xt = np.column_stack([d[:, col[f"Quadrotor.{s}"]] for s in STATE_NAMES])
        xh = np.column_stack([d[:, col[f"FTCEKF.{s}_hat"]] for s in STATE_NAMES])
        stat = d[:, col["FTCEKF.detector_statistic"]]
        det = float(d[-1, col["FTCEKF.detection_time_s"]]) if len(d) else -1.0
        known = float(d[-1, col["FTCEKF.detection_known_s"]]) if len(d) else -1.0
        ref = np.column_stack([d[:, col[f"SMC.{a}_d"]] for a in ("x", "y", "z")])
        m_fmu = flight_metrics(p, t, xt, {"ftcekf": xh}, stat, res.completed, res.end_reason,
                               None if det < 0 else det, "", ref, detection_known_s=None if known < 0 else known)
        t0 = time.perf_counter()
        core = simulate(p.loop_config(), record=True)
        wall_core = time.perf_counter() - t0
        m_core = flight_metrics(p, core.t, core.x_true, {"ftcekf": core.x_hat}, core.statistic, core.completed,
                                core.end_reason, core.detection_time_s, "", core.ref_pos,
                                detection_known_s=core.extra["detection_known_s"])
        n = min(len(t), len(core.t))
        same_arrays = (len(t) == len(core.t) and np.array_equal(t, core.t) and np.array_equal(xt, core.x_true)
                       and np.array_equal(xh, core.x_hat))
        diffs = {}
        for key, v in m_core.items():
            if key.startswith(_CORE_ONLY) or key in ("end_reason", "detector_reason"):
                continue
            w = m_fmu.get(key)
            if isinstance(v, float) and isinstance(w, float):
                if not (v == w or (math.isnan(v) and math.isnan(w))):
                    diffs[key] = [v, w]
            elif v != w:
                diffs[key] = [v, w]
        stored = RunStore(out_dir).read_runs().get(r.run_id)
        rec_diff = None
        if stored is not None and stored.get("params_hash") == r.params_hash():
            rec_diff = {}
            for key, v in stored["metrics"].items():
                if key not in m_fmu or key.startswith(_CORE_ONLY) or key == "detector_reason":
                    continue
                w = _jsonable(m_fmu[key])
                if v != w:
                    rec_diff[key] = [v, w]
        entry = {"run_id": r.run_id, "cell": r.cell_label, "stop_time_s": p.stop_time_s,
                 "campaign_record_differing": rec_diff,
                 "arrays_bit_identical": bool(same_arrays),
                 "max_abs_diff_x_hat": float(np.max(np.abs(xh[:n] - core.x_hat[:n]))) if n else None,
                 "metrics_differing": diffs, "fmu_wall_s": wall_fmu, "core_wall_s": wall_core,
                 "fmu_completed": res.completed, "core_completed": core.completed}
        out["runs"].append(entry)
        echo(f"verify-fmu {r.run_id} ({r.cell_label}): "
             f"{'bit-identical' if same_arrays and not diffs else 'DIFFERENT'} "
             f"(FMU {wall_fmu:.1f} s, core {wall_core:.1f} s)")
    out["all_identical"] = all(e["arrays_bit_identical"] and not e["metrics_differing"]
                               and not e["campaign_record_differing"] for e in out["runs"])
    atomic_write_bytes(Path(out_dir) / "verify_fmu.json", (json.dumps(_jsonable(out), indent=2) + "\n").encode())
    return out

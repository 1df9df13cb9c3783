"""Long flights in constant memory: through the four FMUs, and on the bare cores.

Default (issue 15): ``ftcekf run paper-s2 --stop-time T`` for T = 200 s, 1000 s and
3600 s, each in a fresh process (the FMUs through fmpy, results streamed to
results.csv chunk by chunk), then ``ftcekf estimate`` on the one-hour sensor log
made from the 3600 s flight.  For each: the peak resident set size of the
``ftcekf`` processes (ru_maxrss of a wrapper's children: the flight process and
its results writer, the larger of the two), the wall time from spawn to exit,
and the step loop's wall time with the time it spent handing rows to the
writer taken out (``RunResult.loop_wall_s - sink_wall_s``, recorded by running
``cosim.cli.main``, the ``ftcekf`` entry point, with run_system wrapped):
"whole / loop" is the start-up and clean-up overhead of the command.

    python bench/bench_long_flight.py [--durations 200 1000 3600] [--repeat N] [--no-estimate] [--json out.json]

``--cores`` keeps the older measurement: a one-hour flight on the cores in
process (``cosim.flight.coreloop.simulate`` with ``record=False``), with the RSS
at 10 / 30 / 60 min of simulated time and the covariance checks at the end
(tests/test_long_flight.py uses :func:`long_flight`).

    python bench/bench_long_flight.py --cores [--minutes 60]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import cosim.flight.coreloop as coreloop
from cosim.flight.coreloop import LoopConfig

STEP_S = 0.01
MARKS_MIN = (10, 30, 60)


def rss_mib() -> float:
    """Current resident set size [MiB] (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # pragma: no cover
        return peak_rss_mib()


def peak_rss_mib() -> float:
    """Peak resident set size of this process [MiB]: since :func:`reset_peak_rss` where Linux
    can reset it (VmHWM), else since the start (ru_maxrss, KiB on Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 2**20 if sys.platform == "darwin" else r / 1024.0


def reset_peak_rss() -> bool:
    """Reset this process's peak RSS to its current RSS (Linux: ``5`` into /proc/self/clear_refs),
    so that :func:`peak_rss_mib` measures what follows, not what an earlier test allocated."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:  # pragma: no cover - not Linux, or not allowed
        return False


def spd_report(P: np.ndarray) -> dict:
    """Symmetry (relative), Cholesky success and the eigenvalue range of P."""
    asym = float(np.max(np.abs(P - P.T)) / np.max(np.abs(P)))
    try:
        np.linalg.cholesky(P)
        chol = True
    except np.linalg.LinAlgError:
        chol = False
    eig = np.linalg.eigvalsh(0.5 * (P + P.T))
    return {"relative_asymmetry": asym, "cholesky_ok": chol, "min_eig": float(eig[0]),
            "max_eig": float(eig[-1]), "finite": bool(np.isfinite(P).all())}


def long_flight(minutes: float = 60.0, marks_min=MARKS_MIN, cfg: LoopConfig | None = None) -> dict:
    """Fly ``minutes`` of simulated time; returns the measurements (see module doc)."""
    stop_s = 60.0 * minutes
    marks = {int(round(60.0 * m / STEP_S)): m for m in marks_min if m <= minutes}
    rss_at: dict[str, float] = {}
    holder: list = []

    class _MeasuredFTCEKF(coreloop.FTCEKF):
        """The estimator core, counting its steps to sample the RSS at the marks."""

        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.measured_steps = 0      # (not _k: the estimator has a counter of that name)
            holder.append(self)

        def step(self, *a, **k):
            out = super().step(*a, **k)
            self.measured_steps += 1
            m = marks.get(self.measured_steps)
            if m is not None:
                rss_at[f"{m:g}"] = rss_mib()
            return out

    cfg = cfg or LoopConfig(stop_time_s=stop_s, step_size_s=STEP_S)
    original = coreloop.FTCEKF
    coreloop.FTCEKF = _MeasuredFTCEKF
    reset_peak_rss()                       # the flight's peak, not the process's so far
    rss0 = rss_mib()
    t0 = time.perf_counter()
    try:
        res = coreloop.simulate(cfg, record=False)
    finally:
        coreloop.FTCEKF = original
    wall = time.perf_counter() - t0
    est = holder[0]
    x_true, x_hat, u = res.x_true[-1], res.x_hat[-1], res.u[-1]
    ref = res.ref_pos[-1]
    out = {
        "simulated_s": float(res.extra["end_time_s"]),
        "steps": est.measured_steps,
        "completed": res.completed,
        "end_reason": res.end_reason,
        "wall_time_s": wall,
        "steps_per_s": est.measured_steps / wall if wall > 0 else None,
        "rss_start_mib": rss0,
        "rss_at_min_mib": rss_at,
        "peak_rss_mib": max([peak_rss_mib(), rss_mib(), *rss_at.values()]),
        "outputs_finite": bool(np.isfinite(x_true).all() and np.isfinite(x_hat).all()
                               and np.isfinite(u).all()),
        "final_position_m": x_true[6:9].tolist(),
        "final_position_error_m": float(np.linalg.norm(x_true[6:9] - ref)),
        "final_attitude_error_deg": np.degrees(
            (x_hat[:3] - x_true[:3] + np.pi) % (2 * np.pi) - np.pi).tolist(),
        "active_mode": int(est.active_mode),
        "detection_time_s": res.detection_time_s,
        "P_cekf1": spd_report(est.cekf1.P),
        "P_cekf2": None if est.cekf2 is None else spd_report(est.cekf2.P),
    }
    if "10" in rss_at and f"{minutes:g}" in rss_at:
        out["rss_growth_10min_to_end_mib"] = rss_at[f"{minutes:g}"] - rss_at["10"]
    return out


REPO = Path(__file__).resolve().parents[1]

_WRAPPER = ("import json, resource, subprocess, sys, time\n"
            "t0 = time.perf_counter()\n"
            "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
            "wall = time.perf_counter() - t0\n"
            "print(json.dumps({'rc': p.returncode, 'out': p.stdout[-2000:], 'err': p.stderr[-2000:],\n"
            "                  'wall_s': wall, 'rss_kib': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))\n")


def measured(cmd: list) -> dict:
    """Run ``cmd`` as the only child of a fresh wrapper process: exit code, wall time
    from spawn to exit [s], peak RSS [MiB]."""
    w = subprocess.run([sys.executable, "-c", _WRAPPER, *map(str, cmd)], capture_output=True, text=True,
                       cwd=REPO)
    if w.returncode != 0:
        raise RuntimeError(w.stderr)
    r = json.loads(w.stdout)
    return {"rc": r["rc"], "wall_s": r["wall_s"], "peak_rss_mib": r["rss_kib"] / 1024.0,
            "stdout": r["out"], "stderr": r["err"]}


# ``ftcekf`` (its entry point is ``cosim.cli.main``) with the step loop's wall times
# (RunResult.loop_wall_s and .sink_wall_s) written to the file argv[1]
_TIMED_FTCEKF = ("import json, sys\n"
                 "timing = sys.argv[1]\n"
                 "import cosim.flight.runner as runner\n"
                 "_run = runner.run_system\n"
                 "def timed(*a, **k):\n"
                 "    res = _run(*a, **k)\n"
                 "    with open(timing, 'w') as f:\n"
                 "        json.dump({'loop_s': res.loop_wall_s, 'sink_s': res.sink_wall_s}, f)\n"
                 "    return res\n"
                 "runner.run_system = timed\n"
                 "from cosim.cli import main\n"
                 "sys.argv = ['ftcekf', *sys.argv[2:]]\n"
                 "main()\n")


def fmu_flight(stop_s: float, work: Path, fmu_dir: Path) -> dict:
    """``ftcekf run paper-s2 --stop-time stop_s`` in a fresh process."""
    out = work / f"s2_{stop_s:g}"
    timing = work / f"timing_{stop_s:g}.json"
    r = measured([sys.executable, "-c", _TIMED_FTCEKF, timing, "run", "paper-s2", "--stop-time", stop_s,
                  "--out", out, "--fmu-dir", fmu_dir])
    if r["rc"] != 0:
        raise RuntimeError(f"ftcekf run failed ({r['rc']}): {r['stderr']}")
    s = json.loads((out / "summary.json").read_text())
    t = json.loads(timing.read_text())
    r.update(stop_time_s=stop_s, rows=s["results_rows"], csv_mb=s["results_bytes"] / 1e6,
             flight_loop_s=t["loop_s"] - t["sink_s"], results_writing_s=t["sink_s"],
             run_scenario_s=s["wall_time_s"], out=str(out))
    r["whole_over_loop"] = r["wall_s"] / r["flight_loop_s"]
    return r


def estimate_hour(results_csv: Path, work: Path, fmu_dir: Path) -> dict:
    """``ftcekf estimate`` on the sensor log of a results.csv (made block by block)."""
    from cosim.studies.estimate import write_log_from_results
    log = work / "sensor_log_hour.csv"
    n = write_log_from_results(results_csv, log)
    r = measured([sys.executable, "-m", "cosim.cli", "estimate", log, "--out", work / "estimates.csv",
                  "--fmu-dir", fmu_dir, "--quiet"])
    if r["rc"] != 0:
        raise RuntimeError(f"ftcekf estimate failed ({r['rc']}): {r['stderr']}")
    r.update(log_rows=n, log_mb=log.stat().st_size / 1e6)
    return r


def main_fmu(durations, estimate: bool, json_path, repeat: int = 1) -> int:
    from cosim.flight.runner import ensure_fmus
    fmu_dir = REPO / "fmus"
    ensure_fmus(fmu_dir)
    work = Path(tempfile.mkdtemp(prefix="bench_long_flight_"))
    rows = []
    try:
        print(f"ftcekf run paper-s2 through the four FMUs, each in a fresh process (results in {work}):")
        print(f"{'stop [s]':>9} {'rows':>8} {'csv MB':>8} {'peak RSS MiB':>13} {'whole s':>8} "
              f"{'loop s':>8} {'writing s':>10} {'whole/loop':>10}")
        medians = {}
        for T in durations:
            ratios = []
            for _ in range(repeat):
                r = fmu_flight(T, work, fmu_dir)
                rows.append(r)
                ratios.append(r["whole_over_loop"])
                print(f"{T:>9g} {r['rows']:>8d} {r['csv_mb']:>8.1f} {r['peak_rss_mib']:>13.1f} "
                      f"{r['wall_s']:>8.2f} {r['flight_loop_s']:>8.2f} {r['results_writing_s']:>10.2f} "
                      f"{r['whole_over_loop']:>10.3f}")
            medians[T] = float(np.median(ratios))
        if repeat > 1:
            print("median whole/loop over " + str(repeat) + " flights: "
                  + ", ".join(f"{T:g} s: {m:.3f}" for T, m in medians.items()))
        est = None
        if estimate:
            longest = max(rows, key=lambda r: r["stop_time_s"])
            est = estimate_hour(Path(longest["out"]) / "results.csv", work, fmu_dir)
            print(f"ftcekf estimate on the {longest['stop_time_s']:g} s sensor log ({est['log_rows']} rows, "
                  f"{est['log_mb']:.1f} MB): peak RSS {est['peak_rss_mib']:.1f} MiB, {est['wall_s']:.1f} s")
        if json_path:
            Path(json_path).write_text(json.dumps({"flights": rows, "estimate": est}, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", type=float, nargs="+", default=[200.0, 1000.0, 3600.0],
                    help="flight stop times [s] (default 200 1000 3600)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="fly each duration this many times; prints the median whole/loop (default 1)")
    ap.add_argument("--no-estimate", action="store_true", help="skip ftcekf estimate on the longest log")
    ap.add_argument("--cores", action="store_true", help="the in-process flight on the cores instead")
    ap.add_argument("--minutes", type=float, default=60.0, help="--cores: simulated minutes (default 60)")
    ap.add_argument("--json", default=None, help="also write the measurements to this file")
    a = ap.parse_args(argv)
    if not a.cores:
        return main_fmu(a.durations, not a.no_estimate, a.json, max(1, a.repeat))
    r = long_flight(a.minutes)
    print(f"simulated {r['simulated_s']:.0f} s ({r['steps']} steps), completed: {r['completed']} "
          f"({r['end_reason']})")
    print(f"wall time {r['wall_time_s']:.1f} s ({r['steps_per_s']:.0f} steps/s)")
    print(f"peak RSS {r['peak_rss_mib']:.1f} MiB; RSS at start {r['rss_start_mib']:.1f} MiB, "
          + ", ".join(f"{k} min {v:.1f} MiB" for k, v in r["rss_at_min_mib"].items()))
    if "rss_growth_10min_to_end_mib" in r:
        print(f"RSS growth 10 min -> end: {r['rss_growth_10min_to_end_mib']:+.2f} MiB")
    print(f"outputs finite: {r['outputs_finite']}; final position {np.round(r['final_position_m'], 3)} m, "
          f"error to reference {r['final_position_error_m']:.3f} m; active filter CEKF{r['active_mode']}")
    for k in ("P_cekf1", "P_cekf2"):
        p = r[k]
        if p is not None:
            print(f"{k}: symmetric to {p['relative_asymmetry']:.1e} (relative), Cholesky "
                  f"{'ok' if p['cholesky_ok'] else 'FAILED'}, eigenvalues [{p['min_eig']:.3e}, "
                  f"{p['max_eig']:.3e}]")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(r, f, indent=2)
    ok = (r["completed"] and r["outputs_finite"] and r["P_cekf1"]["cholesky_ok"]
          and (r["P_cekf2"] is None or r["P_cekf2"]["cholesky_ok"]))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""`ftcekf reproduce` and `ftcekf report`: the paper's Table 5 and Figs 5-15.

reproduce: builds the FMUs if needed, flies the paper's scenarios through the
four FMUs, writes <out>/<scenario>/results.csv + summary.json, then the report.
report: re-draws <out>/figures/*.png and <out>/report.md from the CSV files
alone (no simulation); every number in the report is recomputed from the CSV.
"""
from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Callable

import numpy as np

from cosim.studies.plotting import pyplot, save as save_figure
from cosim.flight.results import WINDOWS, Table, read_csv, summarize, wrap, write_json

#: The paper's scenarios, in the order they are run and reported.
SCENARIOS = ("paper-s1", "paper-s2", "paper-s2-opt", "paper-s1-opt", "gyro-trust-s1", "gyro-trust-s2",
             "cekf2-rate-s2")

#: Table 5 of the paper [deg]: (roll, pitch, yaw, magnitude)
PAPER_TABLE5 = {
    ("paper-s1", "[0,30]"): (0.161, 0.387, 0.740, 0.8509),
    ("paper-s1", "]30,45]"): (18.803, 20.425, 30.833, 41.483),
    ("paper-s2", "]30,60]"): (0.173, 0.291, 1.167, 1.215),
    ("paper-s2-opt", "]30,60]"): (0.119, 0.241, 0.839, 0.881),
}
PAPER_DETECTION_TIME_S = 30.42
PAPER_POSITION_AT_DETECTION_M = (-1.68, 1.08, 30.43)
PAPER_FINAL_POSITION_M = (-0.59, -1.91, 59.9)
LABELS = {
    "paper-s1": "Scenario 1 (CEKF1 only), Q not optimized",
    "paper-s2": "Scenario 2 (FTCEKF), Q not optimized",
    "paper-s2-opt": "Scenario 2 (FTCEKF), Q optimized (paper's GWO values)",
    "paper-s1-opt": "Scenario 1 (CEKF1 only), Q optimized (not in the paper)",
    "gyro-trust-s1": "Scenario 1, gyro-trusting filter (gyro 0.03 rad/s, R2 = 9e-4; not in the paper)",
    "gyro-trust-s2": "Scenario 2, gyro-trusting filter (gyro 0.03 rad/s, R2 = 9e-4; not in the paper)",
    "cekf2-rate-s2": "Scenario 2 (FTCEKF), Q not optimized, CEKF2's rate noise Q2 / 100 from 3 s (not in the paper)",
}
FIGURES = {
    "fig05_roll_cekf1.png": "Fig. 5: roll, true vs estimated, CEKF1 only",
    "fig06_pitch_cekf1.png": "Fig. 6: pitch, true vs estimated, CEKF1 only",
    "fig07_yaw_cekf1.png": "Fig. 7: yaw, true vs estimated, CEKF1 only",
    "fig08_attitude_error_cekf1.png": "Fig. 8: attitude estimation errors, CEKF1 only",
    "fig09_detector_ftcekf.png": "Fig. 9: detector statistic with threshold (a), fault flag (b)",
    "fig10_roll_ftcekf.png": "Fig. 10: roll, true vs estimated, FTCEKF",
    "fig11_pitch_ftcekf.png": "Fig. 11: pitch, true vs estimated, FTCEKF",
    "fig12_yaw_ftcekf.png": "Fig. 12: yaw, true vs estimated, FTCEKF",
    "fig13_attitude_error_ftcekf.png": "Fig. 13: attitude estimation errors, FTCEKF",
    "fig14_rates_ftcekf.png": "Fig. 14: angular rates, true vs estimated, FTCEKF",
    "fig15_trajectory_ftcekf.png": "Fig. 15: 3-D trajectory with the detection point, FTCEKF",
    "fig16_divergence_gyro_trust.png": "Extra: Scenario 1 vs 2 with a gyro-trusting filter (CEKF1 diverges)",
}
REPORT_SECTIONS = ("## Table 5", "## Fault detection", "## Positions", "## Figures",
                   "## Parameters and seed", "## Differences from the paper")

# ------------------------------------------------- beyond the paper: every sensor's failure
#: Section title (its own folder, ``<out>/beyond``, and figure).
BEYOND_SECTION = "## Beyond the paper: the failure of each sensor"
BEYOND_DIR = "beyond"
BEYOND_FIGURE = "fig17_sensor_failures.png"
#: One total failure at BEYOND_FAULT_TIME_S per flight: (sensor, mode, what it is).  The
#: magnetometer is stuck (it holds its last reading: the case issue 13 measured crashing at
#: 33.2 s), every other sensor reads exactly zero (the paper's "total failure"); "gps" is
#: the whole receiver (position and velocity together).
BEYOND_FAILURES = (("mag", "stuck", "magnetometer stuck"), ("gyro", "zero", "gyroscope zero"),
                   ("gps_pos", "zero", "GPS position zero"), ("gps_vel", "zero", "GPS velocity zero"),
                   ("gps", "zero", "GPS receiver zero (position + velocity)"))
BEYOND_FAULT_TIME_S = 30.0
BEYOND_STOP_TIME_S = 60.0
#: The two estimators flown, as FTCEKF.fmu parameters on top of paper-s2 (not-optimized Q,
#: nis gyro detector): the paper's FTCEKF is the gyro-only scheme (the every-sensor layer
#: off: no magnetometer/GPS test, no exclusion, no recovery, no filter hand-over; the gyro
#: detector switches CEKF1 -> CEKF2 and latches); this estimator has every sensor monitored.
BEYOND_ESTIMATORS = (
    ("paper", "the paper's FTCEKF (gyro only)", {"fault_tolerance": "off"}),
    ("all", "this estimator (every sensor)", {"fault_tolerance": "on", "monitor_mag": True,
                                               "monitor_gyro": True, "monitor_gps_pos": True,
                                               "monitor_gps_vel": True}),
)


def beyond_scenarios(seed: int = 1, stop_time_s=None) -> list:
    """The ten flights of the beyond-the-paper section (5 failures x 2 estimators), named
    ``<estimator>-<sensor>`` (e.g. ``paper-gps_pos``), each a paper-s2 flight of 60 s
    (or ``stop_time_s`` if shorter) with one failure at 30 s."""
    from dataclasses import replace
    from cosim.flight.scenarios import BUILTIN, FaultConfig
    base = BUILTIN["paper-s2"]
    stop = BEYOND_STOP_TIME_S if stop_time_s is None else min(float(stop_time_s), BEYOND_STOP_TIME_S)
    out = []
    for sensor, mode, what in BEYOND_FAILURES:
        for key, est, params in BEYOND_ESTIMATORS:
            out.append(replace(
                base, name=f"{key}-{sensor}", seed=int(seed), stop_time_s=stop,
                description=f"paper-s2 with {what} at {BEYOND_FAULT_TIME_S:g} s; {est}",
                fault=FaultConfig(sensor=sensor, mode=mode, time_s=BEYOND_FAULT_TIME_S), extra_faults=(),
                parameters={**base.parameters, "FTCEKF": dict(params)}).validate())
    return out


def reproduce(out_dir: Path, seed: int = 1, fmu_dir: Path = Path("fmus"), stop_time_s=None,
              tuned=None, echo: Callable[[str], None] = print, scenarios=SCENARIOS,
              with_beyond: bool = True) -> int:
    """Run the paper's scenarios and write the report; returns the exit code."""
    from cosim.flight.runner import ensure_fmus, run_scenario
    from cosim.flight.scenarios import apply_tuned, load_scenario

    overrides = {"seed": int(seed)}
    if stop_time_s is not None:
        overrides["stop_time_s"] = float(stop_time_s)
    scns = [load_scenario(name, overrides) for name in scenarios]
    if tuned:
        scns = [apply_tuned(s, tuned) if s.q_preset == "optimized" else s for s in scns]
    built = ensure_fmus(fmu_dir, echo=echo)
    if not built:
        echo(f"FMUs up to date in {fmu_dir}/")
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    for s in scns:
        summary = run_scenario(s, out_dir / s.name, fmu_dir)
        state = "completed" if summary["completed"] else f"ended early: {summary['end_reason']}"
        echo(f"{s.name}: {state} ({summary['wall_time_s']:.1f} s wall)")
    beyond = beyond_scenarios(seed, stop_time_s) if with_beyond else []
    for s in beyond:
        summary = run_scenario(s, out_dir / BEYOND_DIR / s.name, fmu_dir, progress=False)
        state = "completed" if summary["completed"] else f"ended early at {summary.get('end_time_s')} s"
        echo(f"{BEYOND_DIR}/{s.name}: {state} ({summary['wall_time_s']:.1f} s wall)")
    meta = {"seed": seed, "stop_time_s": scns[0].stop_time_s, "scenarios": [s.name for s in scns],
            "beyond_scenarios": [s.name for s in beyond],
            "tuned": str(tuned) if tuned else None,
            "wall_time_s": time.perf_counter() - t0, "python": platform.python_version(),
            "machine": platform.machine()}
    write_json(out_dir / "reproduce.json", meta)
    try:
        path = write_report(out_dir, echo=echo)
    except ReportError as exc:            # report.md is written; a figure is missing: exit 1
        echo(f"report incomplete: {exc}")
        return 1
    echo(f"report: {path}")
    return 0


# ------------------------------------------------------------------ loading
def load_run(run_dir: Path):
    cols, data = read_csv(Path(run_dir) / "results.csv")
    summary = json.loads((Path(run_dir) / "summary.json").read_text())
    return Table(cols, data), summary


class NoResultsError(ValueError):
    """A folder holds neither a `ftcekf reproduce` result nor a `ftcekf run` flight (exit 2)."""


def _runs(out_dir: Path) -> dict:
    runs = {}
    for name in SCENARIOS:
        d = out_dir / name
        if (d / "results.csv").exists() and (d / "summary.json").exists():
            runs[name] = load_run(d)
    if not runs:
        raise NoResultsError(f"{out_dir}: no results to report: neither a `ftcekf run` folder "
                             f"(results.csv or results.partial.csv) nor a `ftcekf reproduce` folder "
                             f"({', '.join(f'{n}/results.csv' for n in SCENARIOS[:2])}, ...)")
    return runs


def load_flight(run_dir: Path):
    """The table and summary of one `ftcekf run` folder, whatever it holds: results.csv with
    its summary.json, results.csv alone, or the results.partial.csv of a run that was killed
    (its summary then made from the rows).  (None, None) if it holds no table."""
    from cosim.flight.results import PARTIAL_NAME, RESULTS_NAME, SUMMARY_NAME
    d = Path(run_dir)
    for name in (RESULTS_NAME, PARTIAL_NAME):
        if (d / name).is_file():
            cols, data = read_csv(d / name)
            tab = Table(cols, data)
            try:
                s = json.loads((d / SUMMARY_NAME).read_text()) if name == RESULTS_NAME else {}
            except (OSError, ValueError):
                s = {}
            if name == PARTIAL_NAME:
                s.setdefault("completed", False)
                s.setdefault("end_reason", f"{PARTIAL_NAME}: the run did not finish (no summary.json)")
            s.setdefault("scenario", d.name)
            s["results_file"] = name
            return tab, s
    return None, None


def write_flight_report(run_dir: Path, echo: Callable[[str], None] = lambda s: None) -> Path:
    """`ftcekf report DIR` on a `ftcekf run` folder: that flight's figures (the attitude, the
    errors, the rates, the trajectory and, when it has the gyro detector's columns, the
    detector) in DIR/figures and DIR/report.md with its numbers, recomputed from the table.
    ReportError (after writing report.md) if a figure could not be drawn."""
    d = Path(run_dir)
    tab, s = load_flight(d)
    if tab is None:
        raise NoResultsError(f"{d}: no results.csv or results.partial.csv to report")
    s = {**s, **summarize(tab, s.get("fault_time_s"))}
    plt = pyplot()
    fig_dir = d / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    made, failed = [], {}
    have = set(tab.columns)

    def draw(name, need, fn, *args):
        if not set(need) <= have:
            return
        try:
            fn(plt, *args, fig_dir / name)
            made.append(name)
        except Exception as exc:                    # recorded, reported, exit code 1
            plt.close("all")
            (fig_dir / name).unlink(missing_ok=True)
            failed[name] = f"{type(exc).__name__}: {exc}"

    title = s.get("scenario", d.name)
    for var in ("phi", "theta", "psi"):
        draw(f"{var}.png", (f"Quadrotor.{var}", f"FTCEKF.{var}_hat"), _angle_fig, tab, s, var, f"{var}, {title}")
    draw("attitude_error.png", ("FTCEKF.phi_hat", "FTCEKF.theta_hat", "FTCEKF.psi_hat"), _error_fig, tab, s,
         f"Attitude estimation errors, {title}")
    draw("detector.png", ("FTCEKF.detector_statistic",), _detector_fig, tab, s)
    draw("rates.png", ("FTCEKF.phi_dot_hat", "Quadrotor.phi_dot"), _rates_fig, tab, s)
    draw("trajectory.png", ("Quadrotor.x", "FTCEKF.x_hat"), _trajectory_fig, tab, s)
    L = [f"# Flight {title}", "",
         f"Re-drawn by `ftcekf report` from `{s['results_file']}` in this folder; every number below is "
         "recomputed from that table. Angles in degrees, positions in metres, times in seconds.", ""]
    state = "completed" if s.get("completed") else "ended early"
    if s.get("interrupted"):
        state = "interrupted (Ctrl-C)"
    L.append(f"- outcome: {state} at t = {_f(s.get('end_time_s'), 2)} s"
             + (f" ({s['end_reason']})" if not s.get("completed") and s.get("end_reason") else ""))
    L.append(f"- fault at: {_f(s.get('fault_time_s'), 2)} s; gyro detector declared at: "
             f"{_f(s.get('detection_time_s'), 2)} s")
    for what, key in (("declared", "faults_declared"), ("cleared", "faults_cleared")):
        ev = s.get(key) or []
        if ev:
            L.append(f"- sensors {what}: " + ", ".join(f"{e['sensor']} at {e['time_s']:.2f} s ({e['test']})"
                                                      for e in ev))
    L.append(f"- final position: {_vec(s.get('final_position_m'))} m, estimated "
             f"{_vec(s.get('final_estimated_position_m'))} m")
    L += ["", "## Attitude RMSE", "", "| window | roll | pitch | yaw | magnitude |", "|---|---|---|---|---|"]
    for w, v in (s.get("rmse_deg") or {}).items():
        star = "*" if v.get("partial_to_s") is not None else ""
        L.append(f"| {w} | " + " | ".join(_f(v.get(k)) + star for k in ("roll", "pitch", "yaw", "magnitude")) + " |")
    L += ["", "A value marked \\* is over the part flown: the flight ended inside the window.", "", "## Figures", ""]
    L += [f"- `figures/{n}`" for n in made] or ["(none could be drawn)"]
    if failed:
        L += ["", "Not drawn: " + "; ".join(f"{k}: {v}" for k, v in failed.items())]
    from cosim.fmi.archive import atomic_write_bytes
    path = d / "report.md"
    atomic_write_bytes(path, ("\n".join(L) + "\n").encode())
    for n in made:
        echo(f"wrote {fig_dir / n}")
    if failed:
        raise ReportError(f"{path} written, but {len(failed)} figure(s) could not be drawn: "
                          + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    return path


def _beyond_runs(out_dir: Path) -> dict:
    """{(estimator key, sensor): (table, summary)} of the beyond-the-paper flights found."""
    runs = {}
    for sensor, _, _ in BEYOND_FAILURES:
        for key, _, _ in BEYOND_ESTIMATORS:
            d = out_dir / BEYOND_DIR / f"{key}-{sensor}"
            if (d / "results.csv").exists() and (d / "summary.json").exists():
                runs[(key, sensor)] = load_run(d)
    return runs


def beyond_numbers(runs: dict) -> dict:
    """Per flight of the beyond section, recomputed from its table: the faults declared
    after the onset (sensor, delay [s], test), whether the flight completed and its end time
    [s], and the attitude RMSE over ]30,60] [deg] (over the part flown if it ended inside)."""
    out = {}
    for (key, sensor), (tab, s) in runs.items():
        n = summarize(tab, s.get("fault_time_s"))
        tf = s.get("fault_time_s")
        declared = [dict(e, delay_s=(e["time_s"] - tf) if tf is not None else None)
                    for e in n.get("faults_declared", [])]
        out[f"{key}-{sensor}"] = {
            "estimator": key, "failed_sensor": sensor, "fault_time_s": tf,
            "completed": s.get("completed"), "end_time_s": n["end_time_s"], "end_reason": s.get("end_reason"),
            "faults_declared": declared, "faults_cleared": n.get("faults_cleared", []),
            "gyro_detection_time_s": n["detection_time_s"],
            "rmse_deg": n["rmse_deg"].get("]30,60]"),
        }
    return out


def _beyond_figure(plt, runs: dict, path: Path) -> None:
    """Attitude error per axis vs time after each sensor's failure, both estimators
    (symmetric-log scale: linear within +-1 deg, so both a 0.3 deg and a 60 deg error read)."""
    sensors = [f for f in BEYOND_FAILURES if any((k, f[0]) in runs for k, _, _ in BEYOND_ESTIMATORS)]
    fig, axes = plt.subplots(len(sensors), 3, figsize=(11, 2.1 * len(sensors) + 0.8), sharex=True,
                             squeeze=False)
    # the paper's line wide beneath, this estimator's thin on top: where they coincide
    # (the gyro row: the same scheme) the red shows as a border around the blue
    styles = {"paper": dict(color="tab:red", lw=2.0, alpha=0.75), "all": dict(color="tab:blue", lw=0.8)}
    for row, (sensor, mode, what) in zip(axes, sensors):
        for key, est, _ in BEYOND_ESTIMATORS:
            if (key, sensor) not in runs:
                continue
            tab, s = runs[(key, sensor)]
            errs = {lab: np.degrees(wrap(tab[f"FTCEKF.{v}_hat"] - tab[f"Quadrotor.{v}"]))
                    for lab, v in (("roll", "phi"), ("pitch", "theta"), ("yaw", "psi"))}
            for ax, (lab, e) in zip(row, errs.items()):
                ax.plot(tab.t, e, label=est, **styles[key])
                if not s.get("completed", True) and len(tab.t):
                    ax.plot([tab.t[-1]], [np.clip(e[-1], -180, 180)], "x", color=styles[key]["color"], ms=8,
                            mew=2)
                    ax.text(tab.t[-1], 0.9, f" crash {tab.t[-1]:.1f} s", transform=ax.get_xaxis_transform(),
                            fontsize=7, color=styles[key]["color"], va="top")
        tf = next((runs[(k, sensor)][1].get("fault_time_s") for k, _, _ in BEYOND_ESTIMATORS
                   if (k, sensor) in runs), None)
        for ax, lab in zip(row, ("roll", "pitch", "yaw")):
            if tf is not None:
                ax.axvline(tf, color="k", ls="--", lw=1)
            ax.set_yscale("symlog", linthresh=1.0)
            ax.set_ylim(-200, 200)
            ax.set_xlim(25.0, BEYOND_STOP_TIME_S)
            ax.set_title(f"{what}: {lab}", fontsize=9)
        row[0].set_ylabel("error [deg]")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"Attitude estimation error (estimated - true, wrapped) after one total failure at "
                 f"{BEYOND_FAULT_TIME_S:g} s (dashed line); x = the vehicle left the Euler envelope (crash);\n"
                 "symmetric log scale, linear within +-1 deg", fontsize=10)
    axes[min(1, len(axes) - 1)][0].legend(loc="lower left", fontsize=8)   # the gyro row: room below -1 deg
    save_figure(fig, path)


def beyond_section(out_dir: Path, runs: dict, nums: dict) -> list[str]:
    """The report's beyond-the-paper section (markdown lines); [] without its flights."""
    if not runs:
        return []
    L = [BEYOND_SECTION, ""]
    first = next(iter(runs.values()))[1]
    L.append(f"The paper stops at the gyroscope. Here each sensor fails in turn on paper-s2 (Table 3 helix, "
             f"paper noise, Table 5 R and not-optimized Q, nis gyro detector, seed {first.get('seed')}, "
             f"{first.get('stop_time_s'):g} s, one total failure at {BEYOND_FAULT_TIME_S:g} s), flown "
             "through the four FMUs with two settings of FTCEKF.fmu:")
    L.append("")
    for key, est, params in BEYOND_ESTIMATORS:
        L.append(f"- **{est}**: " + ", ".join(f"`{k} = {str(v).lower() if isinstance(v, bool) else v}`"
                                              for k, v in params.items()))
    L.append("")
    L.append("The failures: " + "; ".join(f"{what} (`{sen}` `{mode}`)" for sen, mode, what in BEYOND_FAILURES)
             + ". *Declared* lists every fault declared from the onset on (sensor, delay after the onset, "
             "test); the paper's FTCEKF can only declare the gyro. RMSE over ]30,60] per axis; * = over the "
             "part flown (the flight ended at the time given).")
    L.append("")
    L.append("| failure | estimator | declared (delay, test) | crash / end [s] | roll | pitch | yaw |")
    L.append("|---|---|---|---|---|---|---|")
    for sensor, _, what in BEYOND_FAILURES:
        for key, est, _ in BEYOND_ESTIMATORS:
            n = nums.get(f"{key}-{sensor}")
            if n is None:
                continue
            tf = n["fault_time_s"]
            dec = [e for e in n["faults_declared"] if tf is None or e["time_s"] >= tf - 1e-9]
            decl = ", ".join(f"{e['sensor']} ({_f(e['delay_s'], 2)} s, {e['test']})" for e in dec) or "nothing"
            early = [e for e in n["faults_declared"] if tf is not None and e["time_s"] < tf - 1e-9]
            if early:
                decl += "; before the onset: " + ", ".join(f"{e['sensor']} at {e['time_s']:.2f} s" for e in early)
            end = (f"end {_f(n['end_time_s'], 2)}" if n["completed"] else f"**crash {_f(n['end_time_s'], 2)}**")
            r = n["rmse_deg"] or {}
            star = "*" if r.get("partial_to_s") is not None else ""
            L.append(f"| {what} | {est} | {decl} | {end} | " +
                     " | ".join(_f(r.get(k)) + (star if r.get(k) is not None else "") for k in ("roll", "pitch", "yaw"))
                     + " |")
    L.append("")
    if (out_dir / "figures" / BEYOND_FIGURE).exists():
        L.append(f"![{BEYOND_FIGURE}](figures/{BEYOND_FIGURE})")
        L.append("")
    return L


# ------------------------------------------------------------------ figures
class ReportError(RuntimeError):
    """The report could not be made whole (a figure failed): exit code 1, with the reason.
    report.md is still written and names what is missing."""


def _fault_line(ax, fault_t, det_t=None, what="gyro failure"):
    """The failure (black dashed) and the declaration (a wide translucent green band, so a
    declaration 0.04 s after the failure still shows beside it); the legend gives both
    times and the delay."""
    if fault_t is not None:
        ax.axvline(fault_t, color="k", ls="--", lw=1.0, zorder=3, label=f"{what} ({fault_t:g} s)")
    if det_t is not None and math.isfinite(det_t):
        delay = f", +{det_t - fault_t:.2f} s" if fault_t is not None else ""
        ax.axvline(det_t, color="tab:green", ls="-", lw=4, alpha=0.35, zorder=2,
                   label=f"fault declared ({det_t:.2f} s{delay})")


def _finite_lim(values, floor: float, cap: float, q: float = 99.5) -> float:
    """A symmetric axis limit covering the q-th percentile of |values| (finite ones), in [floor, cap]."""
    v = np.abs(np.asarray(values, dtype=float))
    v = v[np.isfinite(v)]
    if not len(v):
        return floor
    return float(max(floor, min(cap, 1.1 * float(np.percentile(v, q)))))


def _ended_note(summary) -> str:
    if summary.get("completed", True):
        return ""
    end = summary.get("end_time_s")
    return f"\n(flight ended at {end:.2f} s)" if isinstance(end, (int, float)) else "\n(flight ended early)"


def _angle_fig(plt, tab, summary, var, title, path):
    """(a) true, estimated and desired angle; (b) the estimation error est - true on its own scale."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True, gridspec_kw={"height_ratios": [1.3, 1]})
    t = tab.t
    a.plot(t, np.degrees(tab[f"Quadrotor.{var}"]), color="k", lw=1.2, label="true")
    a.plot(t, np.degrees(tab[f"FTCEKF.{var}_hat"]), color="tab:blue", lw=0.9, ls="-", alpha=0.85,
           label="estimated")
    if f"SMC.{var}_d" in tab:
        a.plot(t, np.degrees(tab[f"SMC.{var}_d"]), color="tab:orange", lw=0.7, alpha=0.6, label="desired")
    err = np.degrees(wrap(tab[f"FTCEKF.{var}_hat"] - tab[f"Quadrotor.{var}"]))
    b.plot(t, err, color="tab:purple", lw=0.8, label="estimation error (estimated - true)")
    for ax in (a, b):
        _fault_line(ax, summary.get("fault_time_s"), summary.get("detection_time_s"))
    a.set_ylabel(f"{var} [deg]")
    a.set_title("(a) " + title + _ended_note(summary), fontsize=10)
    a.legend(loc="best", ncol=3, fontsize=8, framealpha=0.9)
    lim = _finite_lim(err[t >= 3.0] if (t >= 3.0).any() else err, 0.5, 90.0)
    b.set_ylim(-lim, lim)
    b.set_ylabel("error [deg]")
    b.set_title(f"(b) estimation error, t >= 3 s scale (+-{lim:.1f} deg; the first seconds converge "
                "from X0)", fontsize=9)
    b.set_xlabel("time [s]")
    b.legend(loc="best", fontsize=8, framealpha=0.9)
    save_figure(fig, path)


def _error_fig(plt, tab, summary, title, path):
    # the zoom panel has its own time axis: it shows t >= 3 s only, as its title says
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.6), gridspec_kw={"height_ratios": [1, 1.4]})
    t = tab.t
    errs = {}
    for label, var, c in (("roll", "phi", "tab:blue"), ("pitch", "theta", "tab:orange"),
                          ("yaw", "psi", "tab:green")):
        errs[label] = (np.degrees(wrap(tab[f"FTCEKF.{var}_hat"] - tab[f"Quadrotor.{var}"])), c)
    late = t >= 3.0
    for ax, rows in ((a, np.ones_like(late)), (b, late)):
        for label, (e, c) in errs.items():
            ax.plot(t[rows], e[rows], lw=0.7, color=c, label=f"{label} error")
        _fault_line(ax, summary.get("fault_time_s"), summary.get("detection_time_s"))
        ax.set_ylabel("estimated - true [deg]")
        ax.set_xlabel("time [s]")
    a.set_title(title + ": full scale (convergence from the -60 deg yaw error of X0)" + _ended_note(summary),
                fontsize=10)
    lim = _finite_lim(np.concatenate([e[late] for e, _ in errs.values()]), 2.0, 90.0) if late.any() else 2.0
    b.set_ylim(-lim, lim)
    if late.any():
        b.set_xlim(3.0, max(float(t[late][-1]), 3.0 + 1e-6))
    b.set_title(f"zoom: t >= 3 s, +-{lim:.1f} deg")
    a.legend(loc="lower right", ncol=3, fontsize=8)
    save_figure(fig, path)


def _detector_fig(plt, tab, summary, path):
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    t = tab.t
    stat = tab["FTCEKF.detector_statistic"]
    paper_mode = (summary.get("scenario_config") or {}).get("detector_mode") == "paper"
    stat_name = ("NL of eq. (47), the paper's likelihood statistic" if paper_mode else
                 "window mean of the gyro NIS nu^T S^-1 nu (3 when healthy)")
    a.plot(t, stat, lw=0.8, color="tab:blue", label="detector statistic")
    for name, style, color in (("FTCEKF.detector_threshold_upper", (0, (6, 2)), "tab:orange"),
                               ("FTCEKF.detector_threshold_lower", (0, (1, 1.5)), "tab:orange"),
                               ("FTCEKF.detector_threshold", (0, (6, 2)), "tab:orange")):
        if name in tab:
            a.plot(t, tab[name], color=color, ls=style, lw=1.4, label=name.split(".")[1].replace("_", " "))
    positive = stat[np.isfinite(stat)]
    if len(positive) and np.all(positive > 0) and positive.max() / max(positive.min(), 1e-300) > 100:
        a.set_yscale("log")
    _fault_line(a, summary.get("fault_time_s"), summary.get("detection_time_s"))
    a.set_ylabel("window mean of NIS [1]" if not paper_mode else "NL, eq. (47) [1]")
    a.set_title(f"(a) gyro fault detector: {stat_name}, and threshold(s)", fontsize=9)
    a.legend(loc="upper right", fontsize=8)
    b.step(t, tab["FTCEKF.fault_flag"], where="post", color="tab:red", label="fault flag")
    b.step(t, tab["FTCEKF.active_mode"], where="post", color="tab:purple", ls="--", label="active mode (1|2)")
    _fault_line(b, summary.get("fault_time_s"), summary.get("detection_time_s"))
    b.set_ylim(-0.1, 2.2)
    b.set_xlabel("time [s]")
    b.set_ylabel("flag / mode [1]")
    b.set_title("(b) fault flag and active filter")
    b.legend(loc="center right", fontsize=8)
    tf = summary.get("fault_time_s")
    if tf is not None and len(t):
        lo, hi = max(0.0, tf - 10.0), min(float(t[-1]), tf + 10.0)
        if hi > lo:
            for ax in (a, b):
                ax.set_xlim(lo, hi)
    save_figure(fig, path)


def _rates_fig(plt, tab, summary, path):
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    t = tab.t
    for ax, var, lab in zip(axes, ("phi_dot", "theta_dot", "psi_dot"), ("(a)", "(b)", "(c)")):
        ax.plot(t, np.degrees(tab[f"Quadrotor.{var}"]), color="k", lw=1.0, label="true")
        ax.plot(t, np.degrees(tab[f"FTCEKF.{var}_hat"]), color="tab:blue", lw=0.8, alpha=0.85,
                label="estimated")
        _fault_line(ax, summary.get("fault_time_s"), summary.get("detection_time_s"))
        ax.set_ylabel(f"{var} [deg/s]")
        ax.set_title(f"{lab} {var.replace('_dot', '')} rate")
    axes[0].legend(loc="upper right", ncol=2, fontsize=8)
    axes[-1].set_xlabel("time [s]")
    save_figure(fig, path)


def _trajectory_fig(plt, tab, summary, path):
    """(a) top view x-y, (b) altitude vs time, (c) position errors vs time (estimation
    |p_hat - p| and tracking |p - p_ref|), with the failure and the declaration."""
    fig = plt.figure(figsize=(10, 7))
    gs = fig.add_gridspec(2, 2, width_ratios=[1, 1.6])
    top, alt, err = fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])
    t = tab.t
    has_ref = "SMC.x_d" in tab
    if has_ref:
        top.plot(tab["SMC.x_d"], tab["SMC.y_d"], color="tab:orange", lw=2.5, alpha=0.4,
                 label="reference (Table 3 helix)")
    top.plot(tab["Quadrotor.x"], tab["Quadrotor.y"], color="k", lw=0.6, label="true")
    top.plot(tab["FTCEKF.x_hat"], tab["FTCEKF.y_hat"], color="tab:blue", lw=0.5, alpha=0.8, ls="--",
             label="estimated")
    p = summary.get("estimated_position_at_detection_m")
    if p and summary.get("detection_time_s") is not None:
        top.scatter([p[0]], [p[1]], color="tab:green", s=50, zorder=5,
                    label=f"estimate at detection ({summary['detection_time_s']:.2f} s)")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("(a) top view")
    top.legend(loc="upper center", fontsize=7, bbox_to_anchor=(0.5, -0.1))
    alt.plot(t, tab["Quadrotor.z"], color="k", lw=1.0, label="true z")
    alt.plot(t, tab["FTCEKF.z_hat"], color="tab:blue", lw=0.8, ls="--", label="estimated z")
    if has_ref:
        alt.plot(t, tab["SMC.z_d"], color="tab:orange", lw=2.5, alpha=0.4, label="reference z")
    alt.set_ylabel("altitude z [m]")
    alt.set_title("(b) altitude")
    alt.legend(loc="upper left", fontsize=8)
    est_err = np.sqrt(sum((tab[f"FTCEKF.{a}_hat"] - tab[f"Quadrotor.{a}"]) ** 2 for a in ("x", "y", "z")))
    err.plot(t, est_err, color="tab:blue", lw=0.8, label="estimation |p_hat - p|")
    if has_ref:
        trk = np.sqrt(sum((tab[f"Quadrotor.{a}"] - tab[f"SMC.{a}_d"]) ** 2 for a in ("x", "y", "z")))
        err.plot(t, trk, color="tab:orange", lw=0.8, label="tracking |p - p_ref|")
    pos = np.concatenate([est_err, trk]) if has_ref else est_err
    pos = pos[np.isfinite(pos) & (pos > 0)]
    if len(pos) and pos.max() / max(pos.min(), 1e-12) > 100:
        err.set_yscale("log")
    for ax in (alt, err):
        _fault_line(ax, summary.get("fault_time_s"), summary.get("detection_time_s"))
    err.set_ylabel("position error [m]")
    err.set_xlabel("time [s]")
    err.set_title("(c) position errors along the path")
    err.legend(loc="upper left", fontsize=8)
    fig.suptitle("Trajectory, FTCEKF (Scenario 2)" + _ended_note(summary).replace("\n", " "), fontsize=11)
    save_figure(fig, path)


def _divergence_fig(plt, runs, path):
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for name, color, lab in (("gyro-trust-s1", "tab:red", "Scenario 1 (CEKF1 only)"),
                             ("gyro-trust-s2", "tab:blue", "Scenario 2 (FTCEKF)")):
        tab, s = runs[name]
        for ax, var, title in zip(axes, ("phi", "theta", "psi"), ("roll", "pitch", "yaw")):
            e = np.degrees(wrap(tab[f"FTCEKF.{var}_hat"] - tab[f"Quadrotor.{var}"]))
            end = "" if s.get("completed") else f", crashed at {s.get('end_time_s'):.2f} s"
            ax.plot(tab.t, e, color=color, lw=0.8, label=lab + end)
            ax.set_ylabel(f"{title} error [deg]")
    for ax in axes:
        ax.axvline(runs["gyro-trust-s1"][1].get("fault_time_s") or 30.0, color="k", ls="--", lw=1,
                   label="gyro failure")
        ax.set_ylim(-30, 30)
    t_end = max(float(runs[n][0].t[-1]) for n in ("gyro-trust-s1", "gyro-trust-s2"))
    axes[0].set_xlim(20.0, max(21.0, min(t_end, 60.0)))
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("Attitude estimation error with a gyro-trusting filter (gyro 0.03 rad/s, R2 = 9e-4)")
    axes[-1].set_xlabel("time [s]")
    save_figure(fig, path)


def draw_figures(out_dir: Path, runs: dict, beyond: dict | None = None) -> tuple[list[Path], dict]:
    """Draw every figure the runs allow; returns (the figures made, {figure: why it failed}).
    A figure that fails does not stop the others."""
    plt = pyplot()
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    made, failed = [], {}

    def draw(name, fn, *args):
        try:
            fn(plt, *args, fig_dir / name)
            made.append(fig_dir / name)
        except Exception as exc:               # recorded, reported, exit code 1
            plt.close("all")
            (fig_dir / name).unlink(missing_ok=True)
            failed[name] = f"{type(exc).__name__}: {exc}"

    if "paper-s1" in runs:
        tab, s = runs["paper-s1"]
        for var, name, title in (("phi", "fig05_roll_cekf1.png", "Roll, CEKF1 only (Scenario 1)"),
                                 ("theta", "fig06_pitch_cekf1.png", "Pitch, CEKF1 only (Scenario 1)"),
                                 ("psi", "fig07_yaw_cekf1.png", "Yaw, CEKF1 only (Scenario 1)")):
            draw(name, _angle_fig, tab, s, var, title)
        draw("fig08_attitude_error_cekf1.png", _error_fig, tab, s, "Attitude estimation errors, CEKF1 only")
    key = "paper-s2-opt" if "paper-s2-opt" in runs else "paper-s2"
    if key in runs:
        tab, s = runs[key]
        draw("fig09_detector_ftcekf.png", _detector_fig, tab, s)
        for var, name, title in (("phi", "fig10_roll_ftcekf.png", "Roll, FTCEKF (Scenario 2)"),
                                 ("theta", "fig11_pitch_ftcekf.png", "Pitch, FTCEKF (Scenario 2)"),
                                 ("psi", "fig12_yaw_ftcekf.png", "Yaw, FTCEKF (Scenario 2)")):
            draw(name, _angle_fig, tab, s, var, title)
        draw("fig13_attitude_error_ftcekf.png", _error_fig, tab, s, "Attitude estimation errors, FTCEKF")
        draw("fig14_rates_ftcekf.png", _rates_fig, tab, s)
        draw("fig15_trajectory_ftcekf.png", _trajectory_fig, tab, s)
    if "gyro-trust-s1" in runs and "gyro-trust-s2" in runs:
        draw("fig16_divergence_gyro_trust.png", _divergence_fig, runs)
    if beyond:
        draw(BEYOND_FIGURE, _beyond_figure, beyond)
    return made, failed


# ------------------------------------------------------------------ report
def _f(v, nd=3):
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _vec(v, nd=2):
    return "n/a" if v is None else "(" + ", ".join(f"{x:.{nd}f}" for x in v) + ")"


def report_numbers(runs: dict) -> dict:
    """Every number the report prints, recomputed from the results tables."""
    nums = {}
    for name, (tab, s) in runs.items():
        nums[name] = summarize(tab, s.get("fault_time_s"))
        nums[name]["completed"] = s.get("completed")
        nums[name]["end_reason"] = s.get("end_reason")
    return nums


def flown_settings(summary: dict) -> dict:
    """The Q, R and detector settings a run's FTCEKF.fmu actually had: the FMU's defaults
    (estimator_fmu.config, the start values of its parameters) under the scenario's
    q_preset / detector_mode and its [parameters.FTCEKF] overrides (a tuned file's too),
    as stored in summary.json's scenario_config."""
    from estimator_fmu.config import Q_PRESETS, DetectorConfig, FilterTuning
    cfg = summary.get("scenario_config") or {}
    par = dict((cfg.get("parameters") or {}).get("FTCEKF") or {})
    tun, det = FilterTuning(), DetectorConfig()
    preset = par.get("q_preset", cfg.get("q_preset", "not_optimized"))
    if preset == "custom":
        q = tuple(float(par.get(k, getattr(tun, k))) for k in ("Q1", "Q2", "Q3", "Q4"))
    else:
        q = tuple(Q_PRESETS.get(preset, (math.nan,) * 4))
    mode = par.get("detector_mode", cfg.get("detector_mode", det.mode))
    dset = {k: par.get(k, getattr(det, k)) for k in
            (("window", "pfa_upper", "pfa_lower", "persistence", "stuck_count", "arming_delay_s")
             if mode == "nis" else ("rho", "mu", "paper_w_source", "persistence", "arming_delay_s"))}
    ft = par.get("fault_tolerance", "auto")
    layer = {"auto": mode == "nis", "on": True, "off": False}.get(ft, None)
    monitored = [sn for sn in ("mag", "gyro", "gps_pos", "gps_vel") if par.get(f"monitor_{sn}", True)]
    return {"q_preset": preset, "Q": q, "R": tuple(float(par.get(k, getattr(tun, k))) for k in ("R1", "R2", "R3", "R4")),
            "detector_mode": mode, "detector": dset, "estimator_mode": par.get("mode", cfg.get("estimator_mode")),
            "fault_tolerance": ft, "every_sensor_layer": layer,
            "monitored": monitored if layer else ["gyro"]}


#: How LABELS name each Q preset (longest first).
_Q_WORDS = (("optimized", "Q optimized (paper's GWO values)"), ("optimized", "Q optimized"),
            ("not_optimized", "Q not optimized"))


def run_label(name: str, summary: dict, meta: dict | None = None) -> str:
    """The report's label of a run, by what was flown: LABELS[name] when the run's Q is the
    one its name says, else the name's label with the Q actually flown (e.g. a tuned file's)."""
    label = LABELS.get(name, name)
    q = flown_settings(summary)["q_preset"]
    for preset, words in _Q_WORDS:
        if words in label:
            if q != preset:
                tuned = (meta or {}).get("tuned")
                what = (f"Q tuned ({Path(tuned).name})" if tuned and q == "custom" else
                        "Q custom" if q == "custom" else dict((p, w) for p, w in reversed(_Q_WORDS)).get(q, f"Q {q}"))
                label = label.replace(words, what)
            break
    return label


def _json_safe(obj):
    """obj with every non-finite float as None (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _settings_table(runs: dict, meta: dict) -> list[str]:
    L = ["Q, R and detector settings as flown (FTCEKF.fmu defaults under each scenario's settings and "
         "parameter overrides" + (f", the tuned file {meta['tuned']} included" if meta.get("tuned") else "")
         + "; Q1..Q4 per step in rad^2, (rad/s)^2, m^2, (m/s)^2; R1..R4 in uT^2, (rad/s)^2, m^2, (m/s)^2):", "",
         "| Run | estimator preset | Q preset | Q1, Q2, Q3, Q4 | R1, R2, R3, R4 | detector | monitored sensors |",
         "|---|---|---|---|---|---|---|"]
    for name, (_, s) in runs.items():
        f = flown_settings(s)
        det = f"{f['detector_mode']}: " + ", ".join(f"{k} {v:g}" if isinstance(v, (int, float)) and
                                                    not isinstance(v, bool) else f"{k} {v}"
                                                    for k, v in f["detector"].items())
        over = s.get("estimator_preset_overrides") or {}
        preset = s.get("estimator_preset", "paper") + (" + " + ", ".join(over) if over else "")
        L.append(f"| {name} | {preset} | {f['q_preset']} | {', '.join(f'{v:.3g}' for v in f['Q'])} | "
                 f"{', '.join(f'{v:g}' for v in f['R'])} | {det} | {', '.join(f['monitored'])} |")
    return L


def write_report(out_dir: Path, echo: Callable[[str], None] = lambda s: None) -> Path:
    """Draw the figures and write report.md and report_numbers.json from the results in
    out_dir, whatever the runs' outcome (crashed, undetected, NaN).  Raises
    :class:`ReportError` (after writing report.md) if a figure could not be drawn,
    :class:`NoResultsError` if out_dir holds none of the runs.  A `ftcekf run` folder (its
    results.csv or results.partial.csv at the top) gets :func:`write_flight_report`."""
    out_dir = Path(out_dir)
    from cosim.flight.results import PARTIAL_NAME, RESULTS_NAME
    if not any((out_dir / n / "results.csv").exists() for n in SCENARIOS) and \
            any((out_dir / n).is_file() for n in (RESULTS_NAME, PARTIAL_NAME)):
        return write_flight_report(out_dir, echo)           # a `ftcekf run` folder
    # the figures, like the numbers, from the tables: each summary's metrics recomputed
    runs = {k: (tab, {**s, **summarize(tab, s.get("fault_time_s"))}) for k, (tab, s) in _runs(out_dir).items()}
    beyond = _beyond_runs(out_dir)
    _, failed = draw_figures(out_dir, runs, beyond)
    nums = report_numbers(runs)
    bnums = beyond_numbers(beyond)
    meta_path = out_dir / "reproduce.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    labels = {name: run_label(name, s, meta) for name, (_, s) in runs.items()}
    first = next(iter(runs.values()))[1]
    cfg = first.get("scenario_config", {})
    L = ["# FTCEKF: the paper's results, reproduced", ""]
    L.append("Generated by `ftcekf reproduce` (re-drawn by `ftcekf report`) from the results.csv files "
             "in this folder; every number below is recomputed from those files. Angles in degrees, "
             "positions in metres, times in seconds.")
    L.append("")
    L.append("## Table 5")
    L.append("")
    L.append("RMSE of the attitude estimate (estimated - true, angle differences wrapped) per window; "
             "magnitude = sqrt(roll^2 + pitch^2 + yaw^2). *Paper* = Table 5 of Nasri et al.")
    L.append("")
    L.append("| Scenario | Window | roll (ours / paper) | pitch (ours / paper) | yaw (ours / paper) | magnitude (ours / paper) |")
    L.append("|---|---|---|---|---|---|")
    for name in SCENARIOS:
        if name not in nums:
            continue
        for w, *_ in WINDOWS:
            r = nums[name]["rmse_deg"].get(w)
            paper = PAPER_TABLE5.get((name, w))
            if r is None:
                continue
            cells = []
            star = "*" if r.get("partial_to_s") is not None else ""
            for i, k in enumerate(("roll", "pitch", "yaw", "magnitude")):
                ours = _f(r[k]) + star
                cells.append(f"{ours} / {paper[i]:.3f}" if paper else f"{ours} / -")
            L.append(f"| {labels[name]} | {w} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("[3,30] (not in the paper) leaves out the first 3 s, in which the filter converges from "
             "X0's -60 deg yaw error. A window marked n/a was not reached: the flight ended before its "
             "end; * marks a window the flight ended inside (RMSE over the part flown, up to the end time "
             "below).")
    L.append("")
    L.append("## Fault detection")
    L.append("")
    L.append(f"Paper: fault declared at t = {PAPER_DETECTION_TIME_S} s, 0.42 s after the failure at 30 s.")
    L.append("")
    L.append("| Scenario | detector | fault at [s] | declared at [s] | delay [s] | false alarm before the fault | active filter at end |")
    L.append("|---|---|---|---|---|---|---|")
    for name in SCENARIOS:
        if name not in nums:
            continue
        n = nums[name]
        det = runs[name][1].get("scenario_config", {}).get("detector_mode", "?")
        L.append(f"| {labels[name]} | {det} | {_f(runs[name][1].get('fault_time_s'), 2)} | "
                 f"{_f(n['detection_time_s'], 2)} | {_f(n['detection_delay_s'], 2)} | "
                 f"{'yes' if n['false_alarm'] else 'no'} | {n.get('active_mode_end', 'n/a')} |")
    L.append("")
    L.append("In Scenario 1 the detector still runs and raises its flag, but CEKF1 is never replaced "
             "(that is the scenario's definition).")
    L.append("")
    L.append("## Positions")
    L.append("")
    L.append(f"Paper (Scenario 2): estimated position at detection {_vec(PAPER_POSITION_AT_DETECTION_M)}, "
             f"final estimated position {_vec(PAPER_FINAL_POSITION_M)}.")
    L.append("")
    L.append("| Scenario | completed | end time | end reason | true position at detection | estimated position at detection | final true position | RMS position error from 10 s |")
    L.append("|---|---|---|---|---|---|---|---|")
    for name in SCENARIOS:
        if name not in nums:
            continue
        n = nums[name]
        L.append(f"| {labels[name]} | {'yes' if n['completed'] else 'no'} | {_f(n['end_time_s'], 2)} | "
                 f"{(n['end_reason'] or '').replace('|', '/')[:160]} | {_vec(n['position_at_detection_m'])} | "
                 f"{_vec(n['estimated_position_at_detection_m'])} | {_vec(n['final_position_m'])} | "
                 f"{_f(n.get('position_rms_error_m_from_10s'), 3)} |")
    L.append("")
    L.append("## Figures")
    L.append("")
    for fname, cap in FIGURES.items():
        if fname in failed:
            L.append(f"- {cap} ({fname}): **could not be drawn** ({failed[fname]})")
        elif (out_dir / "figures" / fname).exists():
            L.append(f"- {cap}: ![{fname}](figures/{fname})")
    if BEYOND_FIGURE in failed:
        L.append(f"- {BEYOND_FIGURE}: **could not be drawn** ({failed[BEYOND_FIGURE]})")
    L.append("")
    L.extend(beyond_section(out_dir, beyond, bnums))
    L.append("## Parameters and seed")
    L.append("")
    L.append(f"- seed: {first.get('seed')} (sensor noise Generator of the Sensors FMU); "
             f"noise profile: {first.get('noise_profile')}; gyro model: {cfg.get('gyro_model')}")
    L.append(f"- flight: Table 3 helix, {first.get('stop_time_s')} s, communication step "
             f"{first.get('step_size_s')} s, Gauss-Seidel plant -> sensors -> estimator -> controller")
    f = cfg.get("fault", {})
    L.append(f"- fault: {f.get('sensor')} {f.get('mode')} on axes {f.get('axes')} from t = {f.get('time_s')} s")
    L.append("- filter: X0 yaw = -pi/3, P0 = 0.1 I; Table 5's R is R1 = 0.3 uT^2, R2 = 0.05 (rad/s)^2, "
             "R3 = 0.1 m^2, R4 = 0.1 (m/s)^2, its Q not optimized 7.61e-11, 6.72e-7, 2.44e-8, 2.70e-10 and "
             "optimized 9.39e-7, 1.00e-7, 2.78e-6, 8.36e-5")
    L.append("")
    L.extend(_settings_table(runs, meta))
    L.append("")
    L.append("- controller: Table 2 gains, sat() boundary layer, Table 4 plant")
    if meta:
        L.append(f"- reproduce wall time: {meta.get('wall_time_s', 0):.1f} s for {len(meta.get('scenarios', []))} "
                 f"flights (Python {meta.get('python')}, {meta.get('machine')})")
    L.append("")
    L.append("## Differences from the paper")
    L.append("")
    L.extend(differences(nums, runs, labels))
    L.append("")
    text = "\n".join(L) + "\n"
    from cosim.fmi.archive import atomic_write_bytes
    path = out_dir / "report.md"
    atomic_write_bytes(path, text.encode())
    write_json(out_dir / "report_numbers.json", _json_safe({**nums, **({"beyond": bnums} if bnums else {})}))
    if failed:
        raise ReportError(f"{path} written, but {len(failed)} figure(s) could not be drawn: "
                          + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    return path


def differences(nums: dict, runs: dict, labels: dict | None = None) -> list[str]:
    """One honest paragraph per difference, written from the numbers."""
    P = []
    s1 = nums.get("paper-s1")
    if s1:
        r = s1["rmse_deg"].get("[0,30]")
        if r and r["roll"] is not None:
            P.append(
                f"**Nominal accuracy (Scenario 1, [0,30] s).** We obtain roll/pitch/yaw RMSE "
                f"{r['roll']:.3f}/{r['pitch']:.3f}/{r['yaw']:.3f} deg against the paper's 0.161/0.387/0.740. "
                "The window includes the first seconds of convergence from the -60 deg yaw error of X0, "
                "which dominate the yaw figure; the [3,30] window gives "
                f"{_f(s1['rmse_deg'].get('[3,30]', {}).get('yaw'))} deg in yaw. Our truth model and the "
                "filter's process model are the same equations with the same parameters and the controller's "
                "exact inputs, which makes model-based prediction better than on a real vehicle; the paper "
                "does the same, so the comparison is like for like, but neither number predicts flight "
                "performance with model mismatch and wind.")
            P.append("")
        r = s1["rmse_deg"].get("]30,45]")
        if not s1["completed"]:
            P.append(
                f"**Scenario 1 after the failure.** CEKF1 keeps fusing the dead gyro (exact zeros) with "
                f"R2 = 0.05 (rad/s)^2, so its rate estimate is pulled to zero and its attitude drifts; the "
                f"controller flies on that estimate and the vehicle leaves the Euler-angle envelope at "
                f"t = {_f(s1['end_time_s'], 2)} s ({(s1['end_reason'] or '')[:120]}). The paper reports RMSE over ]30,45] "
                "of 18.8/20.4/30.8 deg, which implies its simulation kept flying a diverged vehicle; ours "
                "stops at the singularity of the Euler angles (a flight that leaves |phi|, |theta| < pi/2 "
                "cannot be represented by eqs (1)-(4)) and therefore reports n/a for windows it did not reach.")
        elif r and r["roll"] is not None:
            P.append(
                f"**Scenario 1 after the failure: no divergence with the paper's R2.** RMSE over ]30,45] is "
                f"{r['roll']:.2f}/{r['pitch']:.2f}/{r['yaw']:.2f} deg against the paper's 18.8/20.4/30.8, and the "
                "flight completes. The dead gyro (exact zeros) does pull CEKF1's rates towards zero and the "
                "error roughly doubles, but with R2 = 0.05 (rad/s)^2 (12.8 deg/s, the paper's value, which the "
                "paper noise profile also uses as the true gyro noise) and a process model equal to the plant "
                "driven by the known inputs U, the gyro carries too little weight to take the estimate away: "
                "the magnetometer, the GPS and the model hold it. We did not find a reading of the paper under "
                "which its printed R2 makes CEKF1 diverge.")
        P.append("")
        g1, g2 = nums.get("gyro-trust-s1"), nums.get("gyro-trust-s2")
        if g1 and g2:
            r1 = g1["rmse_deg"].get("]30,45]") or {}
            r2 = g2["rmse_deg"].get("]30,60]") or {}
            pre = g1["rmse_deg"].get("[3,30]") or {}
            crash = (f"the vehicle leaves the Euler-angle envelope at t = {_f(g1['end_time_s'], 2)} s "
                     f"({(g1['end_reason'] or '').split(': ')[-1][:90]})") if not g1["completed"] else \
                "the flight completes"
            P.append(
                "**Scenario 1 divergence with a filter that trusts its gyro.** With a gyro of 0.03 rad/s "
                "(1.7 deg/s) noise and R2 matched to it (9e-4 (rad/s)^2), everything else as in the paper, "
                f"CEKF1 is more accurate before the failure ([3,30]: {_f(pre.get('roll'))}/{_f(pre.get('pitch'))}/"
                f"{_f(pre.get('yaw'))} deg) and diverges after it, as the paper describes: "
                f"{crash}; RMSE over ]30,45] (over the part flown) {_f(r1.get('roll'), 1)}/"
                f"{_f(r1.get('pitch'), 1)}/{_f(r1.get('yaw'), 1)} deg. FTCEKF declares the fault at "
                f"{_f(g2.get('detection_time_s'), 2)} s and keeps flying: ]30,60] RMSE {_f(r2.get('roll'))}/"
                f"{_f(r2.get('pitch'))}/{_f(r2.get('yaw'))} deg (extra figure fig16).")
            P.append("")
    for key, paper in (("paper-s2", (0.173, 0.291, 1.167)), ("paper-s2-opt", (0.119, 0.241, 0.839))):
        s2 = nums.get(key)
        if not s2:
            continue
        r = s2["rmse_deg"].get("]30,60]")
        if r and r["roll"] is not None:
            lower = [k for k, p in zip(("roll", "pitch", "yaw"), paper) if r[k] <= p]
            higher = [k for k, p in zip(("roll", "pitch", "yaw"), paper) if r[k] > p]
            P.append(
                f"**{(labels or LABELS)[key]}, ]30,60] s.** RMSE {r['roll']:.3f}/{r['pitch']:.3f}/{r['yaw']:.3f} deg against "
                f"the paper's {paper[0]}/{paper[1]}/{paper[2]}: "
                + (f"ours is at or below the paper's on every axis (magnitude {r['magnitude']:.3f} deg). "
                   if not higher else
                   f"ours is lower on {', '.join(lower) or 'no axis'} and higher on {', '.join(higher)} "
                   f"(magnitude {r['magnitude']:.3f} deg). ")
                + "CEKF2 is run in parallel from t = 0 and so is converged at the hand-over; the switch "
                "happens "
                + (f"{s2['detection_delay_s']:.2f} s after the failure" if s2.get("detection_delay_s") is not None
                   else "never (no detection)")
                + f", compared with the paper's 0.42 s, so CEKF1's corrupted estimate is used for a shorter time.")
            P.append("")
    base, ours = nums.get("paper-s2"), nums.get("cekf2-rate-s2")
    if base and ours:
        rb, ro = base["rmse_deg"].get("]30,60]") or {}, ours["rmse_deg"].get("]30,60]") or {}
        if rb.get("yaw") is not None and ro.get("yaw") is not None:
            P.append(
                f"**Beyond the paper: CEKF2's own rate noise, ]30,60] s.** CEKF2 has no gyro, so its rates are "
                "the model's; Table 5's Q2 (6.72e-7 (rad/s)^2 per step) lets them random-walk into the rotation "
                "about the Earth's field, which the magnetometer cannot see and the GPS sees only slowly. With "
                "CEKF2's own Q2_cekf2 = Q2 / 100 from 3 s on (FTCEKF.fmu parameter; CEKF1 keeps Table 5's Q) "
                f"the RMSE after the failure is {_f(ro.get('roll'))}/{_f(ro.get('pitch'))}/{_f(ro.get('yaw'))} deg "
                f"against {_f(rb.get('roll'))}/{_f(rb.get('pitch'))}/{_f(rb.get('yaw'))} with Table 5's Q "
                "(and the paper's " + "/".join(f"{v:.3f}" for v in PAPER_TABLE5[("paper-s2", "]30,60]")][:3])
                + "); before it nothing changes, CEKF1 being the output.")
            P.append("")
    P.append(
        "**Detector.** The default detector is a two-sided chi-square test of the gyro innovation "
        "(normalized innovation squared, before the update) over a sliding window plus a stuck-output "
        "check, not the paper's likelihood (eqs 45-48). With the paper's gyro noise (R2 = 0.05 (rad/s)^2, "
        "12.8 deg/s RMS) a dead gyro cannot raise the innovation: the true rates on the helix (about "
        "0.17 rad/s) are smaller than the noise, so the dead gyro shows up as a *collapse* of the "
        "innovation variance and as exactly repeated readings; the paper's printed test, as the NOTES "
        "explain, is a 'gyro reads near zero' test that would also fire in hover. The paper-mode detector "
        "is implemented as printed (detector_mode = \"paper\") for comparison.")
    P.append("")
    P.extend(_final_position_paragraph(nums))
    return P


def _final_position_paragraph(nums: dict) -> list[str]:
    """The paper's final position against ours, for the flight length actually flown (a
    shorter --stop-time is not argued about as if it were the paper's 200 s)."""
    key = next((k for k in ("paper-s2", "paper-s2-opt", "paper-s1", "paper-s1-opt")
                if nums.get(k) and nums[k].get("end_time_s") is not None), None)
    if key is None:
        return []
    n = nums[key]
    t_end = float(n["end_time_s"])
    ref = (2.0 * math.sin(0.3 * math.pi * t_end), 2.0 * math.cos(0.3 * math.pi * t_end), t_end)
    ours = _vec(n.get("final_position_m"))
    if abs(t_end - 200.0) < 1e-6:
        return [
            "**Final position.** The paper quotes a final position of about (-0.6, -1.9, 60) m, but the "
            "Table 3 reference z = t reaches 200 m at t = 200 s, and x, y = 2 sin, 2 cos (0.3 pi t) return to "
            f"(0, 2) m at every multiple of 20/3 s. Our final position, {ours} m ({LABELS.get(key, key)}), is "
            f"the Table 3 reference at 200 s, {_vec(ref)} m, to the tracking error; the paper's figures are "
            "consistent with a shorter flight or a different reference."]
    return [
        f"**Final position.** These flights end at t = {t_end:g} s (the paper's last {200.0:g} s flight "
        f"was not flown to its end), where the Table 3 reference is {_vec(ref)} m and ours is {ours} m "
        f"({LABELS.get(key, key)}); the paper's final position, quoted for its 200 s flight, is not "
        "comparable with a flight of this length."]

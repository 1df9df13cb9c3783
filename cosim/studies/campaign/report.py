"""Campaign report: report.md, summary.json and PNG figures from the per-run files.

Figures (matplotlib, Agg): delay_hist.png (detection delay distribution per
grid cell), rmse.png (attitude RMSE per window for CEKF1, CEKF2 and FTCEKF),
roc.png (threshold sweeps of each detector mode), stat_pre.png (the detector
statistic's pre-fault extremes against the default thresholds).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cosim.fmi.archive import atomic_write_bytes
from cosim.studies.campaign import stats as S
from cosim.studies.campaign.metrics import ESTIMATORS, NIS_PFA_GRID, PAPER_MU_GRID, WINDOWS
from cosim.studies.campaign.store import RunStore, _jsonable, load_columns, rebuild_table
from cosim.studies.plotting import DPI, pyplot, save as save_figure

class ReportError(RuntimeError):
    """The report could not be computed from runs that are on disk (an internal failure: exit
    code 1, never the bad-input code 2); the message names the stage and the cause."""


EST_LABEL = {"ftcekf": "FTCEKF", "cekf1": "CEKF1", "cekf2": "CEKF2"}
AXES_DEG = ("roll", "pitch", "yaw")
#: The soft faults issue 13 names (sensor, mode): never blamed on another sensor, flight completes.
SOFT_FAULTS = {("mag", "bias"), ("gps_pos", "bias"), ("gyro", "bias"), ("gps_vel", "noise")}


def _f(v, fmt="{:.3f}", none="-") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return none
    return fmt.format(v)


def _fig_delays(cols, summary, path: Path) -> bool:
    cells = [(c["label"], idx) for (lab, idx), c in zip(S.groups(cols), summary["cells"])
             if c["detection"]["detected"] > 0]
    if not cells:
        return False
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    allv = np.concatenate([cols["detection_delay_s"][idx] for _, idx in cells])
    allv = allv[np.isfinite(allv)]
    hi = float(np.percentile(allv, 99.5)) if allv.size else 1.0
    bins = np.linspace(0.0, max(hi, 0.02) * 1.05, 40)
    for label, idx in cells:
        v = cols["detection_delay_s"][idx]
        v = v[np.isfinite(v)]
        ax.hist(np.clip(v, 0, bins[-1]), bins=bins, histtype="step", linewidth=1.5,
                label=f"{label} (n={v.size}, median {np.median(v):.3f} s)")
    ax.set_xlabel("detection delay after the fault onset [s]")
    ax.set_ylabel("runs")
    ax.set_title("Detection delay distribution")
    ax.legend(fontsize=7)
    save_figure(fig, path)
    return True


def _fig_rmse(summary, path: Path) -> bool:
    cells = summary["cells"]
    if not cells:
        return False
    plt = pyplot()
    n = len(cells)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.4 * nrow), squeeze=False)
    wins = list(WINDOWS)
    x = np.arange(len(wins))
    colors = ("tab:blue", "tab:orange", "tab:green")
    for k, c in enumerate(cells):
        ax = axes[k // ncol][k % ncol]
        for j, e in enumerate(ESTIMATORS):
            means = [c["rmse"][e][w]["mag"]["mean"] for w in wins]
            p95 = [c["rmse"][e][w]["mag"]["p95"] for w in wins]
            m = np.array([np.nan if v is None else v for v in means])
            q = np.array([np.nan if v is None else v for v in p95])
            # points, not bars: a bar's length means nothing on the log axis the spread needs
            xs = x + (j - 1) * 0.22
            ax.vlines(xs, m, q, color=colors[j % 3], lw=1.0, alpha=0.6)
            ax.plot(xs, m, ls="none", marker="o", ms=5, color=colors[j % 3], label=EST_LABEL[e])
            ax.scatter(xs, q, marker="_", color="k", s=60, zorder=3)
        ax.set_xticks(x, wins, fontsize=7)
        ax.set_xlim(-0.6, len(wins) - 0.4)
        vals = np.array([np.nan if v is None else v for v in
                         (c["rmse"][e][w]["mag"][q] for e in ESTIMATORS for w in wins for q in ("mean", "p95"))],
                        dtype=float)
        if np.any(np.isfinite(vals) & (vals > 0)):      # a log axis needs a positive value
            ax.set_yscale("log")
        else:
            ax.text(0.5, 0.5, "no run reached a window", transform=ax.transAxes, ha="center", fontsize=8)
        ax.set_title(c["label"], fontsize=8)
        ax.set_ylabel("attitude RMSE magnitude [deg]", fontsize=7)
    for k in range(n, nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    # one legend for all panels, above them: never over the data
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.suptitle("Attitude RMSE per window: mean (dots), 95th percentile (ticks)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=7, bbox_to_anchor=(0.5, 0.95),
               frameon=False)
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return True


def _fig_roc(summary, path: Path) -> bool:
    curves = [(c["label"], mode, r) for c in summary["roc_by_case"] for mode, r in c["roc"].items()
              if r["points"] and r["points"][0]["gyro_fault_runs"] > 0]
    if not curves:
        return False
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for label, mode, r in curves:
        pts = r["points"]
        pfa = [p["p_fa"] for p in pts]
        pd = [np.nan if p["p_d"] is None else p["p_d"] for p in pts]
        a1.plot(pfa, pd, marker="o", label=f"{mode}: {label}")
        for p in pts:
            if p["p_d"] is None:
                continue
            thr = p[r["threshold"]]
            a1.annotate(f"{thr:.0e}" if mode == "nis" else f"{thr:g}", (p["p_fa"], p["p_d"]), fontsize=5)
        med = [p["delay_s"]["median"] for p in pts]
        xs = np.arange(len(pts))
        a2.plot(xs, [np.nan if v is None else v for v in med], marker="o", label=f"{mode}: {label}")
    a1.set_xlabel("P(false alarm before the fault) per flight")
    a1.set_ylabel(f"P(detected within {curves[0][2]['horizon_s']:g} s | no earlier alarm)")
    a1.set_xlim(-0.02, 1.02)
    a1.set_ylim(-0.02, 1.02)
    a1.set_title("ROC of the detector statistic (threshold sweep)")
    a1.legend(fontsize=6)
    a2.set_xlabel("threshold index (nis: pfa 1e-1 ... 1e-14; paper: mu 1.0 ... 3.0905)")
    a2.set_ylabel("median detection delay [s]")
    a2.set_title("Delay of the statistic test alone")
    a2.legend(fontsize=6)
    save_figure(fig, path)
    return True


def _fig_stat(cols, path: Path) -> bool:
    if "detector_mode" not in cols:
        return False
    sel = np.nonzero(cols["detector_mode"] == "nis")[0]
    if not sel.size:
        return False
    from scipy.stats import chi2
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    hi = cols["stat_max_pre"][sel]
    lo = cols["stat_min_pre"][sel]
    ax.hist(hi[np.isfinite(hi)], bins=40, alpha=0.6, label="max before the fault")
    ax.hist(lo[np.isfinite(lo)], bins=40, alpha=0.6, label="min before the fault")
    n = int(np.nanmedian(cols["window"][sel]))
    for a, ls in ((1e-8, "-"), (1e-6, "--")):      # the default, and the former default
        ax.axvline(chi2.isf(a, 3 * n) / n, color="r", ls=ls, lw=1, label=f"thresholds pfa {a:g}")
        ax.axvline(chi2.ppf(a, 3 * n) / n, color="r", ls=ls, lw=1)
    ax.set_xlabel(f"window-mean gyro NIS (window {n}; chi2(3N)/N, mean 3)")
    ax.set_ylabel("runs")
    ax.set_title("NIS detector statistic, armed pre-fault extremes per run")
    ax.legend(fontsize=7)
    save_figure(fig, path)
    return True


def _det_table(summary) -> list[str]:
    L = ["| cell | runs | completed | errors | false alarms | FA per flight hour (95 % upper) | gyro faults | "
         "detected | missed | delay median / p95 / max [s] | reasons |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for c in summary["cells"]:
        rows.append((c["label"], c["detection"]))
        if "monitor" in c:      # the passive detector on the same flights, side by side
            rows.append((f"{c['label']} -- monitor: {c['monitor']['mode']} (passive, same flights)",
                         c["monitor"]["detection"]))
    for label, d in rows:
        dl = d["delay_s"]
        rs = ", ".join(f"{k} {v}" for k, v in sorted(d["reasons"].items())) or "-"
        if d["false_alarms"]:
            rs += "; false alarms: " + ", ".join(f"{k} {v}" for k, v in sorted(d["false_alarm_reasons"].items()))
        L.append(f"| {label} | {d['runs']} | {d['completed']} | {d['errors']} | {d['false_alarms']} | "
                 f"{_f(d['false_alarms_per_h'], '{:.3g}')} ({_f(d['false_alarms_per_h_upper95'], '{:.3g}')}) "
                 f"over {d['exposure_h']:.3g} h | {d['gyro_fault_runs']} | {d['detected']} | {d['missed']} | "
                 f"{_f(dl['median'])} / {_f(dl['p95'])} / {_f(dl['max'])} | {rs} |")
    return L


def _rmse_tables(summary) -> list[str]:
    L = []
    for c in summary["cells"]:
        L += [f"#### {c['label']}", "",
              "| estimator | window | n | roll mean / std / p95 | pitch mean / std / p95 | yaw mean / std / p95 | "
              "magnitude mean / p95 |", "|---|---|---|---|---|---|---|"]
        for e in ESTIMATORS:
            for w in WINDOWS:
                r = c["rmse"][e][w]
                if not r["mag"]["n"]:
                    continue
                cell = [f"{_f(r[a]['mean'])} / {_f(r[a]['std'])} / {_f(r[a]['p95'])}" for a in ("roll", "pitch", "yaw")]
                L.append(f"| {EST_LABEL[e]} | {w} | {r['mag']['n']} | " + " | ".join(cell) +
                         f" | {_f(r['mag']['mean'])} / {_f(r['mag']['p95'])} |")
        L.append("")
    return L


def _roc_tables(summary) -> list[str]:
    L = []
    for c in summary["roc_by_case"]:
        for mode, r in c["roc"].items():
            L += [f"#### {mode} detector, {c['label']} ({r['runs']} runs)", "",
                  f"| {r['threshold']} | P(FA) per flight | false alarms | FA per h | "
                  f"P(detect <= {r['horizon_s']:g} s given no FA) "     # no '|' inside a cell
                  f"| delay median [s] |", "|---|---|---|---|---|---|"]
            for p in r["points"]:
                thr = p[r["threshold"]]
                L.append(f"| {thr:g} | {p['p_fa']:.3f} | {p['false_alarms']} | "
                         f"{_f(p['false_alarms_per_h'], '{:.3g}')} | "
                         f"{_f(p['p_d'])} | {_f(p['delay_s']['median'])} |")
            L.append("")
    return L


def _hover_section(summary) -> list[str]:
    h = summary.get("hover_dead_gyro") or {}
    if not h:
        return []
    L = ["## Dead gyro in hover", "",
         "In a steady hover the true body rates are ~0, so a gyro that outputs exactly 0 reads what a healthy "
         "one reads on average: the innovation of CEKF1 does not grow, and a mean (upper-tail) NIS test cannot "
         "see the failure.  Only the vanished noise (NIS lower tail, valid when R2 is the true gyro noise "
         "variance) or the exact repeats (stuck check) reveal it; a noise-free dead gyro in a perfect hover "
         "could not be detected at all.  The paper's likelihood (w = the reading) rises whenever the readings "
         "are near 0, so in hover it fires on a healthy gyro too (false alarms).  With feedback = estimate the "
         "closed loop on the noisy estimate keeps the vehicle moving and the innovation shows the failure.  "
         "Measured:", "",
         "| cell | runs | detected | missed | false alarms | delay median [s] | reasons | NIS/NL 1 s after onset "
         "(min .. max) | CEKF1 RMSE ]tf,tf+30] mag mean [deg] | FTCEKF RMSE ]tf,tf+30] mag mean [deg] |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for lab, d in h.items():
        rs = ", ".join(f"{k} {v}" for k, v in sorted(d["reasons"].items())) or "-"
        L.append(f"| {lab} | {d['runs']} | {d['detected']} | {d['missed']} | {d['false_alarms']} | "
                 f"{_f(d['delay_s']['median'])} | {rs} | {_f(d['stat_post1s_min']['min'])} .. "
                 f"{_f(d['stat_post1s_max']['max'])} | {_f(d['rmse']['cekf1']['post30']['mag']['mean'])} | "
                 f"{_f(d['rmse']['ftcekf']['post30']['mag']['mean'])} |")
    L.append("")
    return L


def _target(ok: Optional[bool]) -> str:
    return "n/a" if ok is None else ("**met**" if ok else "**not met**")


def _sensor_sections(summary) -> list[str]:
    """Every sensor (issue 13): per sensor and mode, the isolation matrix, the targets, and
    the nominal flights' false alarms per test."""
    sf = summary.get("sensor_failures") or []
    nom = summary.get("nominal_false_alarms") or {"runs": 0}
    L = []
    if sf:
        L += ["## Every sensor: detection, isolation, crashes, attitude, position", "",
              "Per failed sensor (`gps` = the whole receiver, position and velocity together) and fault mode, "
              "the first fault of each flight.  Detected: the failed sensor (for `gps` either channel) declared at "
              "or after the onset; delay = its first declaration minus the onset sample.  Right sensor: the "
              "sensors first declared at or after the onset are exactly the failed one (`gps`: gps_pos and/or "
              "gps_vel, nothing else) and no false alarm.  False alarm: a declaration before the onset or of a "
              "sensor that did not fail.  Crash: the flight ended before its planned end (onset + 30 s).  RMSE: "
              "the FTCEKF output over ]tf, tf+30], mean over the runs that reached tf+30 (n).  Position error: "
              "|estimate - truth| 10 s and 30 s after the onset (the drift of a GPS position loss in the "
              "`gps_pos` and `gps` rows; for the other sensors the GPS still aids it).  Re-admitted: runs in which "
              "the failed sensor passed its test long enough to be used again before the end (the fault "
              "persists in these flights, so a re-admission lets it back in).", "",
              "| sensor | mode | runs | crashed | detected | delay median / p95 [s] | right sensor | declared (runs) | "
              "false alarms | re-admitted (runs) | RMSE ]tf,tf+30] roll / pitch / yaw mean [deg] (n) | pos. error "
              "tf+10 / tf+30 median (max) [m] |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for e in sf:
            dl = e["delay_s"]
            iso = ", ".join(f"{k} {v}" for k, v in sorted(e["isolation"].items(), key=lambda kv: -kv[1]))
            rm = e["rmse_post30_deg"]
            fa = str(e["false_alarm_runs"]) + (" (" + ", ".join(f"{k} {v}" for k, v in
                                                                   sorted(e["false_alarm_tests"].items())) + ")"
                                                if e["false_alarm_tests"] else "")
            p10, p30 = e["pos_err_tf10_m"], e["pos_err_tf30_m"]
            L.append(f"| {e['sensor']} | {e['mode']} | {e['runs']} | {e['crashed']} | {e['detected']} | "
                     f"{_f(dl['median'])} / {_f(dl['p95'])} | {e['isolation_correct']} "
                     f"({_f(e['isolation_correct_fraction'], '{:.0%}')}) | {iso or '-'} | {fa} | "
                     f"{', '.join(f'{k} {v}' for k, v in sorted(e.get('readmitted', {}).items())) or '-'} | "
                     f"{_f(rm['roll']['mean'], '{:.2f}')} / {_f(rm['pitch']['mean'], '{:.2f}')} / "
                     f"{_f(rm['yaw']['mean'], '{:.2f}')} ({e['rmse_post30_runs']}) | "
                     f"{_f(p10['median'], '{:.2f}')} / {_f(p30['median'], '{:.2f}')} "
                     f"({_f(p10['max'], '{:.2f}')} / {_f(p30['max'], '{:.2f}')}) |")
        L.append("")
        mat = summary.get("isolation_matrix") or {}
        for key, title in (("all", "all modes"), ("total", "total failures only: zero, stuck, nan")):
            rows = mat.get(key)
            if not rows:
                continue
            colset = sorted({c for r in rows.values() for c in r},
                            key=lambda c: (c == "none", c.count("+"), c))
            L += [f"### Isolation matrix, {title}", "", "Runs per failed sensor (row) and set of sensors "
                  "declared at or after the onset (column).", "",
                  "| failed \\ declared | " + " | ".join(colset) + " |", "|---|" + "---|" * len(colset)]
            for sname, r in rows.items():
                L.append(f"| {sname} | " + " | ".join(str(r.get(c, 0)) for c in colset) + " |")
            L.append("")
        L += _targets(sf)
    if nom.get("runs"):
        L += ["## Nominal flights: false alarms per test", "",
              f"{nom['runs']} flights without a fault, {nom['flight_hours']:.2f} armed flight hours, "
              f"{nom['crashed']} crashed.  Flights with a declaration: {nom['false_alarm_runs']}; declarations: "
              f"{nom['false_alarms']} (95 % upper bound on the rate: "
              f"{_f(nom['false_alarms_per_h_upper95'], '{:.3g}')} per flight hour).", ""]
        if nom["by_test"]:
            L += ["| sensor:test | declarations |", "|---|---|"] + \
                 [f"| {k} | {v} |" for k, v in sorted(nom["by_test"].items())] + [""]
        else:
            L += ["No test of any sensor (magnetometer, gyro, GPS position, GPS velocity) declared a fault.", ""]
    return L


def _targets(sf: list[dict]) -> list[str]:
    """Issue 13's targets against this campaign's numbers (met / not met, with the counts)."""
    tot = [e for e in sf if e["total_failure"]]
    L = ["### Issue 13's targets", "",
         "| target | measured | |", "|---|---|---|"]
    if tot:
        runs = sum(e["runs"] for e in tot)
        cr = sum(e["crashed"] for e in tot)
        ok = sum(e["isolation_correct"] for e in tot)
        L.append(f"| total failures (zero, stuck, nan): no crash | {cr} crashed of {runs} | {_target(cr == 0)} |")
        L.append(f"| total failures: right sensor named in >= 99 % | {ok} of {runs} ({ok / runs:.1%}) | "
                 f"{_target(ok >= 0.99 * runs)} |" if runs else "| total failures: right sensor | no runs | n/a |")
        for e in tot:
            dl = e["delay_s"]
            met = None if not dl["n"] else (dl["median"] <= 0.05 + 1e-9 and dl["p95"] <= 0.1 + 1e-9)
            L.append(f"| {e['sensor']} {e['mode']}: delay median <= 0.05 s, p95 <= 0.1 s | "
                     f"{_f(dl['median'])} / {_f(dl['p95'])} s ({dl['n']} detected of {e['runs']}) | {_target(met)} |")
    for e in sf:
        if e["mode"] == "none":
            continue
        lim = 3.0 if e["sensor"] == "gps" else 2.0
        means = [e["rmse_post30_deg"][a]["mean"] for a in AXES_DEG]
        met = None if any(v is None for v in means) else max(means) <= lim
        if e["crashed"]:
            met = False
        L.append(f"| {e['sensor']} {e['mode']}: RMSE ]tf,tf+30] mean per axis <= {lim:g} deg (and no crash) | "
                 + " / ".join(_f(v, "{:.2f}") for v in means) + f" deg, {e['crashed']} crashed | {_target(met)} |")
    soft = [e for e in sf if (e["sensor"], e["mode"]) in SOFT_FAULTS]
    for e in soft:
        wrong = e["runs"] - sum(n for k, n in e["isolation"].items()
                                if k == "none" or set(k.split("+")) <= (set(("gps_pos", "gps_vel")) if e["sensor"] == "gps"
                                                                        else {e["sensor"]}))
        wrong = max(wrong, e["false_alarm_runs"])
        met = wrong == 0 and e["crashed"] == 0
        L.append(f"| soft {e['sensor']} {e['mode']}: never blamed on another sensor, flight completes | "
                 f"{wrong} blamed elsewhere, {e['crashed']} crashed of {e['runs']} | {_target(met)} |")
    L.append("")
    return L


def _preset_lines(spec: dict) -> list[str]:
    """The estimator preset(s) the spec names and the estimator keys it sets over them."""
    from cosim.studies.campaign.presets import ALIASES, DEFAULT_PRESET, OLD_KEYS, PRESET_KEY
    from estimator_fmu.options import BY_NAME
    named = []
    fixed = spec.get("fixed", {}) or {}
    if PRESET_KEY in fixed:
        named.append(f"`{fixed[PRESET_KEY]}`")
    if PRESET_KEY in (spec.get("grid", {}) or {}):
        named.append("grid " + ", ".join(f"`{v}`" for v in spec["grid"][PRESET_KEY]))
    for c in spec.get("case", []) or []:
        if PRESET_KEY in c:
            named.append(f"`{c[PRESET_KEY]}` ({c.get('label', 'case')})")
    preset = "; ".join(named) if named else f"`{DEFAULT_PRESET}` (the default: the keys the spec states)"
    keys = [k for k in fixed if k != PRESET_KEY and (k in BY_NAME or k in ALIASES or k in OLD_KEYS)]
    over = f"; estimator keys the spec sets over it: {', '.join(f'`{k}` = {fixed[k]!r}' for k in keys)}" if keys else ""
    return [f"Estimator preset: {preset}{over} (docs/estimator-fmu.md lists each preset's entries).", ""]


def write_report(out_dir: Path, echo: Optional[Callable[[str], None]] = None) -> Path:
    """Rebuild the table, compute the statistics and write report.md, summary.json and the figures."""
    out_dir = Path(out_dir)
    rebuild_table(out_dir)
    cols = load_columns(out_dir)
    man = RunStore(out_dir).read_manifest() or {}
    try:
        summary = S.summarize(cols) if cols else {"runs": 0, "cells": [], "hover_dead_gyro": {}}
    except Exception as exc:   # not the input's fault: the runs are on disk, the statistics failed
        raise ReportError(f"{out_dir}: campaign statistics failed ({type(exc).__name__}: {exc}); "
                          "the runs are kept") from exc
    atomic_write_bytes(out_dir / "summary.json", (json.dumps(_jsonable(summary), indent=2) + "\n").encode())
    figs: dict = {}
    fig_errors: dict = {}
    if cols:
        for name, fn in (("delay_hist.png", lambda p: _fig_delays(cols, summary, p)),
                         ("rmse.png", lambda p: _fig_rmse(summary, p)),
                         ("roc.png", lambda p: _fig_roc(summary, p)),
                         ("stat_pre.png", lambda p: _fig_stat(cols, p))):
            try:
                if fn(out_dir / name):
                    figs[name] = True
            except Exception as exc:        # a figure that cannot be drawn must not cost the report
                fig_errors[name] = f"{type(exc).__name__}: {exc}"
    n = summary["runs"]
    L = [f"# Campaign {man.get('name', '?')}", "", man.get("description", ""), "",
         f"{n} runs on disk of {man.get('n_runs', '?')} ({man.get('draws', '?')} draws x "
         f"{len(man.get('cells', [])) or 1} grid cells).  Every run is one core-loop flight "
         "(cosim.flight.coreloop.simulate, the FMUs' core code); CEKF1 and CEKF2 are the two filters of the "
         "FTCEKF running on the same flight (the controller flies on the FTCEKF output), so their columns "
         "show each filter alone on identical data.", ""]
    L += _preset_lines(man.get("spec") or {})
    if n:
        wt = S.describe(cols["wall_time_s"])
        L += [f"Wall time per run: mean {_f(wt['mean'], '{:.2f}')} s, median {_f(wt['median'], '{:.2f}')} s "
              f"(per worker process; the campaign's elapsed time is in the CLI output).", ""]
    L += _sensor_sections(summary)
    L += ["## Gyro detector", "", "The gyro detector's own columns (the paper's scheme; the other sensors' tests "
          "are in the section above).  False alarm: declared before the onset or without a fault (latched, at most one "
          "per flight).  Delay: declaration minus the onset sample.  Reasons: what failed at the declaration "
          "(stuck = identical readings, nis_upper / nis_lower = chi-square tails, likelihood = eq. (48)).", ""]
    L += _det_table(summary) + [""]
    if figs.get("delay_hist.png"):
        L += ["![detection delays](delay_hist.png)", ""]
    L += ["## Attitude RMSE [deg]", "", "Windows relative to the fault onset tf (nominal flights: tf = end): " +
          "; ".join(f"{k} = {v}" for k, v in WINDOWS.items()) + ".  Mean / standard deviation / 95th percentile "
          "over completed runs.", ""]
    if figs.get("rmse.png"):
        L += ["![RMSE](rmse.png)", ""]
    L += _rmse_tables(summary)
    L += ["## ROC / threshold sweep", "",
          "Each run's detector statistic trace (window-mean gyro NIS, or NL of eq. (47)) re-tested against "
          "a threshold grid with the run's persistence: NIS pfa (both tails) "
          f"{', '.join(f'{a:g}' for a in NIS_PFA_GRID)}; "
          f"paper mu {', '.join(f'{a:g}' for a in PAPER_MU_GRID)}.  The NIS sweep covers the chi-square test "
          "alone (the stuck and NaN checks are not in it).  Exact up to the run's own declaration: after the "
          "switch to CEKF2 the flight would have differed under another threshold.  Pooled per case (all grid "
          "cells of one detector setting): P(FA) over every flight's armed pre-fault time, P(detect) over the "
          "gyro-fault flights.", ""]
    if figs.get("roc.png"):
        L += ["![ROC](roc.png)", ""]
    if figs.get("stat_pre.png"):
        L += ["![NIS statistic](stat_pre.png)", ""]
    L += _roc_tables(summary)
    L += _hover_section(summary)
    vf = out_dir / "verify_fmu.json"
    if vf.exists():
        v = json.loads(vf.read_text())
        L += ["## FMU cross-check", "",
              f"{len(v.get('runs', []))} of {v.get('expressible_runs')} FMU-expressible runs re-flown through the four "
              f"FMUs (cosim.fmi.master.run_system): " +
              ("all bit-identical to the core path (arrays and metrics)." if v.get("all_identical") else
               "DIFFERENCES found, see verify_fmu.json."), ""]
        if v.get("not_expressible"):
            L += ["Not expressible as FMU parameters: " +
                  "; ".join(f"{k} ({c} runs)" for k, c in v["not_expressible"].items()), ""]
        L += ["| run | cell | stop [s] | bit-identical | metrics differing | FMU wall [s] | core wall [s] |",
              "|---|---|---|---|---|---|---|"]
        for e in v.get("runs", []):
            L.append(f"| {e['run_id']} | {e['cell']} | {e['stop_time_s']:g} | {e['arrays_bit_identical']} | "
                     f"{len(e['metrics_differing'])} | {e['fmu_wall_s']:.1f} | {e['core_wall_s']:.1f} |")
        L.append("")
    if fig_errors:
        L += ["## Figures not drawn", ""] + [f"- {k}: {v}" for k, v in fig_errors.items()] + [""]
    path = out_dir / "report.md"
    atomic_write_bytes(path, ("\n".join(L) + "\n").encode())
    if echo:
        echo(f"wrote {path}")
    return path

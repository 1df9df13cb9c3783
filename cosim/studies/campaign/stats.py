"""Statistics on a campaign table (columns from :func:`cosim.studies.campaign.store.load_columns`).

All functions take ``cols``: a dict of equal-length numpy arrays (one per table
column; booleans as bool arrays, numbers as float with NaN = not applicable,
strings as object arrays) and an optional index array selecting rows, and
return plain JSON-able dicts.

Definitions
-----------
* false alarm: a fault declared before the fault onset, or in a flight without
  a fault.  The detector latches, so a flight has at most one.  Rate per flight
  hour = false alarms / armed exposure (armed flight time before the onset, the
  end, or the alarm); the 95 % upper bound is the one-sided Poisson bound
  ``chi2.ppf(0.95, 2k + 2) / 2 / hours`` (k = 0: 3.0 / hours, the rule of three).
* missed detection: a gyro fault with no declaration by the end of the flight.
* detection delay: declaration time minus the fault onset (the first sample at
  or after fault_time_s), in flight time: when the estimator knew.  With a latency
  (a delayed horizon, estimator_fmu.delay) that is later than the validity time of the
  reading that showed it; ``validity_delay_s`` is the delay on that time base (equal
  without a latency, and for results stored before it was recorded).
* RMSE: per run and window (metrics.WINDOWS), then mean, standard deviation and
  95th percentile over the runs that reached the window.
* ROC: per threshold of the grid (metrics.NIS_PFA_GRID / PAPER_MU_GRID), the
  fraction of flights with a pre-fault alarm (P_FA), the false alarms per armed
  pre-fault hour, and, among the gyro-fault flights without a pre-fault alarm
  at that threshold, the fraction declared within ``horizon_s`` of the onset (P_D).
"""
from __future__ import annotations

import json
import math
from typing import Optional

import numpy as np
from scipy.stats import chi2

from cosim.studies.campaign.metrics import AXES, ESTIMATORS, NIS_PFA_GRID, PAPER_MU_GRID, WINDOWS


def _idx(cols: dict, idx) -> np.ndarray:
    n = len(next(iter(cols.values()))) if cols else 0
    return np.arange(n) if idx is None else np.asarray(idx, int)


def _col(cols: dict, name: str, idx: np.ndarray, default=math.nan) -> np.ndarray:
    if name not in cols:
        return np.full(len(idx), default)
    return cols[name][idx]


def _bool(cols: dict, name: str, idx: np.ndarray) -> np.ndarray:
    c = _col(cols, name, idx, False)
    return np.asarray(c, dtype=float) > 0.5 if c.dtype != bool else c


def describe(x) -> dict:
    """n, mean, std (ddof 1), median, p95, min, max over the finite values."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0, "mean": None, "std": None, "median": None, "p95": None, "min": None, "max": None}
    return {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "min": float(x.min()), "max": float(x.max())}


def poisson_upper95(k: int, hours: float) -> Optional[float]:
    """One-sided 95 % upper bound of a Poisson rate [1/h] after k events in ``hours``."""
    if hours <= 0:
        return None
    return float(chi2.ppf(0.95, 2 * k + 2) / 2.0 / hours)


def groups(cols: dict) -> list[tuple[str, np.ndarray]]:
    """(cell label, row indices) per grid cell, in cell order."""
    if not cols or "cell" not in cols:
        return []
    cell = cols["cell"]
    out = []
    for c in sorted(set(cell[np.isfinite(cell)].astype(int).tolist())):
        idx = np.nonzero(cell == c)[0]
        out.append((str(cols["cell_label"][idx[0]]), idx))
    return out


def detection_summary(cols: dict, idx=None, prefix: str = "") -> dict:
    """False alarms, missed detections and delays of the selected runs.

    ``prefix = "monitor_"`` summarises the runs' passive monitor detector instead
    of the acting one (same flights)."""
    i = _idx(cols, idx)
    err = np.array([bool(e) for e in _col(cols, "error", i, "")], bool) if "error" in cols else np.zeros(len(i), bool)
    ok = ~err
    completed = _bool(cols, "completed", i)
    fa = _bool(cols, prefix + "false_alarm", i) & ok
    gyro = _bool(cols, "fault_is_gyro", i) & ok
    detected = _bool(cols, prefix + "detected", i) & gyro
    missed = _bool(cols, prefix + "missed", i) & gyro
    hours = float(np.nansum(_col(cols, prefix + "exposure_h", i)[ok]))
    k = int(fa.sum())
    delays = _col(cols, prefix + "detection_delay_s", i)[detected]
    # on the readings' validity time (a delayed horizon, estimator_fmu.delay; older results: the same)
    vcol = prefix + "detection_validity_delay_s"
    vdelays = _col(cols, vcol if vcol in cols else prefix + "detection_delay_s", i)[detected]
    reasons: dict[str, int] = {}
    for r in _col(cols, prefix + "detector_reason", i, "")[detected]:
        reasons[str(r) or "?"] = reasons.get(str(r) or "?", 0) + 1
    fa_reasons: dict[str, int] = {}
    for r in _col(cols, prefix + "detector_reason", i, "")[fa]:
        fa_reasons[str(r) or "?"] = fa_reasons.get(str(r) or "?", 0) + 1
    fault_active = np.isfinite(_col(cols, "fault_time_s_eff", i))
    return {
        "runs": int(len(i)), "errors": int(err.sum()), "completed": int(completed.sum()),
        "nominal_runs": int((~fault_active & ok).sum()), "gyro_fault_runs": int(gyro.sum()),
        "false_alarms": k, "false_alarm_runs_nominal": int((fa & ~fault_active).sum()),
        "exposure_h": hours, "false_alarms_per_h": (k / hours) if hours > 0 else None,
        "false_alarms_per_h_upper95": poisson_upper95(k, hours),
        "detected": int(detected.sum()), "missed": int(missed.sum()),
        "false_alarm_before_gyro_fault": int((fa & gyro).sum()),
        "delay_s": describe(delays), "validity_delay_s": describe(vdelays), "reasons": reasons, "false_alarm_reasons": fa_reasons,
        "false_alarm_times_s": describe(_col(cols, prefix + "detection_time_s", i)[fa]),
        "wall_time_s": describe(_col(cols, "wall_time_s", i)),
    }


def rmse_summary(cols: dict, idx=None, estimators=ESTIMATORS, windows=tuple(WINDOWS)) -> dict:
    """{estimator: {window: {axis: describe(...)}}} (axes roll, pitch, yaw, mag), over completed runs."""
    i = _idx(cols, idx)
    i = i[_bool(cols, "completed", i)]
    out = {}
    for e in estimators:
        out[e] = {}
        for w in windows:
            out[e][w] = {a: describe(_col(cols, f"rmse_{e}_{w}_{a}_deg", i)) for a in AXES + ("mag",)}
    return out


def roc(cols: dict, idx=None, horizon_s: float = 1.0) -> dict:
    """Threshold sweeps of each detector mode present in the selected runs (see module doc)."""
    i = _idx(cols, idx)
    modes = _col(cols, "detector_mode", i, "")
    monitors = _col(cols, "monitor_mode", i, "none")
    out = {}
    for mode, prefix, grid, label in (("nis", "roc_nis", NIS_PFA_GRID, "pfa"),
                                      ("paper", "roc_paper", PAPER_MU_GRID, "mu")):
        sel = i[(modes == mode) | (monitors == mode)]       # acting or passive (monitor) detector
        if not sel.size or f"{prefix}_0_fa_s" not in cols:
            continue
        tf = _col(cols, "fault_time_s_eff", sel)
        end = _col(cols, "end_time_s", sel)
        arm = _col(cols, "arming_delay_s", sel)
        pre_h = np.clip(np.where(np.isfinite(tf), np.minimum(tf, end), end) - arm, 0.0, None) / 3600.0
        gyro = _bool(cols, "fault_is_gyro", sel)
        pts = []
        for j, thr in enumerate(grid):
            fa_t = _col(cols, f"{prefix}_{j}_fa_s", sel)
            dl = _col(cols, f"{prefix}_{j}_delay_s", sel)
            fa = np.isfinite(fa_t)
            det = gyro & ~fa & np.isfinite(dl) & (dl <= horizon_s + 1e-9)
            hours = float(pre_h.sum())
            pts.append({label: thr, "p_fa": float(fa.mean()), "false_alarms": int(fa.sum()),
                        "false_alarms_per_h": (float(fa.sum()) / hours) if hours > 0 else None,
                        "gyro_fault_runs": int(gyro.sum()),
                        "p_d": float(det.sum() / (gyro & ~fa).sum()) if (gyro & ~fa).any() else None,
                        "delay_s": describe(dl[gyro & ~fa])})
        out[mode] = {"threshold": label, "horizon_s": horizon_s, "runs": int(sel.size), "points": pts}
    return out


def hover_dead_gyro(cols: dict, idx=None) -> dict:
    """Dead (zero-output) gyro in hover, per grid cell: detections and what the failure costs CEKF1."""
    i = _idx(cols, idx)
    sel = i[(_col(cols, "trajectory", i, "") == "hover") & (_col(cols, "fault_mode", i, "") == "zero")
            & (_col(cols, "fault_sensor", i, "") == "gyro")]
    out = {}
    if not sel.size:
        return out
    labels = _col(cols, "cell_label", sel, "")
    for lab in dict.fromkeys(labels.tolist()):
        s = sel[labels == lab]
        d = detection_summary(cols, s)
        r = rmse_summary(cols, s, windows=("nominal", "post30", "post_end"))
        out[str(lab)] = {"runs": d["runs"], "detected": d["detected"], "missed": d["missed"],
                         "false_alarms": d["false_alarms"], "delay_s": d["delay_s"], "reasons": d["reasons"],
                         "stat_post1s_max": describe(_col(cols, "stat_max_post1s", s)),
                         "stat_post1s_min": describe(_col(cols, "stat_min_post1s", s)),
                         "stat_pre_max": describe(_col(cols, "stat_max_pre", s)),
                         "stat_pre_min": describe(_col(cols, "stat_min_pre", s)),
                         "rmse": r}
    return out


def case_groups(cols: dict) -> list[tuple[str, np.ndarray]]:
    """(case label, row indices) per ``[[case]]`` of the spec, pooling its grid cells (nominal and
    faulty flights of one detector setting together, for the ROC); one group "all" without cases."""
    if not cols or "run_id" not in cols:
        return []
    lab = cols["case_label"] if "case_label" in cols else np.array([""] * len(cols["run_id"]), dtype=object)
    order = list(dict.fromkeys(lab.tolist()))
    return [(str(c) or "all", np.nonzero(lab == c)[0]) for c in order]


def summarize(cols: dict) -> dict:
    """Everything the report shows, per grid cell, per case (ROC) and overall."""
    out = {"runs": int(len(cols["run_id"])) if cols else 0, "cells": [], "roc_by_case": []}
    for label, idx in groups(cols):
        cell = {"label": label, "detection": detection_summary(cols, idx), "rmse": rmse_summary(cols, idx)}
        mm = sorted(set(str(v) for v in _col(cols, "monitor_mode", idx, "none")) - {"none", ""})
        if mm:
            cell["monitor"] = {"mode": ", ".join(mm), "detection": detection_summary(cols, idx, "monitor_")}
        out["cells"].append(cell)
    for label, idx in case_groups(cols):
        out["roc_by_case"].append({"label": label, "roc": roc(cols, idx)})
    out["hover_dead_gyro"] = hover_dead_gyro(cols)
    sf = sensor_failure_summary(cols)
    out["sensor_failures"] = sf
    out["isolation_matrix"] = isolation_matrix(sf)
    out["nominal_false_alarms"] = nominal_false_alarms(cols)
    return out


# ================================================================== every sensor (issue 13)
#: Fault modes in the report's order; "total" failures are the issue's zero, stuck and nan.
SENSOR_MODES = ("zero", "stuck", "nan", "garbage", "bias", "drift", "noise", "intermittent")
TOTAL_MODES = ("zero", "stuck", "nan")
#: Rows of the isolation matrix (the failed sensor) and its columns' single sensors.
FAILED_SENSORS = ("mag", "gyro", "gps_pos", "gps_vel", "gps")
POSITION_LOSS = ("gps_pos", "gps")


def _strs(cols: dict, name: str, i: np.ndarray) -> list[str]:
    return [str(v) for v in _col(cols, name, i, "")]


def sensor_failure_summary(cols: dict, idx=None) -> list[dict]:
    """Per failed sensor and fault mode (one entry per (fault_sensor, fault_mode) present,
    first fault only): runs, errors, crashes, the failed sensor's detection (count, delay),
    the isolation (declared set -> runs, right sensor named), false alarms, the FTCEKF's
    attitude RMSE over ]tf, tf+30] per axis (mean over the runs that reached tf+30) and the
    position error 10 s and 30 s after the onset.  Runs without the layer's columns
    (``isolation_correct``) are left out.  Any mix of outcomes (all crashed, none detected,
    all NaN) gives an entry: counts and ``describe`` with n = 0, never an exception."""
    i = _idx(cols, idx)
    if "isolation_correct" not in cols or not len(i):
        return []
    err = np.array([bool(e) for e in _col(cols, "error", i, "")], bool)
    active = np.isfinite(_col(cols, "fault_time_s_eff", i)) & ~err
    i_err = i[err]
    i = i[active]
    sensors = np.array(_strs(cols, "fault_sensor", i), dtype=object)
    modes = np.array(_strs(cols, "fault_mode", i), dtype=object)
    out = []
    keys = sorted(set(zip(sensors.tolist(), modes.tolist())),
                  key=lambda k: (FAILED_SENSORS.index(k[0]) if k[0] in FAILED_SENSORS else 99,
                                 SENSOR_MODES.index(k[1]) if k[1] in SENSOR_MODES else 99, k))
    err_sensors = _strs(cols, "fault_sensor", i_err)
    err_modes = _strs(cols, "fault_mode", i_err)
    for s, mo in keys:
        j = i[(sensors == s) & (modes == mo)]
        crashed = _bool(cols, "crashed", j)
        detected = _bool(cols, "fault_detected", j)
        correct = _bool(cols, "isolation_correct", j)
        fa = _bool(cols, "ft_false_alarm", j)
        iso: dict[str, int] = {}
        for lab in _strs(cols, "declared_after", j):
            iso[lab or "none"] = iso.get(lab or "none", 0) + 1
        fa_tests: dict[str, int] = {}
        for v in _strs(cols, "ft_false_alarm_tests", j):
            for t in filter(None, v.split(",")):
                fa_tests[t] = fa_tests.get(t, 0) + 1
        rm = {a: describe(_col(cols, f"rmse_ftcekf_post30_{a}_deg", j)) for a in AXES}
        failed = {"gps_pos", "gps_vel"} if s == "gps" else {s}
        readmit: dict[str, int] = {}       # runs in which a failed sensor was re-admitted, per sensor
        for ev in _strs(cols, "ft_events", j):
            back = {e.get("sensor") for e in (json.loads(ev) if ev else [])
                    if e.get("event") == "cleared" and e.get("sensor") in failed}
            for b in back:
                readmit[b] = readmit.get(b, 0) + 1
        out.append({
            "sensor": s, "mode": mo, "total_failure": mo in TOTAL_MODES, "runs": int(len(j)),
            "errors": int(sum(1 for a, b in zip(err_sensors, err_modes) if a == s and b == mo)),
            "crashed": int(crashed.sum()), "completed": int((~crashed).sum()),
            "detected": int(detected.sum()),
            "delay_s": describe(_col(cols, "fault_detection_delay_s", j)[detected]),
            "validity_delay_s": describe(_col(cols, "fault_detection_validity_delay_s"
                                              if "fault_detection_validity_delay_s" in cols
                                              else "fault_detection_delay_s", j)[detected]),
            "isolation": iso, "isolation_correct": int(correct.sum()),
            "isolation_correct_fraction": float(correct.mean()) if len(j) else None,
            "false_alarm_runs": int(fa.sum()), "false_alarm_tests": fa_tests, "readmitted": readmit,
            "rmse_post30_deg": rm,
            "rmse_post30_runs": int(min(r["n"] for r in rm.values())),
            "pos_err_tf_m": describe(_col(cols, "pos_err_tf_m", j)),
            "pos_err_tf10_m": describe(_col(cols, "pos_err_tf10_m", j)),
            "pos_err_tf30_m": describe(_col(cols, "pos_err_tf30_m", j)),
        })
    return out


def isolation_matrix(entries: list[dict]) -> dict:
    """Failed sensor (row, all modes pooled; ``total`` = zero/stuck/nan only) -> declared set
    (column) -> runs, from :func:`sensor_failure_summary`'s entries."""
    out: dict = {}
    for e in entries:
        for key in ("all", "total") if e["total_failure"] else ("all",):
            row = out.setdefault(key, {}).setdefault(e["sensor"], {})
            for lab, n in e["isolation"].items():
                row[lab] = row.get(lab, 0) + n
    return out


def nominal_false_alarms(cols: dict, idx=None) -> dict:
    """The layer's false alarms in the flights without a fault: flights, flight hours armed,
    flights with any declaration, declarations per "sensor:test", the first times, and the
    one-sided 95 % Poisson upper bound on the rate."""
    i = _idx(cols, idx)
    if "ft_false_alarm" not in cols or not len(i):
        return {"runs": 0}
    err = np.array([bool(e) for e in _col(cols, "error", i, "")], bool)
    i = i[np.isnan(_col(cols, "fault_time_s_eff", i)) & ~err]
    if not len(i):
        return {"runs": 0}
    fa = _bool(cols, "ft_false_alarm", i)
    end = _col(cols, "end_time_s", i)
    arm = _col(cols, "arming_delay_s", i)
    hours = float(np.nansum(np.clip(end - arm, 0.0, None)) / 3600.0)
    tests: dict[str, int] = {}
    for v in _strs(cols, "ft_false_alarm_tests", i):
        for t in filter(None, v.split(",")):
            tests[t] = tests.get(t, 0) + 1
    k = int(_col(cols, "ft_false_alarms", i)[np.isfinite(_col(cols, "ft_false_alarms", i))].sum())
    return {"runs": int(len(i)), "crashed": int(_bool(cols, "crashed", i).sum()), "flight_hours": hours,
            "false_alarm_runs": int(fa.sum()), "false_alarms": k, "by_test": tests,
            "first_times_s": describe(_col(cols, "ft_false_alarm_time_s", i)[fa]),
            "false_alarms_per_h_upper95": poisson_upper95(k, hours)}

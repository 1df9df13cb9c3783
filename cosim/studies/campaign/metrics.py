"""Per-run metrics of a campaign flight: detection, exposure, attitude RMSE per window and
estimator, tracking, the ROC columns (a threshold sweep of the detector statistic), and the
every-sensor layer's declarations (:func:`sensor_metrics`: isolation, delay, false alarms,
position drift after a GPS loss).

:func:`flight_metrics` scores one flight's arrays (from the core loop, or from the four
FMUs for the cross-check, :func:`cosim.studies.campaign.runner.verify_fmu`); its flat
dict of scalars is the ``metrics`` of a per-run record (:mod:`cosim.studies.campaign.store`)
and one row of the campaign table (:mod:`cosim.studies.campaign.stats`).
"""
from __future__ import annotations

import json
import math
from typing import Optional

import numpy as np
from scipy.stats import chi2

from cosim.studies.campaign.params import RunParams
from estimator_fmu.config import MONITORED_SENSORS
from sensors_fmu.models import NOISE_PROFILES

#: RMSE windows, relative to the fault time tf (nominal flights: tf = the end).
#: name -> description.
WINDOWS = {
    "pre": "[0, tf] (Table 5's [0,30])",
    "nominal": "[3, tf] (after the start-up convergence)",
    "post15": "]tf, tf+15] (Table 5's ]30,45])",
    "post30": "]tf, tf+30] (Table 5's ]30,60])",
    "post_end": "]tf, end of flight]",
}
ESTIMATORS = ("ftcekf", "cekf1", "cekf2")
AXES = ("roll", "pitch", "yaw")

#: ROC grid of the NIS test: the same false-alarm probability on both tails (default 1e-8).
NIS_PFA_GRID = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10, 1e-12, 1e-14)
#: ROC grid of the paper's test, eq. (48): NL >= mu (paper mu = 3.08125; NL <= 3.0902 for R2 = 0.05).
PAPER_MU_GRID = (1.0, 2.0, 2.5, 2.8, 3.0, 3.05, 3.07, 3.08, 3.08125, 3.085, 3.088, 3.0895, 3.0905)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _window_masks(t: np.ndarray, tf: Optional[float], planned_end_s: float) -> dict:
    """name -> (mask, end time the flight must reach) per WINDOWS entry."""
    eps = 1e-9
    if tf is None:
        return {"pre": (t >= -eps, planned_end_s), "nominal": (t >= 3.0 - eps, planned_end_s),
                "post15": None, "post30": None, "post_end": None}
    out = {"pre": (t <= tf + eps, tf), "nominal": ((t >= 3.0 - eps) & (t <= tf + eps), tf)}
    for name, end in (("post15", tf + 15.0), ("post30", tf + 30.0), ("post_end", planned_end_s)):
        end = min(end, planned_end_s) if name == "post_end" else end
        out[name] = ((t > tf + eps) & (t <= end + eps), end) if end <= planned_end_s + eps else None
    return out


def _completions(fail: np.ndarray, p: int) -> np.ndarray:
    """(m, n) bool: True at k when ``fail[:, k-p+1..k]`` are all True (a persistence-``p`` declaration)."""
    if p <= 1:
        return fail.copy()
    m, n = fail.shape
    cs = np.concatenate([np.zeros((m, 1), np.int64), np.cumsum(fail, axis=1)], axis=1)
    c = np.zeros_like(fail)
    c[:, p - 1:] = (cs[:, p:] - cs[:, :-p]) == p
    return c


def _first(c: np.ndarray) -> np.ndarray:
    """First True index per row, -1 if none."""
    return np.where(c.any(axis=1), np.argmax(c, axis=1), -1)


def roc_columns(p: RunParams, t: np.ndarray, stat: np.ndarray, det=None) -> dict:
    """Threshold sweep of this run's detector statistic trace.

    For each grid threshold: ``fa_s`` the time of the first persistent failing
    test before the fault (NaN if none), ``delay_s`` the first one at or after
    it minus tf (NaN if none).  NIS mode sweeps the chi-square tails of the
    window statistic (pfa on both tails; the stuck/NaN checks are not part of the
    sweep); paper mode sweeps mu of eq. (48).  Exact up to the run's own
    detection (after a switch the flight would differ under another threshold).
    ``det`` (default: the run's acting detector) is the configuration whose
    statistic ``stat`` is, e.g. the run's passive monitor.
    """
    det = p.detector() if det is None else det
    armed = t >= det.arming_delay_s - 1e-9
    tf = p.fault_time
    pre = armed & ((t < tf - 1e-9) if tf is not None else np.ones_like(armed))
    post = armed & ~pre if tf is not None else np.zeros_like(armed)
    out = {}
    if det.mode == "nis":
        n = det.window
        dof = 3 * n
        up = np.array([chi2.isf(a, dof) / n for a in NIS_PFA_GRID])
        lo = np.array([chi2.ppf(a, dof) / n for a in NIS_PFA_GRID])
        full = t >= n * p.step_size_s - 1e-9
        fail = ((stat[None, :] > up[:, None]) | (stat[None, :] < lo[:, None])) & (armed & full)[None, :]
        prefix, grid = "roc_nis", NIS_PFA_GRID
    else:
        mu = np.array(PAPER_MU_GRID)
        fail = (~(stat[None, :] < mu[:, None])) & armed[None, :]
        prefix, grid = "roc_paper", PAPER_MU_GRID
    c = _completions(fail, det.persistence)
    first_pre = _first(c & pre[None, :])
    first_post = _first(c & post[None, :])
    for i in range(len(grid)):
        out[f"{prefix}_{i}_fa_s"] = float(t[first_pre[i]]) if first_pre[i] >= 0 else math.nan
        out[f"{prefix}_{i}_delay_s"] = float(t[first_post[i]] - tf) if first_post[i] >= 0 else math.nan
    return out


#: Times after the fault onset at which the position error is taken [s] (drift after a GPS loss).
POS_ERR_AFTER_S = (10.0, 30.0)


def declared_set_label(sensors) -> str:
    """The isolation-matrix column of a set of declared sensors: "none", or the sensors in
    MONITORED_SENSORS order joined by "+"."""
    s = [x for x in MONITORED_SENSORS if x in set(sensors)]
    return "+".join(s) if s else "none"


def isolation_correct(fault_sensor: str, declared) -> bool:
    """Whether the declared set names the failed sensor and nothing else: for the whole
    receiver ("gps"), gps_pos and/or gps_vel and nothing else; for one sensor, exactly it."""
    d = set(declared)
    if fault_sensor == "gps":
        return bool(d) and d <= {"gps_pos", "gps_vel"}
    return d == {fault_sensor}


def sensor_metrics(p: RunParams, t: np.ndarray, x_true: np.ndarray, x_hat: Optional[np.ndarray],
                   events: list, completed: bool) -> dict:
    """The every-sensor layer's metrics of one flight (flat scalars; NaN / "" = not applicable).

    ``events`` are the estimator's events (FTCEKF.events: ``{"event", "sensor", "time_s",
    "test"}``).  Per sensor s: ``declared_<s>_time_s`` / ``declared_<s>_test``, its first
    declaration.  ``declared_after`` (:func:`declared_set_label`): the sensors first declared at
    or after the onset (the isolation matrix's column; the row is ``fault_sensor``);
    ``isolation_correct`` (:func:`isolation_correct`, and no false alarm);
    ``fault_detected`` / ``fault_detection_delay_s``: the failed sensor's (for "gps" either
    receiver channel's) first declaration at or after the onset, minus the onset, in flight time
    (the events' ``known_s``: when the estimator knew; on a delayed horizon later than the
    validity time ``time_s`` of the reading that showed it, estimator_fmu.delay), and
    ``fault_detection_validity_delay_s`` the same on validity time (equal without a latency),
    from the validity of the first faulty reading: a fault acts on the output, and the GPS
    sample delivered at the onset is the truth ``gps_latency_s`` older;
    ``ft_false_alarms``: declarations (first per sensor) before the onset or of a sensor that
    did not fail, ``ft_false_alarm_tests`` their "sensor:test" list, ``ft_false_alarm_time_s``
    the first; ``crashed``: the flight ended before its planned end;
    ``pos_err_tf{10,30}_m``: |position estimate - truth| 10 and 30 s after the onset (the drift
    of a GPS loss), ``pos_err_tf_m`` at the onset.  The second fault (``fault2_*``) adds
    ``fault2_detected`` / ``fault2_detection_delay_s``.
    """
    tf, tf2 = p.fault_time, p.fault2_time
    eps = 1e-9
    # a fault acts on the sensor's output (sensors_fmu.core): the GPS sample delivered at the
    # onset is the truth gps_latency_s earlier, so on the events' validity time base the GPS's
    # faulty readings start that much before the onset
    lat = {s: (NOISE_PROFILES[p.noise].gps_latency_s if s in ("gps_pos", "gps_vel") else 0.0)
           for s in MONITORED_SENSORS}
    first: dict = {}
    known: dict = {}
    for e in events:
        if e.get("event") == "declared" and e.get("sensor") in MONITORED_SENSORS:
            s, ts = e["sensor"], float(e["time_s"])
            if s not in first or ts < first[s][0]:
                first[s] = (ts, str(e.get("test", "")))
            k = float(e.get("known_s", ts))
            known[s] = min(k, known.get(s, k))
    m: dict = {}
    for s in MONITORED_SENSORS:
        ts, test = first.get(s, (math.nan, ""))
        m[f"declared_{s}_time_s"] = ts
        m[f"declared_{s}_test"] = test
    failed = set(p.failed_sensors)
    failed2 = ({"gps_pos", "gps_vel"} if p.fault2_sensor == "gps" else {p.fault2_sensor}) if tf2 is not None else set()
    after = [s for s, (ts, _) in first.items() if tf is not None and ts >= tf - lat[s] - eps]
    false = sorted(((ts, s, test) for s, (ts, test) in first.items()
                    if tf is None or ts < tf - lat[s] - eps or s not in failed | failed2))
    m["declared_after"] = declared_set_label(after)
    m["ft_false_alarms"] = len(false)
    m["ft_false_alarm"] = bool(false)
    m["ft_false_alarm_tests"] = ",".join(f"{s}:{test}" for _, s, test in false)
    m["ft_false_alarm_time_s"] = false[0][0] if false else math.nan
    primary = [s for s in after if s not in failed2 or s in failed]
    m["isolation_correct"] = bool(tf is not None and isolation_correct(p.fault_sensor, primary) and not false)
    hit = [s for s in failed if s in first and first[s][0] >= tf - lat[s] - eps] if tf is not None else []
    m["fault_detected"] = bool(hit)
    m["fault_detection_delay_s"] = (min(known[s] for s in hit) - tf) if hit else math.nan
    m["fault_detection_validity_delay_s"] = (min(first[s][0] - (tf - lat[s]) for s in hit)) if hit else math.nan
    if tf2 is not None:
        hit2 = [s for s in failed2 if s in first and first[s][0] >= tf2 - lat[s] - eps]
        m["fault2_detected"] = bool(hit2)
        m["fault2_detection_delay_s"] = (min(known[s] for s in hit2) - tf2) if hit2 else math.nan
    m["crashed"] = not bool(completed)
    # the events themselves (first 100), so the metrics above can be recomputed from a stored run
    m["ft_events"] = json.dumps(list(events)[:100], allow_nan=False)
    for name, dt in (("pos_err_tf_m", 0.0),) + tuple((f"pos_err_tf{a:g}_m", a) for a in POS_ERR_AFTER_S):
        v = math.nan
        if tf is not None and x_hat is not None and len(t):
            k = int(round((tf + dt - float(t[0])) / p.step_size_s))
            if 0 <= k < len(t) and abs(float(t[k]) - (tf + dt)) < 1e-6:
                v = float(np.linalg.norm(x_hat[k, 6:9] - x_true[k, 6:9]))
        m[name] = v
    return m


def flight_metrics(p: RunParams, t: np.ndarray, x_true: np.ndarray, estimates: dict, stat: np.ndarray,
                   completed: bool, end_reason: str, detection_time_s: Optional[float],
                   detector_reason: str = "", pos_ref: Optional[np.ndarray] = None,
                   monitor: Optional[dict] = None, events: Optional[list] = None,
                   detection_known_s: Optional[float] = None) -> dict:
    """Per-run metrics (flat dict of scalars, NaN for "not applicable").

    Parameters
    ----------
    p : RunParams
    t : ndarray, shape (n,)
        Time [s].
    x_true : ndarray, shape (n, 12)
        Plant state.
    estimates : dict
        ``{"ftcekf": (n, 12), "cekf1": (n, 12) or None, "cekf2": (n, 12) or None}``.
    stat : ndarray, shape (n,)
        Detector statistic (window mean NIS or NL of eq. (47)).
    monitor : dict, optional
        The run's passive monitor detector: ``{"statistic": (n,), "detection_time_s",
        "reason"}``; adds ``monitor_*`` detection metrics and its ROC columns.
        On the same flight, so exact for the monitor as long as the acting detector
        has not switched (after that the vehicle flies on CEKF2; CEKF1, whose
        innovations both detectors test, keeps running either way).
    events : list, optional
        The estimator's events (FTCEKF.events); adds :func:`sensor_metrics`.

    detection_known_s : float, optional
        The flight time at which the gyro fault was declared [s] (LoopResult
        ``extra["detection_known_s"]``); None = ``detection_time_s`` (no latency).
        ``detection_time_s`` is the validity time of the reading that showed it: false alarms
        and detections are told apart on it, ``detection_delay_s`` is on flight time
        (``detection_known_s`` - onset) and ``detection_validity_delay_s`` on validity time.

    The gyro detection columns (``detected``, ``detection_delay_s``, ``false_alarm``,
    ``missed``, ``monitor_*``) are the gyro detector's, as before the every-sensor layer;
    the other sensors' are :func:`sensor_metrics`'s.
    """
    tf = p.fault_time
    planned = p.stop_time_s
    t_end = float(t[-1]) if len(t) else 0.0
    m: dict = {"completed": bool(completed), "end_reason": end_reason, "end_time_s": t_end,
               "fault_time_s_eff": math.nan if tf is None else tf,
               "fault_is_gyro": bool(tf is not None and p.fault_sensor == "gyro")}
    td = detection_time_s
    m["detection_time_s"] = math.nan if td is None else float(td)
    fa = td is not None and (tf is None or td < tf - 1e-9)
    m["false_alarm"] = bool(fa)
    m["detected"] = bool(tf is not None and td is not None and not fa)
    m["missed"] = bool(m["fault_is_gyro"] and td is None)
    tk = td if detection_known_s is None else detection_known_s
    m["detection_delay_s"] = float(tk - tf) if m["detected"] else math.nan
    m["detection_validity_delay_s"] = float(td - tf) if m["detected"] else math.nan
    m["detector_reason"] = detector_reason
    arm = p.arming_delay_s
    exp_end = t_end if tf is None else min(tf, t_end)
    if fa:
        exp_end = min(exp_end, float(td))
    m["exposure_h"] = max(0.0, exp_end - arm) / 3600.0
    # statistic extremes over the armed pre-fault part (for ROC / threshold choice)
    armed = t >= arm - 1e-9
    pre = armed & ((t < tf - 1e-9) if tf is not None else True)
    full = t >= p.window * p.step_size_s - 1e-9 if p.detector_mode == "nis" else True
    sel = stat[pre & full]
    m["stat_max_pre"] = float(sel.max()) if sel.size else math.nan
    m["stat_min_pre"] = float(sel.min()) if sel.size else math.nan
    post = armed & ~pre if tf is not None else np.zeros_like(armed)
    sel = stat[post & (t <= (tf or 0.0) + 1.0 + 1e-9)]
    m["stat_max_post1s"] = float(sel.max()) if sel.size else math.nan
    m["stat_min_post1s"] = float(sel.min()) if sel.size else math.nan
    # attitude RMSE per window and estimator
    masks = _window_masks(t, tf, planned)
    for est in ESTIMATORS:
        x = estimates.get(est)
        err = None if x is None else _wrap(x[:, :3] - x_true[:, :3])
        m[f"{est}_finite"] = bool(x is not None and np.isfinite(x).all())
        for w in WINDOWS:
            mk = masks[w]
            vals = [math.nan] * 3
            if err is not None and mk is not None and t_end >= mk[1] - 1e-9 and mk[0].any():
                e = err[mk[0]]
                vals = [math.degrees(math.sqrt(float(np.mean(e[:, i] ** 2)))) for i in range(3)]
            for a, v in zip(AXES, vals):
                m[f"rmse_{est}_{w}_{a}_deg"] = v
            m[f"rmse_{est}_{w}_mag_deg"] = math.sqrt(sum(v * v for v in vals))
    if pos_ref is not None and len(t):
        sel = t >= 10.0 - 1e-9
        m["pos_rms_m"] = (float(np.sqrt(np.mean(np.sum((x_true[sel, 6:9] - pos_ref[sel]) ** 2, axis=1))))
                          if sel.any() else math.nan)
    m["max_tilt_deg"] = float(np.degrees(np.max(np.abs(x_true[:, :2])))) if len(t) else math.nan
    m.update(roc_columns(p, t, stat))
    if monitor is not None:
        mt = monitor["detection_time_s"]
        mfa = mt is not None and (tf is None or mt < tf - 1e-9)
        m["monitor_detection_time_s"] = math.nan if mt is None else float(mt)
        m["monitor_false_alarm"] = bool(mfa)
        m["monitor_detected"] = bool(tf is not None and mt is not None and not mfa)
        m["monitor_missed"] = bool(m["fault_is_gyro"] and mt is None)
        m["monitor_detection_delay_s"] = float(mt - tf) if m["monitor_detected"] else math.nan
        m["monitor_detector_reason"] = monitor["reason"]
        mend = t_end if tf is None else min(tf, t_end)
        if mfa:
            mend = min(mend, float(mt))
        m["monitor_exposure_h"] = max(0.0, mend - arm) / 3600.0
        m.update(roc_columns(p, t, monitor["statistic"], p.monitor()))
    if events is not None:
        m.update(sensor_metrics(p, t, x_true, estimates.get("ftcekf"), events, completed))
    return m

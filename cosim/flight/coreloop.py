"""The closed loop on the plain-numpy cores, without FMI and without the slave
classes: the fast path for tuning (GWO) and Monte Carlo campaigns.

The stepping is the master's Gauss-Seidel order, step for step: at t_k the
plant integrates [t_k, t_k+h] under u_k, the sensors measure the state at
t_{k+1}, the estimator predicts with u_k and updates with those readings, and
the controller computes u_{k+1} at t_{k+1}.  `tests/test_coreloop.py` checks
that this loop gives the FMU run's numbers.  A :class:`Record` mode says what a
flight keeps: a full trace, the last row only, or just what a tuning cost reads
(:mod:`cosim.studies.tuning`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from typing import Optional

import numpy as np

from controller_fmu.gains import SMCGains, TABLE2
from controller_fmu.reference import HoverReference, Reference, TABLE3_HELIX
from controller_fmu.smc import SMCConfig, SMCController
from estimator_fmu.config import (MONITORED_SENSORS, Q_PRESETS, R_NAMES, DetectorConfig, FaultToleranceConfig,
                                  FilterTuning, resolve_r)
from estimator_fmu.build import build_core
from estimator_fmu.delay import DelayedFusion
from estimator_fmu.ftcekf import FTCEKF
from plant_fmu.airframe import NO_AIRFRAME, Airframe
from plant_fmu.params import QuadrotorParams, TABLE4
from plant_fmu.plant import EndReason, PlantConfig, PlantCore
from sensors_fmu.core import SensorSuite
from sensors_fmu.faults import FaultSpec


@dataclass(frozen=True)
class WindConfig:
    """Earth-frame wind [m/s]: constant + first-order Gauss-Markov gusts per axis."""

    mean_m_s: tuple = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0       # steady-state std of the gust per horizontal axis
    gust_tau_s: float = 2.0           # correlation time of the gusts
    vertical_ratio: float = 0.3       # vertical gust std relative to horizontal

    @property
    def active(self) -> bool:
        return any(v != 0.0 for v in self.mean_m_s) or self.gust_sigma_m_s > 0.0


@dataclass(frozen=True)
class LoopConfig:
    """One closed-loop flight on the cores."""

    stop_time_s: float = 200.0
    step_size_s: float = 0.01
    seed: int = 1
    noise: str = "paper"
    gyro_model: str = "body"
    gps_rate_hz: Optional[float] = None
    faults: tuple = (FaultSpec(),)
    reference: Reference = TABLE3_HELIX
    gains: SMCGains = TABLE2
    smc: SMCConfig = SMCConfig()
    truth_params: QuadrotorParams = TABLE4      # the plant
    model_params: QuadrotorParams = TABLE4      # what estimator and controller believe
    tuning: FilterTuning = FilterTuning()
    detector: DetectorConfig = DetectorConfig()
    monitor: Optional[DetectorConfig] = None    # passive second detector (FTCEKF monitor)
    #: every-sensor monitoring layer (docs/fault-tolerance.md); None = FTCEKF's default
    #: (on with the NIS detector, off in paper mode)
    fault_tolerance: Optional[FaultToleranceConfig] = None
    estimator_mode: str = "ftcekf"              # "cekf1" | "ftcekf"
    feedback: str = "estimate"                  # "estimate" | "truth"
    wind: WindConfig = WindConfig()
    x0: tuple = (0.0,) * 12
    n_substeps: int = 2             # plant RK4 sub-steps (PlantConfig)
    airframe: Airframe = NO_AIRFRAME    # the plant's rotor drag, inflow, lift, motor lag (all off)
    #: latencies [filter periods] the estimator fuses at their time of validity (estimator_fmu.delay)
    latency_imu_steps: int = 0
    latency_gps_steps: int = 0
    #: the delayed-fusion output corrected by the readings ahead of the horizon (estimator_fmu.delay)
    output_correction: bool = False
    #: FTCEKF.fmu parameters by the schema's names (estimator_fmu.options): when given, the estimator
    #: is built from them (estimator_fmu.build.build_core), as the FMU builds it, and the tuning,
    #: detector, monitor, fault_tolerance, latency and output_correction fields above are not used
    estimator_values: Optional[dict] = None


def scenario_loop_config(scn, stop_time_s: Optional[float] = None) -> LoopConfig:
    """The :class:`LoopConfig` of a :class:`cosim.flight.scenarios.Scenario`, flown for
    ``stop_time_s`` [s] (None: the scenario's).

    Supports the scenario fields the core loop has (Gauss-Seidel only) and the
    parameter overrides ``[parameters.SMC]`` (gains, boundary layers, switching)
    and ``[parameters.FTCEKF]`` (q_preset, Q1..Q4, R1..R4, P0, Q2_cekf2, Q2_cekf2_from_s) that tuned files
    use, read the way the FMUs read them; anything else raises ValueError.
    """
    if scn.algorithm != "gauss-seidel":
        raise ValueError(f"scenario {scn.name!r}: algorithm {scn.algorithm!r}: the core loop is Gauss-Seidel")
    params = {k: dict(v) for k, v in scn.parameters.items()}
    smc = params.pop("SMC", {})
    ftc = params.pop("FTCEKF", {})
    if any(params.values()):
        raise ValueError(f"scenario {scn.name!r}: parameter overrides of {sorted(params)} are not "
                         "supported by the core loop")
    bad = set(smc) - {f.name for f in fields(SMCGains)}
    if bad:
        raise ValueError(f"scenario {scn.name!r}: SMC overrides {sorted(bad)} not supported by the core loop")
    gains = replace(TABLE2, **{k: (str(v) if k == "switching" else float(v)) for k, v in smc.items()})
    q_names = ("Q1", "Q2", "Q3", "Q4")
    bad = set(ftc) - {"q_preset", *q_names, "r_preset", "noise_profile", *R_NAMES, "P0", "Q2_cekf2", "Q2_cekf2_from_s"}
    if bad:
        raise ValueError(f"scenario {scn.name!r}: FTCEKF overrides {sorted(bad)} not supported by the core loop")
    preset = ftc.pop("q_preset", scn.q_preset)
    base = FilterTuning()
    if preset == "custom":
        q = {n: float(ftc.pop(n, getattr(base, n))) for n in q_names}
    else:
        q = dict(zip(q_names, Q_PRESETS[preset]))
        given = [n for n in q_names if n in ftc]
        if given:                     # refused by FTCEKF.fmu too: never silently ignored
            raise ValueError(f"scenario {scn.name!r}: {', '.join(given)} given, but Q1..Q4 are used only "
                             f"with q_preset = custom (q_preset = {preset!r})")
    # R1..R4 as FTCEKF.fmu resolves them (estimator_fmu.config.resolve_r)
    r, _ = resolve_r(str(ftc.pop("r_preset", scn.r_preset)), str(ftc.pop("noise_profile", scn.noise_profile)),
                     {n: float(ftc.pop(n)) for n in R_NAMES if n in ftc})
    tuning = FilterTuning(**q, **dict(zip(R_NAMES, r)), **{k: float(v) for k, v in ftc.items()},
                          gyro_model=scn.gyro_model)
    # every [[fault]] table, the whole receiver ("gps") as its gps_pos + gps_vel faults
    faults = tuple(FaultSpec(g.sensor, g.mode, g.axes, float(g.time_s), float(g.magnitude), float(g.probability))
                   for f in scn.faults if f.active for g in f.sensor_faults())
    h = float(scn.step_size_s)
    return LoopConfig(stop_time_s=float(stop_time_s or scn.stop_time_s), step_size_s=h, seed=int(scn.seed),
                      noise=scn.noise_profile, gyro_model=scn.gyro_model, gps_rate_hz=(scn.gps_rate_hz or None),
                      faults=faults, reference=TABLE3_HELIX if scn.trajectory == "helix" else HoverReference(),
                      gains=gains, smc=replace(SMCConfig(), dt_s=h), tuning=tuning,
                      detector=DetectorConfig(mode=scn.detector_mode), estimator_mode=scn.estimator_mode,
                      feedback=scn.feedback)


class Record(Enum):
    """What :func:`simulate` keeps of a flight.  The flight is the same in every mode
    (the same trajectory bit for bit); the less it keeps, the less work per step.

    Attributes
    ----------
    FINAL
        The last row only of the TRACE arrays (hour-long flights: memory stays flat).
    TRACE
        Every row of t, x_true, x_hat, u, ref_pos, fault_flag, active_mode, statistic.
    FILTERS
        TRACE, plus both filters' own estimates, the detector's reason and the
        monitor detector (``LoopResult.extra``, Monte Carlo campaigns).
    TRACKING
        Every row of t, x_true, the controller's set-points att_d and ref_pos, and
        x_hat when the estimate is the feedback.  With truth feedback the sensors
        and the estimator are not flown at all (nothing reads them): x_hat is None
        (the controller's tuning cost).
    ESTIMATION
        TRACKING with the estimator always flown and x_hat always kept, also on
        truth feedback (the filter's tuning cost).
    """

    FINAL = "final"
    TRACE = "trace"
    FILTERS = "filters"
    TRACKING = "tracking"
    ESTIMATION = "estimation"


@dataclass
class LoopResult:
    """Rows k = 0 .. n-1 of a flight at t_k = k step_size_s; which arrays a
    :class:`Record` mode fills, the others are None."""

    t: np.ndarray                 # (n,) s
    x_true: np.ndarray            # (n, 12) [rad, rad/s, m, m/s]
    x_hat: Optional[np.ndarray]   # (n, 12) active estimate (None: estimator not flown)
    u: Optional[np.ndarray]       # (n, 4) [N, N, N, N.m]
    ref_pos: np.ndarray           # (n, 3) m, reference position at t_k
    fault_flag: Optional[np.ndarray]    # (n,) bool
    active_mode: Optional[np.ndarray]   # (n,) int (1: CEKF1, 2: CEKF2)
    statistic: Optional[np.ndarray]     # (n,) detector statistic (0 where not finite)
    completed: bool
    end_reason: str
    detection_time_s: Optional[float]
    extra: dict = field(default_factory=dict)
    att_d: Optional[np.ndarray] = None  # (n, 3) rad: controller's phi_d, theta_d (eq. (6)) and psi_d


_ZERO_WIND = (0.0, 0.0, 0.0)


def _mode(record, record_filters: bool) -> Record:
    """The :class:`Record` of ``simulate``'s arguments: ``record`` a Record or the older
    bool (True = TRACE, False = FINAL); ``record_filters`` turns TRACE into FILTERS
    (and is ignored with FINAL, as it always was)."""
    if record is True or record is Record.TRACE:
        return Record.FILTERS if record_filters else Record.TRACE
    if record is False or record is Record.FINAL:
        return Record.FINAL
    if not isinstance(record, Record):
        raise ValueError(f"record must be a Record or a bool, got {record!r}")
    if record_filters and record is not Record.FILTERS:
        raise ValueError(f"record_filters=True goes with Record.TRACE, not {record}")
    return record


def simulate(cfg: LoopConfig, record: Record | bool = Record.TRACE, record_filters: bool = False) -> LoopResult:
    """Fly ``cfg`` on the cores; returns what ``record`` (a :class:`Record`) keeps.

    ``record=True`` / ``False`` are Record.TRACE / Record.FINAL, and
    ``record_filters=True`` with ``record=True`` is Record.FILTERS: it also keeps
    both filters' own estimates, whichever is active: ``extra["x_cekf1"]``
    (n, 12) and ``extra["x_cekf2"]`` (n, 12), or None in estimator mode "cekf1",
    plus ``extra["detector_reason"]`` (the detector's reason string, "" if no
    fault was declared) and, with a ``cfg.monitor`` detector,
    ``extra["monitor_statistic"]`` (n,), ``extra["monitor_detection_time_s"]``
    and ``extra["monitor_reason"]`` (Monte Carlo campaigns, cosim.studies.campaign);
    ``extra["x_augmented"]`` (n, n - 12): the active filter's augmented states (None for
    12 states; ``extra["augmented_blocks"]`` names their blocks, estimator_fmu.states);
    ``extra["sensor_faults"]`` (n, 4) bool, each monitored sensor's latched fault flag per
    row (columns in ``estimator_fmu.config.MONITORED_SENSORS`` order), and
    ``extra["events"]``, the estimator's events (``{"event": "declared" | "cleared" |
    "handover", "sensor", "time_s", "test"}``, FTCEKF.events).
    ``extra["end_time_s"]`` is the time of the last row [s] in every mode, and
    ``extra["detection_known_s"]`` the flight time [s] at which the gyro fault was declared
    (None if none; with a latency later than ``detection_time_s``, the validity time of the
    reading that showed it, estimator_fmu.delay).  Events carry ``known_s`` likewise.
    """
    mode = _mode(record, record_filters)
    every_row = mode is not Record.FINAL
    setpoints = mode is Record.TRACKING or mode is Record.ESTIMATION
    truth_fb = cfg.feedback == "truth"
    fly_est = not (truth_fb and mode is Record.TRACKING)
    h = cfg.step_size_s
    n_steps = int(round(cfg.stop_time_s / h))
    plant = PlantCore(cfg.truth_params, np.asarray(cfg.x0, float), PlantConfig(n_substeps=cfg.n_substeps),
                      cfg.airframe)
    smc = SMCController(cfg.gains, cfg.model_params, cfg.reference, cfg.smc)
    sensors = est = None
    if fly_est:
        sensors = SensorSuite(cfg.noise, gyro_model=cfg.gyro_model, gps_rate_hz=cfg.gps_rate_hz, dt_s=h,
                              faults=list(cfg.faults), seed=cfg.seed)
        if cfg.estimator_values is not None:
            est = build_core(cfg.estimator_values)
        else:
            est = FTCEKF(cfg.tuning, cfg.detector, cfg.estimator_mode, cfg.model_params, monitor=cfg.monitor,
                         fault_tolerance=cfg.fault_tolerance, noise_profile=cfg.noise)
            if cfg.latency_imu_steps or cfg.latency_gps_steps:
                est = DelayedFusion(est, cfg.latency_imu_steps, cfg.latency_gps_steps, cfg.output_correction)
    wind_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x77696E64]))
    w = cfg.wind
    gust = np.zeros(3)
    if w.gust_sigma_m_s > 0.0:
        a = math.exp(-h / w.gust_tau_s)
        c = math.sqrt(1.0 - a * a) * w.gust_sigma_m_s * np.array([1.0, 1.0, w.vertical_ratio])
    mean = np.asarray(w.mean_m_s, float)
    wind_active = w.active          # (a property: evaluated once, not per step)

    rows = n_steps + 1 if every_row else 1
    xh = np.empty((rows, 12)) if fly_est else None
    xs = refs = us = flags = modes = stats = track = None
    if setpoints:
        track = np.empty((rows, 18))      # x_true, att_d, ref_pos: one row write per step
    else:
        xs = np.empty((rows, 12))
        refs = np.empty((rows, 3))
        us = np.empty((rows, 4))
        flags = np.zeros(rows, bool)
        modes = np.ones(rows, np.int8)
        stats = np.zeros(rows)
    x1 = x2 = mon = mstats = sflags = xa = None
    if mode is Record.FILTERS:
        x1 = np.empty((rows, 12))
        n_aug = est.layout.n - 12
        xa = np.empty((rows, n_aug)) if n_aug else None
        x2 = np.empty((rows, 12)) if est.cekf2 is not None else None
        mon = est.monitor
        mstats = np.zeros(rows) if mon is not None else None
        sflags = np.zeros((rows, len(MONITORED_SENSORS)), bool)
        sensor_fault = est.sensor_fault

    def rec_trace(i, t, s, xh_k):
        xs[i] = s
        xh[i] = xh_k
        us[i] = u
        refs[i] = cfg.reference.evaluate(t)[0]
        flags[i] = est.fault_flag
        modes[i] = est.active_mode
        st = est.statistic
        stats[i] = st if math.isfinite(st) else 0.0
        if x1 is not None:
            x1[i] = est.cekf1.x[:12]
            if x2 is not None:
                x2[i] = est.cekf2.x[:12]
            if xa is not None:
                xa[i] = est.active.x[12:]
            if mon is not None:
                ms = mon.statistic
                mstats[i] = ms if math.isfinite(ms) else 0.0
            sflags[i] = [sensor_fault(sn) for sn in MONITORED_SENSORS]

    completed, reason, last = True, "completed", 0
    step_plant, step_smc, no_end = plant.step, smc.step_tuple, EndReason.NONE
    s, xh_k, u = plant.state, None, None         # u: u_k, from the controller at row k
    # row k at t_k = k h, in the module doc's order; at k = 0 the plant and the estimator
    # do not step (the sensors measure x0, the estimator outputs X0, the controller computes u0)
    for k in range(n_steps + 1):
        t = k * h
        if k:
            wind = _ZERO_WIND
            if wind_active:
                if w.gust_sigma_m_s > 0.0:
                    gust = a * gust + c * wind_rng.standard_normal(3)
                wind = tuple((mean + gust).tolist())
            r = step_plant(u, h, wind)
            if r is not no_end:
                completed, reason = False, f"Quadrotor: t = {t:.6g} s: {r.value} ({plant.end_detail})"
                break
            s = plant.state
        if fly_est:
            sensors.measure(s, k)
            if k:
                try:
                    est.step(sensors.mag, sensors.gyro, sensors.gps_pos, sensors.gps_vel, sensors.gps_new, u, h)
                except ValueError as exc:
                    completed, reason = False, f"FTCEKF: t = {t:.6g} s: {exc}"
                    break
                if not est.finite:
                    completed, reason = False, f"FTCEKF: t = {t:.6g} s: estimate became non-finite"
                    break
            xh_k = est.x_hat
        u, _ = step_smc(s if truth_fb else xh_k.tolist(), t)
        last = k
        if setpoints:
            track[k] = s + (smc.phi_d_rad, smc.theta_d_rad, smc.psi_d_rad) + smc.pos_d_m
            if xh is not None:
                xh[k] = xh_k
        elif every_row:
            rec_trace(k, t, s, xh_k)
    end_time_s = last * h
    if every_row:
        n = last + 1
        t_arr = np.arange(n) * h            # = k * h of the loop, bit for bit
    else:
        n = 1
        t_arr = np.array([end_time_s])
        rec_trace(0, end_time_s, plant.state, est.x_hat)
    cut = lambda a: None if a is None else a[:n]   # noqa: E731
    ad = None
    if setpoints:
        xs, ad, refs = (np.ascontiguousarray(track[:n, j:j + m]) for j, m in ((0, 12), (12, 3), (15, 3)))
    extra = {"end_time_s": end_time_s,
             "detection_known_s": None if est is None else est.detection_known_s}
    if mode is Record.FILTERS:
        extra["x_cekf1"] = x1[:n]
        extra["x_cekf2"] = cut(x2)
        extra["x_augmented"] = cut(xa)
        extra["augmented_blocks"] = est.layout.blocks()
        extra["detector_reason"] = est.detector.reason
        extra["sensor_faults"] = sflags[:n]
        extra["events"] = [dict(e) for e in est.events]
        if mon is not None:
            extra["monitor_statistic"] = mstats[:n]
            extra["monitor_detection_time_s"] = mon.detection_time_s
            extra["monitor_reason"] = mon.reason
    return LoopResult(t_arr, xs[:n], cut(xh), cut(us), refs[:n], cut(flags), cut(modes), cut(stats),
                      completed, reason, None if est is None else est.detection_time_s, extra, cut(ad))

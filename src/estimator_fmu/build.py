"""From the option schema's values to the estimator core: the one place where FTCEKF.fmu's
parameters (estimator_fmu.options, by their FMU names) become the core's configuration
(FilterTuning, DetectorConfig, FaultToleranceConfig, QuadrotorParams, the delayed fusion).

The FMU adapter (estimator_fmu.slave) calls :func:`build_core` with its parameters after the
preset has been applied; a host-free user (a script, the core loop) may call it with any
subset, the rest at their start values.  Every error is a :class:`BuildError` (a ValueError)
whose message starts with the parameter's name.  This module imports neither pythonfmu nor fmpy.
"""
from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Mapping

from estimator_fmu.config import (DETECTOR_MODES, GYRO_MODELS, PAPER_W_SOURCES, PROCESS_AIRFRAME, Q_PRESETS,
                                  R_NAMES, SCENARIOS, ConfigError, DetectorConfig, FaultToleranceConfig,
                                  FilterTuning, SensorTestConfig, resolve_r)
from estimator_fmu.delay import MAX_LATENCY_STEPS, DelayedFusion
from estimator_fmu.ftcekf import FTCEKF as FTCEKFCore
from estimator_fmu.options import AUG_PARAMS as _AUG_PARAMS, BY_NAME, SENSOR_PARAMS as _SENSOR_PARAMS, START_VALUES
from plant_fmu.params import STATE_NAMES, QuadrotorParams

_Q_CHOICES = tuple(Q_PRESETS) + ("custom",)
_FT_MODES = ("auto", "on", "off")
_TUNING = FilterTuning()

#: FMU variable of each configuration field whose name differs.
_FIELD_TO_VARIABLE = {"mode": "detector_mode", "scenario": "mode", "lsb": "lsb_gyro_rad_s",
                      "calibration_spread": "nis_calibration_spread",
                      "noise_std": "noise_std_gyro_rad_s", "calibration_s": "nis_calibration_s",
                      "saturation": "saturation_gyro_rad_s"}
#: the same for the tests of mag, gps_pos, gps_vel (None: <field>_<sensor>)
_SENSOR_FIELD_TO_VARIABLE = {"readmit_s": "readmit_{}_s", "lsb": "lsb_{}_uT", "noise_std": "noise_std_{}_uT",
                             "calibration_s": "nis_calibration_s", "stuck_pfa": "stuck_pfa",
                             "calibration_spread": "nis_calibration_spread", "gross_factor": "nis_gross_factor"}
_FIELD_TO_VARIABLE.update({f"X0[{i}]": f"{n}0_hat" for i, n in enumerate(STATE_NAMES)})


class BuildError(ValueError):
    """A parameter value the estimator cannot be built with; the message names it."""


def _auto(v) -> float | None:
    """A parameter whose -1 means "from the sensor profile" (None in the configuration)."""
    v = float(v)
    return None if v == -1.0 else v


def check_ranges(values, names=None) -> None:
    """Every Real and Integer parameter (or those in ``names``) finite and inside its declared
    [min, max] (estimator_fmu.options); raises BuildError naming the variable and the range."""
    for name, opt in BY_NAME.items():
        if names is not None and name not in names:
            continue
        v = getattr(values, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        lo, hi = opt.min, opt.max
        if math.isfinite(v) and (lo is None or v >= lo) and (hi is None or v <= hi):
            continue
        rng = (f" in [{lo!r}, {hi!r}]" if lo is not None and hi is not None else
               f" >= {lo!r}" if lo is not None else f" <= {hi!r}" if hi is not None else "")
        unit = f" [{opt.unit}]" if opt.unit and opt.unit != "1" else ""
        kind = "an integer" if isinstance(v, int) else "a finite number"
        raise BuildError(f"{name} = {v!r}: must be {kind}{rng}{unit}")


def build_core(values: Mapping[str, Any]):
    """FTCEKF core of the parameter ``values`` (every option of the schema, by its FMU name):
    :class:`estimator_fmu.ftcekf.FTCEKF`, wrapped in :class:`estimator_fmu.delay.DelayedFusion`
    with a latency.  Raises :class:`BuildError` naming the parameter."""
    self = SimpleNamespace(**{**START_VALUES, **values})
    # before the core allocates the window and history buffers
    check_ranges(self, ("window", "window_mag", "window_gps_pos", "window_gps_vel", "history_s",
                          "latency_imu_steps", "latency_gps_steps"))
    for name in ("m", "Ix", "Iy", "Iz"):
        v = float(getattr(self, name))
        if not (math.isfinite(v) and v > 0.0):
            raise BuildError(f"{name} = {v!r}: must be finite and > 0")
    drag = float(self.drag)
    if not (math.isfinite(drag) and drag >= 0.0):
        raise BuildError(f"drag = {drag!r}: must be finite and >= 0 (a factor, 1 = Table 4)")
    ts = float(self.step_size_s)
    if not (math.isfinite(ts) and ts > 0.0):
        raise BuildError(f"step_size_s = {ts!r}: must be finite and > 0 s")
    for name, allowed in (("mode", SCENARIOS), ("q_preset", _Q_CHOICES), ("gyro_model", GYRO_MODELS),
                          ("fault_tolerance", _FT_MODES),
                          ("detector_mode", DETECTOR_MODES), ("paper_w_source", PAPER_W_SOURCES)):
        if getattr(self, name) not in allowed:
            raise BuildError(f"{name} = {getattr(self, name)!r}: must be one of {', '.join(allowed)}")
    if self.q_preset != "custom":
        # Q1..Q4 are used only with q_preset = custom: a value set beside a preset would be
        # ignored without a word, so it is refused (a value equal to its start value cannot
        # be told from an untouched one and passes)
        moved = [n for n in ("Q1", "Q2", "Q3", "Q4") if float(getattr(self, n)) != getattr(_TUNING, n)
                 and math.isfinite(float(getattr(self, n))) and float(getattr(self, n)) >= 0.0]
        # (an invalid value is reported with its range by check_declared below, as before)
        if moved:
            raise BuildError(f"{', '.join(f'{n} = {float(getattr(self, n))!r}' for n in moved)}: "
                             f"Q1..Q4 are used only with q_preset = custom, but q_preset = "
                             f"{self.q_preset!r} (Table 5's values); set q_preset = custom to fly them")
    try:
        params = QuadrotorParams(m=float(self.m), Ix=float(self.Ix), Iy=float(self.Iy),
                                 Iz=float(self.Iz)).scaled(drag=drag)
        q = (tuple(float(getattr(self, n)) for n in ("Q1", "Q2", "Q3", "Q4"))
             if self.q_preset == "custom" else Q_PRESETS[self.q_preset])
        # resolve_r counts an Ri as set when it differs from Table 5's (the start value), refuses
        # it beside table5 / matched; FilterTuning checks the values
        given = {n: float(getattr(self, n)) for n in R_NAMES}
        # the GPS latency beyond the magnetometer's and gyro's is the receiver's own (in a
        # Jacobi host both carry the co-simulation's lag on top)
        fused = max(0, int(self.latency_gps_steps) - int(self.latency_imu_steps)) * float(self.step_size_s)
        r, _r_from = resolve_r(self.r_preset, self.noise_profile, given, gps_latency_fused_s=fused,
                               gyro_bias_states=bool(self.gyro_bias_states),
                               mag_bias_states=bool(self.mag_bias_states),
                               gyro_scale_states=bool(self.gyro_scale_states))
        aug = {"bias_learning_start_s": float(self.bias_learning_start_s), "Q2_cekf2": float(self.Q2_cekf2),
               "Q2_cekf2_from_s": float(self.Q2_cekf2_from_s),
               "torque_gain_lookback_s": float(self.torque_gain_lookback_s),
               "torque_gain_all_terms": bool(self.torque_gain_all_terms),
               "gust_state_tau_s": float(self.gust_state_tau_s)}
        aug.update({n: float(getattr(self, n)) for n in PROCESS_AIRFRAME})
        for switch, _words, blocks in _AUG_PARAMS:
            aug[switch] = bool(getattr(self, switch))
            for qn, pn, _unit, _what, _kind in blocks:
                aug[qn], aug[pn] = float(getattr(self, qn)), float(getattr(self, pn))
        tuning = FilterTuning(Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3], R1=r[0], R2=r[1], R3=r[2], R4=r[3],
                              X0=tuple(float(getattr(self, n + "0_hat")) for n in STATE_NAMES),
                              P0=float(self.P0), gyro_model=self.gyro_model, **aug)
        detector = DetectorConfig(mode=self.detector_mode, window=int(self.window),
                                  pfa_upper=float(self.pfa_upper), pfa_lower=float(self.pfa_lower),
                                  stuck_count=int(self.stuck_count), persistence=int(self.persistence),
                                  arming_delay_s=float(self.arming_delay_s), rho=float(self.rho),
                                  lsb=_auto(self.lsb_gyro_rad_s), noise_std=_auto(self.noise_std_gyro_rad_s),
                                  stuck_pfa=float(self.stuck_pfa), calibration_s=_auto(self.nis_calibration_s),
                                  saturation=_auto(self.saturation_gyro_rad_s),
                                  calibration_spread=bool(self.nis_calibration_spread),
                                  mu=float(self.mu), paper_w_source=self.paper_w_source)
        ft = fault_tolerance_config(self)
        core = FTCEKFCore(tuning, detector, self.mode, params, fault_tolerance=ft,
                          noise_profile=self.noise_profile)
        li, lg = int(self.latency_imu_steps), int(self.latency_gps_steps)
        if li or lg:
            if li < 0 or lg < 0 or max(li, lg) > MAX_LATENCY_STEPS:
                raise BuildError(f"latency_imu_steps = {li}, latency_gps_steps = {lg}: each must be in "
                                 f"[0, {MAX_LATENCY_STEPS}]")
            core = DelayedFusion(core, li, lg, bool(self.output_correction))
    except ConfigError as exc:
        var = _FIELD_TO_VARIABLE.get(exc.field, exc.field)
        raise BuildError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc
    except ValueError as exc:
        raise BuildError(f"parameter: {exc}") from exc
    # the parameters the configuration did not use (Q1..Q4 with a preset) must be valid too
    check_ranges(self)
    return core

def fault_tolerance_config(self) -> FaultToleranceConfig:
    """The every-sensor layer of the values ``self`` (a namespace of the parameters)."""
    if self.fault_tolerance not in _FT_MODES:
        raise BuildError(f"fault_tolerance = {self.fault_tolerance!r}: must be one of {', '.join(_FT_MODES)}")
    tests = {}
    for sn in ("mag", "gps_pos", "gps_vel"):
        kw = {"enabled": bool(getattr(self, f"monitor_{sn}")), "stuck_pfa": float(self.stuck_pfa),
              "calibration_s": _auto(self.nis_calibration_s),
              "calibration_spread": bool(self.nis_calibration_spread),
              "gross_factor": float(self.nis_gross_factor)}
        if sn == "mag":
            kw.update(lsb=_auto(self.lsb_mag_uT), noise_std=_auto(self.noise_std_mag_uT))
        for suffix, kind, _unit, _desc in _SENSOR_PARAMS:
            name = f"{suffix}_{sn}" if suffix != "readmit_s" else f"readmit_{sn}_s"
            v = getattr(self, name)
            kw[suffix] = int(v) if kind == "integer" else float(v)
        try:
            tests[sn] = SensorTestConfig(**kw)
        except ConfigError as exc:
            var = _SENSOR_FIELD_TO_VARIABLE.get(exc.field, "{}_" + sn).format(
                sn if exc.field in _SENSOR_FIELD_TO_VARIABLE else exc.field)
            raise BuildError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc
    enabled = {"auto": None, "on": True, "off": False}[self.fault_tolerance]
    try:
        return FaultToleranceConfig(enabled=enabled, gyro=bool(self.monitor_gyro),
                                    gyro_readmit_s=float(self.readmit_gyro_s), history_s=float(self.history_s),
                                    dr_q3=float(self.dr_q3), dr_q4=float(self.dr_q4),
                                    keep_last_attitude=bool(self.keep_last_attitude),
                                    handover_state=bool(self.handover_state),
                                    track_torque_gain=bool(self.track_torque_gain),
                                    gyro_onset_lookback=bool(self.gyro_onset_lookback), **tests)
    except ConfigError as exc:
        var = {"gyro_readmit_s": "readmit_gyro_s"}.get(exc.field, exc.field)
        raise BuildError(f"{var}: {str(exc).split(': ', 1)[1]}") from exc

"""Named presets of the estimator's options (estimator_fmu.options): ``paper`` is every start
value (the paper's scheme bit for bit); ``robust`` is what the real-sensor and mismatch campaigns
found (docs/campaign-results.md), its entries that depend on the sensors or the vehicle derived
from the other parameters (:func:`preset_values`): the GPS latency from the sensor profile, the
wind and gust states only where the process model has rotor drag.  Also the variable table of
docs/estimator-fmu.md (:func:`options_markdown`), which shows both.

This module imports neither pythonfmu nor fmpy.
"""
from __future__ import annotations

from typing import Any

from estimator_fmu.config import PROCESS_AIRFRAME, PROFILE_CALIBRATION_S, Q_PRESETS
from estimator_fmu.delay import MAX_LATENCY_STEPS
from estimator_fmu.options import OPTIONS, OPTIONS_ORDER, PRESET_NAMES, START_VALUES
from sensors_fmu.models import NOISE_PROFILES


# ------------------------------------------------------------------------------- presets
#: The ``robust`` preset's fixed entries (FMU names).  What the real-sensor campaigns found
#: (docs/campaign-results.md): every sensor monitored, the magnetometer kept as the last attitude
#: sensor, the process noise of the realistic receiver's position and velocity, gyro and
#: magnetometer bias states, torque-gain states on every inverse-inertia term, a force-gain
#: state, CEKF2 restarted from CEKF1's state from before the gyro's faulty readings and following
#: its torque gains, gross errors declared at once, a per-sample GPS position test (its error is
#: correlated over far more than a window), NIS tests calibrated after arming with the
#: window-spread fit, and CEKF2's own rate noise Q2 / 100.
ROBUST_FIXED: dict[str, Any] = {
    "fault_tolerance": "on",
    "keep_last_attitude": True,
    "q_preset": "custom", "Q1": Q_PRESETS["not_optimized"][0], "Q2": Q_PRESETS["not_optimized"][1],
    "Q3": 1.0e-5, "Q4": 1.0e-4,
    "gyro_bias_states": True,
    "mag_bias_states": True,
    "torque_gain_states": True,
    "torque_gain_all_terms": True,
    "force_gain_states": True,
    "handover_state": True,
    "track_torque_gain": True,
    "gyro_onset_lookback": True,
    "nis_gross_factor": 10.0,
    "window_gps_pos": 1,
    "bias_learning_start_s": 1.0,
    "Q2_cekf2": Q_PRESETS["not_optimized"][1] / 100.0,
    "nis_calibration_s": PROFILE_CALIBRATION_S,
    "nis_calibration_spread": True,
}
#: entries that go together: taken from the preset only while every one of them is at its start
#: value (a user who sets q_preset chooses Q1..Q4 with it)
PRESET_GROUPS: tuple[tuple[str, ...], ...] = (("q_preset", "Q1", "Q2", "Q3", "Q4"),)
#: the ``robust`` entries derived from other parameters (:func:`preset_values`)
ROBUST_DERIVED = ("latency_gps_steps", "wind_states", "gust_states")


def resolve_preset(preset: str) -> str:
    """``auto`` -> ``robust`` (FTCEKF.fmu in a host that sets nothing); ``paper`` and ``robust``
    as they are; anything else a ValueError naming the allowed values."""
    if preset not in PRESET_NAMES:
        raise ValueError(f"preset = {preset!r}: must be one of {', '.join(PRESET_NAMES)}")
    return "robust" if preset == "auto" else preset


def gps_latency_steps(noise_profile: str, step_size_s: float) -> int:
    """The GPS receiver's own latency of the sensor profile in filter periods (0 for a profile
    without one, or an unknown profile name)."""
    p = NOISE_PROFILES.get(noise_profile)
    lat = float(getattr(p, "gps_latency_s", 0.0)) if p is not None else 0.0
    return int(round(lat / float(step_size_s))) if lat > 0.0 else 0


def preset_values(preset: str, given: dict[str, Any],
                  explicit: "set[str] | frozenset[str]" = frozenset()) -> tuple[dict[str, Any], list[str]]:
    """The values of ``preset`` for the parameters ``given`` (name -> value, every option or a
    part; the missing ones at their start values), and notes on entries left out.

    A parameter in ``explicit`` (written by the host), or whose given value differs from its start
    value, keeps it (it was set); the others take the preset's entry.  ``robust`` derives: latency_gps_steps = the profile's GPS
    latency in periods plus latency_imu_steps (a Jacobi host's lag is on both); wind_states and
    gust_states only with process_rotor_drag_kd > 0 (the drag acts on the wind; without it they
    are left off, with a note).  Returns (changes, notes): changes = name -> new value for the
    parameters the preset moves."""
    name = resolve_preset(preset)
    if name == "paper":
        return {}, []
    cur = {**START_VALUES, **given}
    is_start = {n: cur[n] == START_VALUES[n] and n not in explicit for n in START_VALUES}
    entries = dict(ROBUST_FIXED)
    notes: list[str] = []
    ts = float(cur["step_size_s"]) if float(cur["step_size_s"]) > 0.0 else 0.01
    lat = gps_latency_steps(str(cur["noise_profile"]), ts)
    if lat:
        entries["latency_gps_steps"] = min(MAX_LATENCY_STEPS, lat + int(cur["latency_imu_steps"]))
    if float(cur["process_rotor_drag_kd"]) > 0.0:
        entries.update(wind_states=True, gust_states=True)
    elif is_start["wind_states"] and is_start["gust_states"]:
        notes.append("robust: wind_states and gust_states left off (process_rotor_drag_kd = 0: the process "
                     "model has no rotor drag for the wind to act on)")
    changes: dict[str, Any] = {}
    grouped = {n for g in PRESET_GROUPS for n in g}
    for group in PRESET_GROUPS:
        if all(is_start[n] for n in group):
            changes.update({n: entries[n] for n in group if n in entries and entries[n] != cur[n]})
    for n, v in entries.items():
        if n not in grouped and is_start[n] and v != cur[n]:
            changes[n] = v
    return changes, notes


#: parameters that describe the vehicle, the sensors and the host rather than choose the estimator:
#: the context a preset derives from, never listed as a difference from it
CONTEXT = ("preset", "mode", "noise_profile", "step_size_s", "latency_imu_steps", "gyro_model", "detector_mode",
           "m", "Ix", "Iy", "Iz", "drag") + PROCESS_AIRFRAME


def effective_values(preset: str, given: dict[str, Any]) -> dict[str, Any]:
    """Every parameter's value as the estimator flies it when a host writes ``given`` (each of
    them explicit, as the project's master writes a scenario's parameters): the start values,
    ``given`` over them, and the preset's entries over the others."""
    changes, _notes = preset_values(preset, given, explicit=set(given))
    return {**START_VALUES, **given, **changes, "preset": preset}


def preset_overrides(preset: str, given: dict[str, Any]) -> dict[str, Any]:
    """The parameters ``given`` sets to a value other than the one ``preset`` gives them in the
    same context (:data:`CONTEXT`: the vehicle, the sensor profile, the host's latency): what a
    summary lists beside the preset's name."""
    ctx = {k: v for k, v in given.items() if k in CONTEXT}
    ref = effective_values(preset, ctx)
    eff = effective_values(preset, given)
    return {n: eff[n] for n in OPTIONS_ORDER if n not in CONTEXT and eff[n] != ref[n]}


def options_markdown() -> str:
    """The variable table of docs/estimator-fmu.md: every parameter with its type, unit, range,
    start value, when it acts and its description, and the robust preset's entry."""
    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return f"{v:.6g}"
        return f"`{v}`" if isinstance(v, str) else str(v)

    rows = ["| parameter | type | unit | range | start (paper) | robust | acts when | description |",
            "|---|---|---|---|---|---|---|---|"]
    robust = {**ROBUST_FIXED, "latency_gps_steps": "the profile's GPS latency",
              "wind_states": "true with rotor drag", "gust_states": "true with rotor drag"}
    for o in OPTIONS:
        rng = ("" if o.min is None and o.max is None else
               f"[{fmt(o.min)}, {fmt(o.max)}]" if o.min is not None and o.max is not None else
               f">= {fmt(o.min)}" if o.min is not None else f"<= {fmt(o.max)}")
        r = robust.get(o.name)
        r = "" if r is None else (r if isinstance(r, str) and o.kind != "string" else fmt(r))
        desc = o.description.replace("|", "\\|")
        rows.append(f"| `{o.name}` | {o.kind} | {o.unit or ''} | {rng} | {fmt(o.start)} | {r} | "
                    f"{o.depends} | {desc} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":      # python -m estimator_fmu.presets > the parameter table of docs/estimator-fmu.md
    print(options_markdown(), end="")

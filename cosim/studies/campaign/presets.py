"""Estimator presets and the option schema's names in campaign specs.

A spec names a preset with ``estimator_preset`` (in ``[fixed]``, ``[grid]`` or a ``[[case]]``):
``paper`` (the default: the spec flies exactly the keys it states, every other at its start
value, as before presets existed, so an old spec and its folder keep their runs and hashes),
``robust`` (estimator_fmu.options.ROBUST_FIXED, with the entries that depend on the run derived
from it), or ``auto`` (paper on the paper noise profile without an airframe, robust otherwise).
The preset fills the keys of each run that the spec does not set; what it fills is an ordinary
:class:`cosim.studies.campaign.params.RunParams` value, so a robust run is the same run (and
hash) as one that states those keys by hand.

Keys are the FTCEKF.fmu option names where a campaign key has one (:data:`ALIASES`); the old
spellings stay readable and print a one-line note naming the new key.  Every other option of the
schema is a key too, by its FMU name (``history_s``, ``readmit_mag_s``, ``psi0_hat`` ...): a run
carries them in ``RunParams.estimator_options`` and both paths fly them (the core loop builds
its estimator from the schema's values then, as the FMU does).
"""
from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

from estimator_fmu.options import BY_NAME, PRESET_NAMES
from estimator_fmu.presets import ROBUST_FIXED, gps_latency_steps

#: the schema's (FTCEKF.fmu's) name -> the RunParams field that carries it
ALIASES: dict[str, str] = {"nis_gross_factor": "ft_gross_factor", "window_gps_pos": "ft_window_gps_pos"}
#: old campaign spelling -> the new key
OLD_KEYS: dict[str, str] = {v: k for k, v in ALIASES.items()}
PRESET_KEY = "estimator_preset"
DEFAULT_PRESET = "paper"

#: ROBUST_FIXED's entries as campaign keys: FMU name -> (RunParams field, value or None = the
#: campaign default already gives it)
_ROBUST_CAMPAIGN: dict[str, tuple[str, Any]] = {
    "fault_tolerance": ("fault_tolerance", "on"),
    "keep_last_attitude": ("keep_last_attitude", True),
    "q_preset": ("q_preset", None),        # custom in the FMU = the Q given over not_optimized's here
    "Q1": ("Q1", None), "Q2": ("Q2", None),  # not_optimized's, the campaign's Q1 = Q2 = None
    "Q3": ("Q3", ROBUST_FIXED["Q3"]), "Q4": ("Q4", ROBUST_FIXED["Q4"]),
    "gyro_bias_states": ("gyro_bias_states", True),
    "mag_bias_states": ("mag_bias_states", True),
    "torque_gain_states": ("torque_gain_states", True),
    "torque_gain_all_terms": ("torque_gain_all_terms", True),
    "force_gain_states": ("force_gain_states", True),
    "handover_state": ("handover_state", True),
    "track_torque_gain": ("track_torque_gain", True),
    "gyro_onset_lookback": ("gyro_onset_lookback", True),
    "nis_gross_factor": ("ft_gross_factor", ROBUST_FIXED["nis_gross_factor"]),
    "window_gps_pos": ("ft_window_gps_pos", ROBUST_FIXED["window_gps_pos"]),
    "bias_learning_start_s": ("bias_learning_start_s", ROBUST_FIXED["bias_learning_start_s"]),
    "Q2_cekf2": ("Q2_cekf2", ROBUST_FIXED["Q2_cekf2"]),
    "nis_calibration_s": ("nis_calibration_s", None),    # derived below (-1 = 20 s off the paper profile)
    "nis_calibration_spread": ("nis_calibration_spread", True),
}
_Q_GROUP = ("q_preset", "Q1", "Q2", "Q3", "Q4")


def canonical_key(key: str, where: str, note=None) -> str:
    """The RunParams field of spec key ``key``: a schema name through :data:`ALIASES`, an old
    spelling with a one-line note on ``note`` (default: standard error)."""
    if key in OWNED_ELSEWHERE:
        from cosim.studies.campaign.params import SpecError
        raise SpecError(f"{where}: {key!r} is the campaign key {OWNED_ELSEWHERE[key]!r}")
    if key == "estimator_options":
        from cosim.studies.campaign.params import SpecError
        raise SpecError(f"{where}: name the estimator options themselves, by their FTCEKF.fmu names")
    if key in ALIASES:
        return ALIASES[key]
    if key in OLD_KEYS:
        print(f"{where}: key {key!r} is now {OLD_KEYS[key]!r} (read as it)", file=note or sys.stderr)
    return key


def check_preset(value: Any, where: str) -> str:
    from cosim.studies.campaign.params import SpecError
    if value not in PRESET_NAMES:
        raise SpecError(f"{where}: {PRESET_KEY} = {value!r}, allowed: {', '.join(PRESET_NAMES)}")
    return value


def resolve_campaign_preset(preset: str, values: dict) -> str:
    """``auto`` -> paper on the paper noise profile with no airframe, robust otherwise."""
    if preset != "auto":
        return preset
    from cosim.studies.campaign.params import make_params
    p = make_params({k: v for k, v in values.items()})
    return "paper" if p.noise == "paper" and not p.airframe_config().active else "robust"


def preset_fill(preset: str, values: dict) -> dict:
    """The RunParams values ``preset`` adds to one run's ``values`` (the keys the spec set):
    its entries for every key not in ``values``, the run-dependent ones derived from the run:
    the GPS latency from the noise profile, the process model's airframe (and the wind and gust
    states, which need its rotor drag) and the SMC's motor lag from the true airframe, the NIS
    calibration on the paper profile too."""
    preset = resolve_campaign_preset(preset, values)
    if preset == "paper":
        return {}
    from cosim.studies.campaign.params import _DEFAULTS
    run = replace(_DEFAULTS, **values)
    fill: dict[str, Any] = {}
    q_given = any(k in values for k in _Q_GROUP)
    for fmu_name, (key, v) in _ROBUST_CAMPAIGN.items():
        if v is None or key in values or (fmu_name in _Q_GROUP and q_given):
            continue
        fill[key] = v
    if "nis_calibration_s" not in values and run.noise == "paper":
        fill["nis_calibration_s"] = ROBUST_FIXED["nis_calibration_s"]
    lat = gps_latency_steps(run.noise, run.step_size_s)
    if lat and "latency_gps_steps" not in values:
        fill["latency_gps_steps"] = lat
    af = run.airframe_config()
    if af.active:
        if "estimator_airframe" not in values:
            fill["estimator_airframe"] = "nominal"
        nominal_drag = replace(run, drag_factor=1.0).airframe_config().rotor_drag_kd
        if (values.get("estimator_airframe", fill.get("estimator_airframe")) == "nominal" and nominal_drag > 0.0):
            for k in ("wind_states", "gust_states"):
                if k not in values:
                    fill[k] = True
        if af.tau_motor_s > 0.0 and "smc_motor_lag_s" not in values:
            fill["smc_motor_lag_s"] = -1.0
    return fill


def covered_fmu_entries() -> set[str]:
    """The ROBUST_FIXED entries this module carries into campaigns (a test checks: all of them)."""
    return set(_ROBUST_CAMPAIGN)


#: schema options whose campaign key is another one (the campaign owns them under that name)
OWNED_ELSEWHERE: dict[str, str] = {"preset": PRESET_KEY, "noise_profile": "noise", "mode": "estimator_mode"}


def schema_only(key: str) -> bool:
    """True for an FTCEKF.fmu option that RunParams has no field of (a pass-through key)."""
    from cosim.studies.campaign.params import PARAM_FIELDS
    return key in BY_NAME and key not in PARAM_FIELDS and key not in ALIASES and key not in OWNED_ELSEWHERE


def check_schema_option(key: str, value: Any, where: str) -> Any:
    """Validate a pass-through option's value by the schema's type and range (SpecError naming it)."""
    import math
    from cosim.studies.campaign.params import SpecError
    opt = BY_NAME[key]
    kind = opt.python_type()
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(value, bool) != (kind is bool) or not isinstance(value, kind):
        raise SpecError(f"{where}: {key} = {value!r}, expected a {opt.kind} (FTCEKF.fmu's {key})")
    if kind in (int, float):
        if not math.isfinite(value) or (opt.min is not None and value < opt.min) or (
                opt.max is not None and value > opt.max):
            rng = f"[{opt.min}, {opt.max}]" if opt.max is not None else f">= {opt.min}"
            raise SpecError(f"{where}: {key} = {value!r}, must be finite and in {rng}")
    return value


def split_options(values: dict) -> dict:
    """``values`` with its pass-through keys moved into ``estimator_options`` (sorted pairs)."""
    opts = {k: values.pop(k) for k in list(values) if schema_only(k)}
    if opts:
        values["estimator_options"] = tuple(sorted(opts.items()))
    return values

"""The estimator presets on the scenario and campaign paths.

* A scenario's estimator_preset reaches FTCEKF.fmu (auto: paper on the paper profile and plant,
  robust otherwise); with a known airframe the robust estimator takes its coefficients and the
  SMC its motor lag; the Jacobi latency carries the receiver's own on top.
* The robust preset is spec 104's configuration: 104's [fixed] without its estimator keys plus
  estimator_preset = "robust" expands to the very same runs (same parameters, same hashes), and
  the FMU path builds the same estimator as 104's runs.
* Every robust entry reaches the campaign (a test that fails when one is dropped).
* The schema's names are campaign keys; the old spellings still read, with a note.
"""
from __future__ import annotations

import copy
import io
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.flight.scenarios import ScenarioError, load_scenario
from cosim.studies.campaign.params import SpecError
from cosim.studies.campaign.presets import canonical_key, covered_fmu_entries, preset_fill
from cosim.studies.campaign.spec import parse_spec
from estimator_fmu.delay import JACOBI_LATENCY_STEPS
from estimator_fmu.presets import ROBUST_FIXED
from test_options import fingerprint, make

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
SPEC_104 = """
[campaign]
name = "realistic-nominal-gross-onset"
runs = 20
seed = 66
[fixed]
noise = "realistic"
airframe = "recommended"
duration_s = 200.0
fault_mode = "none"
fault_tolerance = "on"
keep_last_attitude = true
Q3 = 1e-5
Q4 = 1e-4
gyro_bias_states = true
mag_bias_states = true
estimator_airframe = "nominal"
gyro_scale_states = false
torque_gain_states = true
torque_gain_all_terms = true
gust_states = true
force_gain_states = true
handover_state = true
latency_gps_steps = 10
smc_motor_lag_s = -1.0
nis_calibration_spread = true
track_torque_gain = true
ft_gross_factor = 10.0
gyro_onset_lookback = true
wind_states = true
ft_window_gps_pos = 1
bias_learning_start_s = 1.0
Q2_cekf2 = 6.72e-9
[grid]
trajectory = ["helix", "hover", "figure8"]
[random]
helix_radius_m = {uniform = [1.0, 3.0]}
helix_omega_rad_s = {uniform = [0.6283, 1.2566]}
helix_climb_m_s = {uniform = [0.5, 1.5]}
helix_phase_rad = {uniform = [0.0, 6.2832]}
"""
#: what spec 104 states besides the estimator: the sensors, the vehicle, the flight
_NOT_ESTIMATOR = ("noise", "airframe", "duration_s", "fault_mode")


def _robust_104() -> dict:
    raw = tomllib.loads(SPEC_104)
    new = copy.deepcopy(raw)
    new["fixed"] = {k: v for k, v in raw["fixed"].items() if k in _NOT_ESTIMATOR}
    new["fixed"]["estimator_preset"] = "robust"
    return new


# ------------------------------------------------------------------ campaigns
def test_robust_preset_is_spec_104_run_for_run():
    old = parse_spec(tomllib.loads(SPEC_104), "104").expand(20)
    new = parse_spec(_robust_104(), "104 robust").expand(20)
    assert [r.params for r in new] == [r.params for r in old]
    assert [r.params_hash() for r in new] == [r.params_hash() for r in old]
    assert {r.estimator_preset for r in new} == {"robust"} and {r.estimator_preset for r in old} == {"paper"}


def test_every_robust_entry_reaches_the_campaign():
    assert covered_fmu_entries() == set(ROBUST_FIXED), \
        "an entry of the robust preset has no campaign key (cosim/studies/campaign/presets.py)"
    fill = preset_fill("robust", {"noise": "realistic", "airframe": "recommended"})
    for key in ("fault_tolerance", "keep_last_attitude", "Q3", "Q4", "gyro_bias_states", "ft_gross_factor",
                "ft_window_gps_pos", "latency_gps_steps", "estimator_airframe", "wind_states", "gust_states",
                "smc_motor_lag_s"):
        assert key in fill, key


def test_robust_fills_only_what_the_spec_leaves_and_derives_the_rest():
    fill = preset_fill("robust", {"noise": "realistic", "ft_gross_factor": 0.0, "Q1": 1e-9})
    assert "ft_gross_factor" not in fill and "Q3" not in fill       # set / the Q group chosen by the spec
    assert fill["latency_gps_steps"] == 10 and "wind_states" not in fill   # no airframe: no drag, no wind states
    paper_profile = preset_fill("robust", {"noise": "paper"})
    assert paper_profile["nis_calibration_s"] == ROBUST_FIXED["nis_calibration_s"]
    assert "latency_gps_steps" not in paper_profile
    assert preset_fill("paper", {"noise": "realistic"}) == {}
    assert preset_fill("auto", {"noise": "paper"}) == {}
    assert preset_fill("auto", {"noise": "realistic"}) == preset_fill("robust", {"noise": "realistic"})


def test_a_bad_preset_names_the_key():
    raw = _robust_104()
    raw["fixed"]["estimator_preset"] = "fast"
    with pytest.raises(SpecError, match="estimator_preset = 'fast', allowed: auto, paper, robust"):
        parse_spec(raw, "spec x")


def test_schema_names_are_keys_and_old_spellings_read_with_a_note():
    note = io.StringIO()
    assert canonical_key("nis_gross_factor", "w", note) == "ft_gross_factor"
    assert canonical_key("ft_gross_factor", "spec x: fixed", note) == "ft_gross_factor"
    assert note.getvalue() == "spec x: fixed: key 'ft_gross_factor' is now 'nis_gross_factor' (read as it)\n"
    raw = tomllib.loads(SPEC_104)
    raw["fixed"]["nis_gross_factor"] = raw["fixed"].pop("ft_gross_factor")
    raw["fixed"]["window_gps_pos"] = raw["fixed"].pop("ft_window_gps_pos")
    assert [r.params for r in parse_spec(raw).expand(2)] == [r.params for r in parse_spec(tomllib.loads(SPEC_104)).expand(2)]


# ------------------------------------------------------------------ scenarios
def test_scenario_preset_reaches_the_fmu(tmp_path):
    assert load_scenario("paper-s2").fmu_parameters()["FTCEKF"]["preset"] == "paper"
    # the built-in scenarios name the paper preset, also with the gyro-trusting custom gyro
    assert load_scenario("gyro-trust-s1").resolved_estimator_preset == "paper"
    # a file based on them flies auto unless it names a preset
    f = tmp_path / "mine.toml"
    f.write_text('noise_profile = "realistic"\n')
    assert load_scenario(str(f)).resolved_estimator_preset == "robust"
    f.write_text('noise_profile = "paper"\n')
    assert load_scenario(str(f)).resolved_estimator_preset == "paper"
    realistic = load_scenario("paper-s2", {"noise_profile": "realistic", "estimator_preset": "auto"})
    assert realistic.resolved_estimator_preset == "robust"
    assert realistic.fmu_parameters()["FTCEKF"]["preset"] == "robust"
    forced = load_scenario("paper-s2", {"noise_profile": "realistic", "estimator_preset": "paper"})
    assert forced.fmu_parameters()["FTCEKF"]["preset"] == "paper"
    with pytest.raises(ScenarioError, match="estimator_preset = 'x', allowed: auto, paper, robust"):
        load_scenario("paper-s2", {"estimator_preset": "x"})


def test_scenario_airframe_is_known_to_the_robust_estimator_and_the_smc():
    s = load_scenario("paper-s2", {"noise_profile": "realistic", "airframe": "recommended", "estimator_preset": "auto"})
    p = s.fmu_parameters()
    assert p["Quadrotor"]["rotor_drag_kd"] == 1.19e-4 and p["SMC"]["motor_lag"] == 0.02
    assert p["FTCEKF"]["process_rotor_drag_kd"] == 1.19e-4
    est = make(**p["FTCEKF"])
    assert est.core.core.tuning.wind_states and est.core.latency_gps_steps == 10
    assert s.preset_overrides() == {}
    paper = load_scenario("paper-s2", {"airframe": "recommended", "estimator_preset": "paper"}).fmu_parameters()
    assert "process_rotor_drag_kd" not in paper["FTCEKF"] and "motor_lag" not in paper["SMC"]   # the paper's


def test_scenario_robust_estimator_is_spec_104s():
    run = parse_spec(tomllib.loads(SPEC_104)).expand(1)[0]
    a = run.params.scenario().fmu_parameters()["FTCEKF"]
    b = load_scenario("paper-s2", {"noise_profile": "realistic", "airframe": "recommended", "estimator_preset": "auto"}).fmu_parameters()["FTCEKF"]
    assert fingerprint(make(**{**a, "preset": "paper"})) == fingerprint(make(**b))


def test_jacobi_robust_latency_is_the_receivers_plus_one_period():
    s = load_scenario("paper-s2", {"noise_profile": "realistic", "algorithm": "jacobi", "estimator_preset": "auto"})
    est = s.fmu_parameters()["FTCEKF"]
    j = JACOBI_LATENCY_STEPS
    assert (est["latency_imu_steps"], est["latency_gps_steps"]) == (j, j + 10)
    paper = load_scenario("paper-s2", {"algorithm": "jacobi"}).fmu_parameters()["FTCEKF"]
    assert (paper["latency_imu_steps"], paper["latency_gps_steps"]) == (j, j)


def test_scenario_lists_what_differs_from_its_preset():
    s = load_scenario("paper-s2", {"noise_profile": "realistic", "estimator_preset": "auto",
                                   "parameters": {"FTCEKF": {"window_gps_pos": 3, "noise_profile": "realistic"}}})
    assert s.preset_overrides() == {"window_gps_pos": 3}
    assert load_scenario("cekf2-rate-s2").preset_overrides() == {"Q2_cekf2": 6.72e-9}


# ------------------------------------------------------------------ every option from a campaign
from cosim.studies.campaign.presets import OWNED_ELSEWHERE, schema_only          # noqa: E402
from estimator_fmu.options import OPTIONS, START_VALUES                          # noqa: E402
from test_options import _moved_value                                             # noqa: E402

_SMALL = {"duration_s": 5.0, "fault_mode": "none", "noise": "realistic"}
#: a run on which every option acts: the augmented states on (the rest at their defaults)
_ON = {"gyro_bias_states": True, "mag_bias_states": True, "torque_gain_states": True, "gyro_scale_states": True,
       "disturbance_states": True, "Q2_cekf2": 1e-9, "fault_tolerance": "on", "latency_gps_steps": 3,
       "nis_calibration_s": 20.0}
#: what an option needs beside the run above to act (its dependencies)
_NEEDS = {"gust_states": {"wind_states": True, "estimator_airframe": "nominal", "airframe": "recommended"},
          "wind_states": {"estimator_airframe": "nominal", "airframe": "recommended"},
          "gust_state_tau_s": {"gust_states": True, "wind_states": True, "estimator_airframe": "nominal",
                               "airframe": "recommended"},
          "Q_gust": {"gust_states": True, "wind_states": True, "estimator_airframe": "nominal", "airframe": "recommended"},
          "P0_gust": {"gust_states": True, "wind_states": True, "estimator_airframe": "nominal", "airframe": "recommended"},
          "Q_wind": {"wind_states": True, "estimator_airframe": "nominal", "airframe": "recommended"},
          "P0_wind": {"wind_states": True, "estimator_airframe": "nominal", "airframe": "recommended"},
          "Q_drag": {"drag_state": True, "disturbance_states": False},
          "P0_drag": {"drag_state": True, "disturbance_states": False},
          "drag_state": {"disturbance_states": False},
          "Q_force_gain": {"force_gain_states": True}, "P0_force_gain": {"force_gain_states": True}}


def _run_values(fixed: dict) -> dict:
    p = parse_spec({"campaign": {"name": "t", "runs": 1}, "fixed": {**_SMALL, **fixed}}).expand(1)[0].params
    return {"q_preset": p.q_preset, "r_preset": p.r_preset, "detector_mode": p.detector_mode,
            "gyro_model": p.gyro_model, "step_size_s": p.step_size_s, **p.estimator_parameters()}


def _campaign_move(opt, base: dict):
    v = base.get(opt.name, START_VALUES[opt.name])
    if opt.kind == "boolean":
        return not v
    if opt.name == "r_preset":
        return "table5"                 # the base flies matched R (auto on the realistic profile)
    if opt.name == "q_preset":
        return "optimized"
    if opt.name == "detector_mode":
        return "paper"
    if opt.name == "fault_tolerance":
        return "off"
    if opt.kind == "integer":
        return v + 1
    return _moved_value(opt) if v == START_VALUES[opt.name] else v * 1.5


@pytest.mark.parametrize("opt", [o for o in OPTIONS if o.name not in OWNED_ELSEWHERE], ids=lambda o: o.name)
def test_every_schema_option_is_a_campaign_key_that_reaches_the_estimator(opt):
    """Each FTCEKF.fmu option, set in a spec by its FMU name, changes the estimator parameters the
    run flies (on the FMU path, and on the core loop through the same values when it has no
    RunParams field): fails when an option is dropped or renamed on the way."""
    base_fixed = {**_ON, **_NEEDS.get(opt.name, {})}
    if opt.name in ("Q1", "Q2", "Q3", "Q4"):        # Q given over a preset's: flown as custom Q
        moved = _run_values({**base_fixed, opt.name: 1e-3})
        assert moved["q_preset"] == "custom" and moved[opt.name] == 1e-3
        return
    value = _campaign_move(opt, base_fixed)
    base = _run_values(base_fixed)
    moved = _run_values({**base_fixed, opt.name: value})
    assert moved != base, f"{opt.name} = {value!r} in a spec does not reach the estimator's parameters"
    if schema_only(opt.name):
        assert moved[opt.name] == value


def test_a_pass_through_option_flies_the_same_on_the_core_loop_as_through_the_fmu():
    """A run with an option the campaign has no field of builds its core-loop estimator from the
    schema's values; at the option's start value that estimator is the one the RunParams
    fields build (the same flight, bit for bit)."""
    from cosim.flight.coreloop import Record, simulate
    spec = {"campaign": {"name": "t", "runs": 1},
            "fixed": {"duration_s": 8.0, "fault_time_s": 5.0, "noise": "realistic", "fault_tolerance": "on"}}
    plain = parse_spec(spec).expand(1)[0].params
    spec["fixed"]["history_s"] = START_VALUES["history_s"]
    via_schema = parse_spec(spec).expand(1)[0].params
    assert via_schema.estimator_options == (("history_s", START_VALUES["history_s"]),)
    assert via_schema.loop_config().estimator_values is not None and plain.loop_config().estimator_values is None
    a, b = simulate(plain.loop_config(), Record.TRACE), simulate(via_schema.loop_config(), Record.TRACE)
    assert a.completed and b.completed
    assert np.array_equal(a.x_hat, b.x_hat)


def test_campaign_keys_owned_elsewhere_name_their_key():
    with pytest.raises(SpecError, match="'noise_profile' is the campaign key 'noise'"):
        parse_spec({"campaign": {"name": "t"}, "fixed": {**_SMALL, "noise_profile": "realistic"}})
    with pytest.raises(SpecError, match="history_s = 'x', expected a real"):
        parse_spec({"campaign": {"name": "t"}, "fixed": {**_SMALL, "history_s": "x"}})


def test_campaign_report_names_the_preset_and_what_the_spec_sets_over_it():
    from cosim.studies.campaign.report import _preset_lines
    line = _preset_lines({"fixed": {"estimator_preset": "robust", "nis_gross_factor": 5.0, "noise": "realistic"}})[0]
    assert "`robust`" in line and "`nis_gross_factor` = 5.0" in line and "noise" not in line
    assert "`paper` (the default" in _preset_lines({"fixed": {}})[0]
    assert "grid `paper`, `robust`" in _preset_lines({"grid": {"estimator_preset": ["paper", "robust"]}})[0]

"""Campaign runs with the true plant's airframe effects (RunParams.airframe and its coefficients,
docs/airframe.md): validation, hashing and old folders, what the plant flies, FMU cross-check."""
from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from cosim.flight.coreloop import simulate
from cosim.studies.campaign.params import AIRFRAME_OVERRIDES, make_params, params_hash
from cosim.studies.campaign.runner import execute, verify_fmu
from cosim.studies.campaign.spec import SpecError, parse_spec
from cosim.studies.campaign.store import load_columns
from estimator_fmu.config import FilterTuning
from plant_fmu.airframe import NO_AIRFRAME, RECOMMENDED, Airframe

AF_KEYS = ("airframe",) + AIRFRAME_OVERRIDES
SHORT = {"duration_s": 5.0, "fault_time_s": 4.0, "wind_x_m_s": 1.0}


#: the keys added after the first campaign folders (airframe, augmented filter states)
LATE_KEYS = AF_KEYS + ("gyro_bias_states", "mag_bias_states", "disturbance_states", "drag_state", "keep_last_attitude",
                       "estimator_airframe", "wind_states", "gyro_scale_states", "smc_attitude_k_over_sigma_1_s",
                       "Q_gyro_bias", "Q_mag_bias", "Q_dist_torque",
                       "Q_dist_force", "Q_drag", "Q_wind", "Q_gyro_scale", "bias_learning_start_s", "ft_window_gps_pos",
                       "P0_gyro_scale", "P0_wind", "Q2_cekf2", "Q2_cekf2_from_s", "torque_gain_states", "Q_torque_gain",
                       "P0_torque_gain", "torque_gain_lookback_s", "torque_gain_all_terms", "gust_states", "Q_gust",
                       "P0_gust", "gust_state_tau_s", "force_gain_states", "Q_force_gain", "P0_force_gain",
                       "handover_state", "output_correction", "smc_motor_lag_s", "nis_calibration_spread", "track_torque_gain",
                       "gyro_onset_lookback", "ft_gross_factor", "estimator_options")


def _old_style(d: dict) -> dict:
    """A run's parameters as a campaign folder written before the late keys stores them."""
    return {k: v for k, v in d.items() if k not in LATE_KEYS}


def _old_hash(d: dict) -> str:
    """params_hash as it was before the airframe keys: every key of the stored parameters."""
    return hashlib.sha256(json.dumps(d, sort_keys=True, allow_nan=False).encode()).hexdigest()[:16]


def test_airframe_config_presets_overrides_and_drag_factor():
    assert make_params({}).airframe_config() is NO_AIRFRAME
    assert make_params({"airframe": "recommended"}).airframe_config() == Airframe(**RECOMMENDED)
    # one coefficient over "off": that effect alone
    assert make_params({"tau_motor_s": 0.01}).airframe_config() == Airframe(tau_motor_s=0.01)
    # 0 over "recommended": that effect off, the others the preset's
    a = make_params({"airframe": "recommended", "tau_motor_s": 0.0, "rotor_radius_m": 0.12}).airframe_config()
    assert a == Airframe(**{**RECOMMENDED, "tau_motor_s": 0.0, "rotor_radius_m": 0.12})
    # drag_factor: Table 4's drag and the rotor drag / inflow, not the lift radius nor the lag
    p = make_params({"airframe": "recommended", "drag_factor": 1.1})
    a = p.airframe_config()
    assert a.rotor_drag_kd == RECOMMENDED["rotor_drag_kd"] * 1.1 and a.inflow_kz == RECOMMENDED["inflow_kz"] * 1.1
    assert a.rotor_radius_m == RECOMMENDED["rotor_radius_m"] and a.tau_motor_s == RECOMMENDED["tau_motor_s"]
    assert p.truth_params().Kfdx == pytest.approx(1.1 * make_params({}).truth_params().Kfdx)
    assert p.loop_config().airframe == a
    # the FMU path: Quadrotor.fmu's parameters of the same names; none while off
    quad = p.scenario().fmu_parameters()["Quadrotor"]
    assert {k: quad[k] for k in RECOMMENDED} == {k: getattr(a, k) for k in RECOMMENDED}
    assert not set(RECOMMENDED) & set(make_params({}).scenario().fmu_parameters()["Quadrotor"])


@pytest.mark.parametrize("fixed, words", [
    ({"airframe": "on"}, ["fixed", "airframe = 'on'", "off, recommended"]),
    ({"airframe": True}, ["airframe", "expected a string"]),
    ({"rotor_drag_kd": -0.5}, ["rotor_drag_kd = -0.5", ">= 0", "-1"]),
    ({"tau_motor_s": "fast"}, ["tau_motor_s", "expected a finite number"]),
    ({"inflow_kz": float("inf")}, ["inflow_kz", "finite"]),
])
def test_bad_airframe_values_name_the_key(fixed, words):
    with pytest.raises(SpecError) as exc:
        parse_spec({"fixed": fixed})
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))
    with pytest.raises(SpecError, match="random.rotor_radius_m"):
        parse_spec({"random": {"rotor_radius_m": {"uniform": [-2.0, -1.5]}}}).expand(1)


def test_round_trip_and_hash():
    p = make_params({"airframe": "recommended", "rotor_drag_kd": 2e-4, "tau_motor_s": 0.0, "drag_factor": 0.95})
    d = p.to_dict()
    assert {k: d[k] for k in AF_KEYS} == {"airframe": "recommended", "rotor_drag_kd": 2e-4, "inflow_kz": -1.0,
                                          "rotor_radius_m": -1.0, "tau_motor_s": 0.0}
    q = make_params(json.loads(json.dumps(d)))
    assert q == p and params_hash(q) == params_hash(p)
    # every airframe key enters the hash once it is set
    hashes = {params_hash(make_params({k: v})) for k, v in
              [("airframe", "recommended"), ("rotor_drag_kd", 1e-4), ("inflow_kz", 1e-4),
               ("rotor_radius_m", 0.1), ("tau_motor_s", 0.01), ("rotor_drag_kd", 0.0)]}
    assert len(hashes) == 6 and params_hash(make_params({})) not in hashes
    # at their defaults they are not in it: the hash of a run stored before the keys existed
    off = make_params({"noise": "realistic", "mass_factor": 1.05})
    assert set(AF_KEYS) <= set(off.to_dict())
    assert params_hash(off) == _old_hash(_old_style(off.to_dict()))
    assert make_params(_old_style(off.to_dict())) == off


def test_off_is_the_paper_plant_and_recommended_changes_the_truth():
    base = make_params({**SHORT, "drag_factor": 1.1, "mass_factor": 1.05})
    ref = simulate(replace(base.loop_config(), airframe=NO_AIRFRAME))
    for p in (make_params(_old_style(base.to_dict())),
              make_params({**SHORT, "drag_factor": 1.1, "mass_factor": 1.05, "airframe": "off",
                           **{k: 0.0 for k in AIRFRAME_OVERRIDES}})):
        r = simulate(p.loop_config())
        assert np.array_equal(r.x_true, ref.x_true) and np.array_equal(r.x_hat, ref.x_hat)
    on = simulate(make_params({**SHORT, "drag_factor": 1.1, "mass_factor": 1.05,
                               "airframe": "recommended"}).loop_config())
    assert on.completed and ref.completed
    dv = np.abs(on.x_true[:, 9:12] - ref.x_true[:, 9:12]).max()
    assert dv > 0.05, dv                      # m/s: the rotor drag, lift and lag move the vehicle


def test_old_folder_without_the_keys_resumes_and_loads(tmp_path):
    raw = {"campaign": {"name": "old", "runs": 1, "seed": 2},
           "fixed": {"duration_s": 4.0, "fault_time_s": 3.0}, "grid": {"fault_mode": ["none", "zero"]}}
    spec = parse_spec(raw)
    execute(spec, tmp_path, workers=1, progress=False, echo=lambda s: None)
    for f in (tmp_path / "runs").glob("*.json"):             # as written before the airframe keys
        rec = json.loads(f.read_text())
        rec["params"] = _old_style(rec["params"])
        rec["params_hash"] = _old_hash(rec["params"])
        f.write_text(json.dumps(rec))
    said = []
    execute(spec, tmp_path, workers=1, progress=False, resume=True, echo=said.append)
    assert any("(2 already on disk, 0 to fly)" in s for s in said), said
    cols = load_columns(tmp_path)
    assert len(cols["run_id"]) == 2 and "airframe" not in cols


_AIRFRAME_RUN = {"duration_s": 5.0, "fault_time_s": 4.0, "wind_x_m_s": 1.0, "airframe": "recommended",
                 "rotor_radius_m": 0.12, "drag_factor": 1.05, "mass_factor": 1.03}
#: bias, disturbance and drag states, realistic sensors, the airframe on (no motor lag), the
#: magnetometer kept as the last attitude sensor
_AUGMENTED_RUN = {"duration_s": 8.0, "fault_time_s": 6.0, "noise": "realistic", "fault_tolerance": "on",
                  "airframe": "recommended", "tau_motor_s": 0.0, "gyro_bias_states": True,
                  "mag_bias_states": True, "disturbance_states": True, "drag_state": True, "Q_drag": 2e-6,
                  "keep_last_attitude": True, "Q3": 1e-5, "Q4": 1e-4, "bias_learning_start_s": 4.0}


#: the recommended filter of campaigns 68-70: the whole airframe (motor lag on) in the plant and in
#: the filters' process model, gyro bias and scale, magnetometer bias and wind states, in a wind,
#: with the attitude loops' boundary layers widened
_RECOMMENDED_RUN = {"duration_s": 8.0, "fault_time_s": 6.0, "noise": "realistic", "fault_tolerance": "on",
                    "airframe": "recommended", "estimator_airframe": "nominal", "gyro_bias_states": True,
                    "gyro_scale_states": True, "mag_bias_states": True, "wind_states": True, "wind_x_m_s": 1.0,
                    "keep_last_attitude": True, "Q3": 1e-5, "Q4": 1e-4, "bias_learning_start_s": 4.0,
                    "smc_attitude_k_over_sigma_1_s": 20.0, "ft_window_gps_pos": 1, "smc_motor_lag_s": -1.0}


@pytest.mark.fmu
@pytest.mark.parametrize("fixed", [_AIRFRAME_RUN, _AUGMENTED_RUN, _RECOMMENDED_RUN],
                         ids=["airframe", "augmented-states", "recommended-21-states"])
def test_verify_fmu_bit_identical(tmp_path, fmu_dir, fixed):
    """The four FMUs fly the core path's numbers bit for bit with the airframe on, with every
    augmented filter state on, and with the recommended filter (the airframe in its process model)."""
    spec = parse_spec({"campaign": {"name": "v", "runs": 1, "seed": 4}, "fixed": fixed})
    execute(spec, tmp_path, workers=1, progress=False, echo=lambda s: None)
    v = verify_fmu(spec, tmp_path, 1, fmu_dir, echo=lambda s: None)
    (e,) = v["runs"]
    assert e["fmu_completed"] and e["core_completed"]
    assert e["arrays_bit_identical"] and e["metrics_differing"] == {} and e["campaign_record_differing"] == {}
    assert v["all_identical"]


def test_smc_attitude_boundary_layers_key():
    """smc_attitude_k_over_sigma_1_s sets the three attitude loops' eq. (23) layers (sigma = k / value)
    on both paths; at 50 1/s it is Table 2's controller, and the hash of older runs."""
    from controller_fmu.gains import TABLE2
    assert make_params({}).smc_gains() is TABLE2
    p = make_params({"smc_attitude_k_over_sigma_1_s": 20.0})
    g = p.smc_gains()
    assert (g.sigma_phi, g.sigma_theta, g.sigma_psi) == (TABLE2.k_phi / 20.0, TABLE2.k_theta / 20.0, TABLE2.k_psi / 20.0)
    assert (g.sigma_x, g.lambda_phi) == (TABLE2.sigma_x, TABLE2.lambda_phi)
    assert p.loop_config().gains == g
    smc = p.scenario().parameters["SMC"]
    assert (smc["sigma_phi"], smc["sigma_theta"], smc["sigma_psi"]) == (g.sigma_phi, g.sigma_theta, g.sigma_psi)
    assert "sigma_phi" not in make_params({}).scenario().parameters["SMC"]
    from cosim.studies.campaign.params import check_value
    with pytest.raises(SpecError, match="smc_attitude_k_over_sigma_1_s = 0.0, must be > 0"):
        check_value("smc_attitude_k_over_sigma_1_s", 0.0, "spec [fixed]")


def test_smc_motor_lag_key():
    """smc_motor_lag_s gives the SMC the motors' lag on both paths: -1 = the true airframe's,
    0 = the paper's law (and the hash of older runs); a negative value is refused by name."""
    from cosim.studies.campaign.params import check_value
    assert make_params({}).smc_config().motor_lag_s == 0.0
    assert "motor_lag" not in make_params({}).scenario().parameters["SMC"]
    p = make_params({"airframe": "recommended", "smc_motor_lag_s": -1.0})
    assert p.smc_config().motor_lag_s == RECOMMENDED["tau_motor_s"]
    assert p.loop_config().smc.motor_lag_s == RECOMMENDED["tau_motor_s"]
    assert p.scenario().parameters["SMC"]["motor_lag"] == RECOMMENDED["tau_motor_s"]
    assert make_params({"smc_motor_lag_s": 0.015}).smc_config().motor_lag_s == 0.015
    assert make_params({"smc_motor_lag_s": -1.0}).smc_config().motor_lag_s == 0.0   # airframe off: no lag
    assert params_hash(make_params({})) == params_hash(make_params({"smc_motor_lag_s": 0.0}))
    with pytest.raises(SpecError, match="smc_motor_lag_s = -0.5, must be >= 0 s"):
        check_value("smc_motor_lag_s", -0.5, "spec [fixed]")


def test_gps_position_window_key():
    """ft_window_gps_pos sets the GPS position test's window alone, on both paths (0 = ft_window),
    and is left out of the hash of older runs at 0."""
    p = make_params({"ft_window": 40, "ft_window_gps_pos": 1})
    ft = p.fault_tolerance_config()
    assert (ft.gps_pos.window, ft.mag.window, ft.gps_vel.window) == (1, 40, 40)
    est = p.scenario().parameters["FTCEKF"]
    assert (est["window_gps_pos"], est["window_mag"], est["window_gps_vel"]) == (1, 40, 40)
    d = make_params({"ft_window": 40}).fault_tolerance_config()
    assert d.gps_pos.window == 40
    assert params_hash(make_params({})) == params_hash(make_params({"ft_window_gps_pos": 0}))
    from cosim.studies.campaign.params import check_value
    with pytest.raises(SpecError, match="ft_window_gps_pos = -1, must be an integer >= 0"):
        check_value("ft_window_gps_pos", -1, "spec [fixed]")


def test_initial_variance_keys_of_the_scale_factor_and_wind_states():
    """P0_gyro_scale and P0_wind reach the filters on both paths (the core tuning and FTCEKF.fmu's
    parameters), are refused at <= 0, and are left out of the hash of older runs when unset."""
    d = {"noise": "realistic", "airframe": "recommended", "estimator_airframe": "nominal", "gyro_bias_states": True,
         "gyro_scale_states": True, "wind_states": True}
    p = make_params(dict(d, P0_gyro_scale=3e-4, P0_wind=1.0))
    tun = p.tuning()
    assert (tun.P0_gyro_scale, tun.P0_wind) == (3e-4, 1.0)
    est = p.scenario().parameters["FTCEKF"]
    assert (est["P0_gyro_scale"], est["P0_wind"]) == (3e-4, 1.0)
    default = make_params(d)
    assert default.tuning().P0_gyro_scale == FilterTuning().P0_gyro_scale
    assert default.scenario().parameters["FTCEKF"]["P0_gyro_scale"] == FilterTuning().P0_gyro_scale
    assert params_hash(default) == params_hash(make_params(dict(d, P0_gyro_scale=None)))
    assert params_hash(default) != params_hash(p)
    from cosim.studies.campaign.params import check_value
    for name in ("P0_gyro_scale", "P0_wind"):
        with pytest.raises(SpecError, match=f"{name} = 0.0, must be > 0"):
            check_value(name, 0.0, "spec [fixed]")


#: draw 244 of campaign 69 (hover), cut at 150 s: the realistic receiver's vertical Gauss-Markov
#: error (sigma 3.18 m, tau 60 s) climbs to about 9 m at 145 s, and the 50-sample window test
#: declared the healthy GPS position at 147.0 s (on the helix and the figure-8 of that draw too)
DRAW_244_HOVER = {"seed": 277715960, "noise": "realistic", "trajectory": "hover", "airframe": "recommended",
                  "estimator_airframe": "nominal", "Q3": 1e-5, "Q4": 1e-4, "gyro_bias_states": True,
                  "mag_bias_states": True, "gyro_scale_states": True, "wind_states": True,
                  "keep_last_attitude": True, "fault_tolerance": "on", "fault_mode": "none", "duration_s": 150.0}


def test_per_sample_gps_position_test_rides_out_a_gauss_markov_excursion():
    """With ft_window_gps_pos = 1 the GPS position test does not declare the healthy receiver
    through a 2.5-sigma excursion of its correlated error."""
    from cosim.flight.coreloop import Record, simulate
    from sensors_fmu.core import SensorSuite
    from sensors_fmu.models import REALISTIC_PROFILE
    p = make_params(dict(DRAW_244_HOVER, ft_window_gps_pos=1))
    cfg = p.loop_config()
    sensors = SensorSuite("realistic", dt_s=cfg.step_size_s, seed=cfg.seed)
    worst = 0.0
    for k in range(14_800):              # the error process alone (the truth: at rest)
        sensors.measure(np.zeros(12), k)
        if k >= 14_000:
            worst = max(worst, abs(sensors.gps_pos[2]))
    assert worst > 2.5 * REALISTIC_PROFILE.sigma_gps_pos_z_m
    res = simulate(cfg, Record.FILTERS)
    assert res.completed
    assert not [e for e in res.extra["events"] if e["sensor"] == "gps_pos"], res.extra["events"]

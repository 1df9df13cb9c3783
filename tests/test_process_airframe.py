"""The airframe in the filters' process model (FilterTuning.process_*, issue 14): the
analytic Jacobian of the airframe rates against central differences, the CEKF's
prediction and Phi against the plant's airframe step, the paper's filter untouched when
every coefficient is 0, and the parameters through FilterTuning, FTCEKF.fmu and campaigns."""
from __future__ import annotations

import numpy as np
import pytest

from estimator_fmu.config import ConfigError, FilterTuning
from estimator_fmu.ekf import CEKF
from estimator_fmu.ftcekf import FTCEKF
from estimator_fmu.measurement import CEKF2_CHANNELS, MeasurementStack
from estimator_fmu.states import StateLayout
from plant_fmu.airframe import NO_AIRFRAME, RECOMMENDED, Airframe, AirframeRates, airframe_rk4
from plant_fmu.dynamics import QuadrotorModel

from test_estimator_core import assert_jacobian_close, central_jacobian

TS = 0.01
NO_LAG = {k: v for k, v in RECOMMENDED.items() if k != "tau_motor_s"}
#: each effect alone, and all three
AIRFRAMES = [Airframe(rotor_drag_kd=NO_LAG["rotor_drag_kd"]), Airframe(inflow_kz=NO_LAG["inflow_kz"]),
             Airframe(rotor_radius_m=NO_LAG["rotor_radius_m"]), Airframe(**NO_LAG)]


def _state(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.normal(0.0, 0.5, 3), rng.normal(0.0, 3.0, 3),
                        rng.normal(0.0, 2.5, 3)])
    return s


U = (5.6, 0.02, -0.015, 0.003)


@pytest.mark.parametrize("af", AIRFRAMES, ids=["drag", "inflow", "lift", "all"])
def test_airframe_jacobian_against_central_differences(af):
    rates = AirframeRates(QuadrotorModel(), af)
    for seed in range(5):
        s = _state(seed)
        J = rates.jacobian(tuple(s), U)
        Jn = central_jacobian(lambda v: np.array(rates.rates(tuple(v), U, (0.0, 0.0, 0.0))), s)
        assert_jacobian_close(J, Jn)
    # at rest, the lift's derivative is finite (smooth at mu = 0) and equal to the differences'
    s = np.zeros(12)
    Jn = central_jacobian(lambda v: np.array(rates.rates(tuple(v), U, (0.0, 0.0, 0.0))), s)
    assert_jacobian_close(rates.jacobian(tuple(s), U), Jn)


@pytest.mark.parametrize("af", AIRFRAMES, ids=["drag", "inflow", "lift", "all"])
def test_cekf_predicts_with_the_plants_airframe_step_and_its_jacobian(af):
    model = QuadrotorModel()
    lay = StateLayout(mag_bias=True)
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body", layout=lay)
    x0 = np.concatenate([_state(11), np.zeros(3)])
    f = CEKF(model, stack, np.zeros(lay.n), x0, 1e-3, af)
    P0 = f.P.copy()
    f.predict(U, TS)
    step = airframe_rk4(AirframeRates(model, af), tuple(x0[:12]), U, U, TS, 1, (0.0, 0.0, 0.0))[0]
    np.testing.assert_array_equal(f.x[:12], step)        # the plant's own code, bit for bit
    phi = np.eye(lay.n)
    phi[:12, :12] += TS * AirframeRates(model, af).jacobian(tuple(x0[:12]), U)      # eq. (38)
    np.testing.assert_allclose(f.P, phi @ P0 @ phi.T, rtol=1e-12, atol=1e-17)
    # Phi's constant entries do not drift: a second step from the same point gives the same P
    g = CEKF(model, stack, np.zeros(lay.n), x0, 1e-3, af)
    g.predict(U, TS)
    g.x = x0
    g.P = P0
    g.predict(U, TS)
    np.testing.assert_array_equal(g.P, f.P)


def test_process_airframe_reduces_to_the_paper_model_and_differs_when_on():
    model = QuadrotorModel()
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body")
    x0 = _state(3)
    plain = CEKF(model, stack, np.zeros(12), x0, 1e-3)
    zero = CEKF(model, stack, np.zeros(12), x0, 1e-3, Airframe())
    on = CEKF(model, stack, np.zeros(12), x0, 1e-3, AIRFRAMES[-1])
    for f in (plain, zero, on):
        f.predict(U, TS)
    assert FilterTuning().process_airframe() == NO_AIRFRAME and not FilterTuning().process_airframe().active
    np.testing.assert_array_equal(zero.buffer, plain.buffer)
    assert abs(on.x[9] - plain.x[9]) > 1e-4          # rotor drag at ~3 m/s changes the prediction


def test_tuning_fields_build_the_airframe_and_refuse_bad_values():
    t = FilterTuning(process_rotor_drag_kd=NO_LAG["rotor_drag_kd"], process_rotor_radius_m=0.1)
    af = t.process_airframe()
    assert (af.rotor_drag_kd, af.inflow_kz, af.rotor_radius_m, af.tau_motor_s) == (NO_LAG["rotor_drag_kd"], 0.0,
                                                                                    0.1, 0.0)
    est = FTCEKF(t)
    assert est.cekf1.airframe == af and est.cekf2.airframe == af
    with pytest.raises(ConfigError) as ei:
        FilterTuning(process_inflow_kz=-1.0)
    # the field the user set is named (the slave maps it onto its FMU variable)
    assert ei.value.field == "process_inflow_kz" and str(ei.value) == "process_inflow_kz: must be >= 0, got -1.0"
    with pytest.raises(ConfigError) as ei:
        FilterTuning(process_rotor_k_eta=0.0)
    assert ei.value.field == "process_rotor_k_eta"
    with pytest.raises(ConfigError) as ei:
        FilterTuning(process_rotor_drag_kd=1e-4, drag_state=True)
    assert ei.value.field == "drag_state"
    with pytest.raises(ConfigError) as ei:
        FilterTuning(process_rotor_k_eta="x")
    assert ei.value.field == "process_rotor_k_eta"
    # a motor lag alone goes with the drag state (different forces)
    assert FilterTuning(process_tau_motor_s=0.02, drag_state=True).process_airframe().tau_motor_s == 0.02


def _commands(k: int) -> tuple:
    """A command sequence that steps every input (the lag has something to follow)."""
    return (4.9 + 1.5 * (k % 7 == 0), 0.02 * ((k // 3) % 2), -0.01 * ((k // 5) % 2), 0.002 * (k % 2))


@pytest.mark.parametrize("af", [Airframe(tau_motor_s=0.02), Airframe(**RECOMMENDED)], ids=["lag", "all"])
def test_motor_lag_the_filter_tracks_the_plants_applied_input(af):
    """Without updates the filter's prediction is the plant's flight, its applied input the
    plant's; Phi is taken at the applied input; the lag state survives get/set_state,
    buffer copies (snapshots) and propagate()."""
    from plant_fmu.plant import PlantConfig, PlantCore
    model = QuadrotorModel()
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body")
    x0 = _state(5)
    x0[0:2] *= 0.2
    plant = PlantCore(x0=x0, config=PlantConfig(n_substeps=1), airframe=af)
    f = CEKF(model, stack, np.zeros(12), x0, 1e-3, af)
    assert f.u_applied is None and f.buffer.size == 12 + 144 + 5
    for k in range(30):
        u = _commands(k)
        if k == 20:
            saved, snap = f.get_state(), f.buffer.copy()
            ua, P_before, s_before = f.u_applied, f.P.copy(), f.x.copy()
        f.predict(u, TS)
        assert plant.step(u, TS).value == ""
        # equal up to the round-off of the plant's psi wrap (it wraps every step, the filter
        # only outside [-pi, pi))
        np.testing.assert_allclose(f.x, plant.state, rtol=0, atol=1e-13)
        np.testing.assert_allclose(f.u_applied, plant.u_applied, rtol=1e-13, atol=1e-15)
    # Phi of step 20: the Jacobian at the applied input of its start (not the command)
    phi = np.eye(12) + TS * AirframeRates(model, af).jacobian(tuple(s_before), ua)
    g = CEKF(model, stack, np.zeros(12), x0, 1e-3, af)
    g.set_state(saved)
    assert g.u_applied == ua
    g.predict(_commands(20), TS)
    np.testing.assert_allclose(g.P, phi @ P_before @ phi.T, rtol=1e-12, atol=1e-17)
    h = CEKF(model, stack, np.zeros(12), x0, 1e-3, af)
    h.buffer[:] = snap
    end = h.propagate(h.x.tolist(), [_commands(k) for k in range(20, 30)], TS)
    np.testing.assert_array_equal(end, f.x)
    assert h.u_applied == ua                     # propagate changes nothing of the filter
    with pytest.raises(ValueError, match="u_applied"):
        h.set_state({k: v for k, v in saved.items() if k != "u_applied"})


def test_slave_parameters_reach_both_filters():
    from fmi_support.slave_base import SlaveError
    from estimator_fmu.slave import FTCEKF as Slave
    from test_estimator_slave import make_slave
    s = make_slave(process_rotor_drag_kd=1.19e-4, process_inflow_kz=2.32e-4, process_rotor_radius_m=0.1)
    assert s.core.cekf1.airframe == Airframe(**NO_LAG) and s.core.cekf2.airframe == Airframe(**NO_LAG)
    assert make_slave().core.cekf1.airframe == NO_AIRFRAME
    w = make_slave(process_rotor_drag_kd=1.19e-4, wind_states=True, P0_wind=2.0)
    assert w.core.layout.offset("wind") == 12 and w.core.cekf1.P[12, 12] == 2.0
    assert (w.wind_x_hat, w.wind_y_hat) == (0.0, 0.0)
    bad = Slave(instance_name="est")
    bad.process_rotor_drag_kd = -1.0
    bad.enter_initialization_mode()
    with pytest.raises(SlaveError) as ei:
        bad.exit_initialization_mode()
    assert "rotor_drag_kd" in str(ei.value)


def test_campaign_estimator_airframe_is_the_nominal_vehicles():
    from cosim.studies.campaign.params import make_params, params_hash
    p = make_params({"airframe": "recommended", "tau_motor_s": 0.0, "drag_factor": 1.1,
                     "estimator_airframe": "nominal"})
    t = p.tuning()
    assert t.process_rotor_drag_kd == NO_LAG["rotor_drag_kd"]        # not the plant's x 1.1
    assert p.airframe_config().rotor_drag_kd == pytest.approx(1.1 * NO_LAG["rotor_drag_kd"])
    assert (t.process_inflow_kz, t.process_rotor_radius_m, t.process_tau_motor_s) == (
        NO_LAG["inflow_kz"], NO_LAG["rotor_radius_m"], 0.0)
    assert make_params({"airframe": "recommended", "estimator_airframe": "nominal"}).tuning().process_tau_motor_s \
        == RECOMMENDED["tau_motor_s"]
    assert p.scenario().parameters["FTCEKF"]["process_rotor_drag_kd"] == NO_LAG["rotor_drag_kd"]
    off = make_params({"airframe": "recommended"})
    assert off.tuning().process_airframe() == NO_AIRFRAME
    assert "process_rotor_drag_kd" not in off.scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"estimator_airframe": "off"}))


def test_wind_states_enter_as_the_air_velocity():
    """df/dw = -df/dv of the airframe rates (checked by central differences in the wind), the
    prediction is the plant's airframe step in that wind, and P = Phi P0 Phi^T with the wind
    columns Ts df/dw at the air velocity."""
    model = QuadrotorModel()
    af = AIRFRAMES[-1]
    rates = AirframeRates(model, af)
    s, w = _state(21), np.array([1.3, -0.8])
    s_air = s.copy()
    s_air[9:11] -= w
    Jw = central_jacobian(lambda v: np.array(rates.rates(tuple(s), U, (v[0], v[1], 0.0))), w)
    J = rates.jacobian(tuple(s_air), U)
    dfdw = -J[:, 9:11]
    dfdw[6:9] = 0.0                   # the position rates are the ground velocity, not the air's
    assert_jacobian_close(dfdw, Jw)
    lay = StateLayout(wind=True)
    assert lay.n == 14 and lay.offset("wind") == 12
    stack = MeasurementStack(CEKF2_CHANNELS, None, "body", layout=lay)
    x0 = np.concatenate([s, w])
    f = CEKF(model, stack, np.zeros(14), x0, 1e-3, af)
    P0 = f.P.copy()
    f.predict(U, TS)
    step = airframe_rk4(rates, tuple(s), U, U, TS, 1, (w[0], w[1], 0.0))[0]
    np.testing.assert_array_equal(f.x[:12], step)
    np.testing.assert_array_equal(f.x[12:], w)              # a random walk
    phi = np.eye(14)
    phi[:12, :12] += TS * J
    phi[:12, 12:] = TS * dfdw
    np.testing.assert_allclose(f.P, phi @ P0 @ phi.T, rtol=1e-12, atol=1e-17)
    with pytest.raises(ConfigError) as ei:
        FilterTuning(wind_states=True)
    assert ei.value.field == "wind_states"
    t = FilterTuning(wind_states=True, process_rotor_drag_kd=1e-4, Q_wind=2e-4, P0_wind=1.0)
    assert t.layout().wind and t.q_diag()[12:].tolist() == [2e-4, 2e-4] and np.diag(t.p0())[12:].tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="wind"):
        CEKF(model, stack, np.zeros(14), x0, 1e-3)


def test_wind_states_find_a_steady_wind():
    """A hover in a 1.5 m/s wind on the airframe: the filter with wind states estimates it
    and the attitude error is smaller than without them."""
    from cosim.studies.campaign.params import make_params
    from cosim.flight.coreloop import Record, simulate
    base = {"airframe": "recommended", "estimator_airframe": "nominal", "noise": "realistic", "trajectory": "hover",
            "duration_s": 60.0, "wind_x_m_s": 1.5, "wind_y_m_s": -1.0, "fault_tolerance": "off", "Q3": 1e-5,
            "Q4": 1e-4, "mag_bias_states": True, "seed": 5}
    err = {}
    for on in (False, True):
        p = make_params(dict(base, wind_states=on))
        res = simulate(p.loop_config(), Record.FILTERS)
        assert res.completed
        t = res.t
        late = t >= 30.0
        e = np.degrees(res.x_hat[late, 0:2] - res.x_true[late, 0:2])
        err[on] = np.sqrt(np.mean(e ** 2, axis=0))
        if on:
            w_hat = res.extra["x_augmented"][late][:, -2:]
            np.testing.assert_allclose(w_hat.mean(axis=0), (1.5, -1.0), atol=0.3)
    assert np.all(err[True] < 0.5 * err[False]), err


#: draw 105 of campaign 69 (examples/campaigns/69_realistic_nominal_1000_airframe_model.toml, removed
#: from the tree after commit 0070013: git keeps it), the figure-8 on which the recommended filter
#: declared a healthy gyro at 47.5 s, cut to 20 s
DRAW_105 = {"seed": 1364946378, "noise": "realistic", "trajectory": "figure8", "helix_radius_m": 1.6051568506307488,
            "helix_omega_rad_s": 0.6592418568686348, "helix_climb_m_s": 0.8660099647661758,
            "helix_phase_rad": 2.7254870684889165, "airframe": "recommended", "estimator_airframe": "nominal",
            "Q3": 1e-5, "Q4": 1e-4, "gyro_bias_states": True, "mag_bias_states": True, "gyro_scale_states": True,
            "wind_states": True, "keep_last_attitude": True, "fault_tolerance": "on", "fault_mode": "none",
            "duration_s": 20.0, "fault_time_s": 10.0}


def test_wind_states_are_held_with_the_bias_states():
    """The wind states take no correction before bias_learning_start_s, as the bias states: on a
    windless figure-8 they otherwise soak up the attitude error of the convergence from X0
    (about -1.2 m/s at 5 s and -3 m/s at 20 s), and through the translational lift the gyro
    scale factors follow (3-6 % off the sensor's 1 / -1.5 / 2 %): campaign 69's gyro false alarm
    at 47.5 s, in a 250 deg/s burst of the chattering controller.

    That outcome belongs to the machine that flew 69: on another CPU the chattering loop amplifies
    the last-bit differences of the BLAS kernel numpy picks, and on an AMD EPYC this draw without the
    hold stays within 0.5 % (with it: 0.7-1.5 %).  So the hold itself is checked exactly, and the
    outcome against bounds: a wind estimate under 1 m/s in still air and the scale factors within
    2 % of the sensor's (the hold must not spoil them)."""
    from cosim.studies.campaign.params import make_params
    from cosim.flight.coreloop import Record, simulate
    from sensors_fmu.models import REALISTIC_PROFILE
    p = make_params(DRAW_105)
    res = simulate(p.loop_config(), Record.FILTERS)
    assert res.completed and not res.extra["events"]
    blocks = res.extra["augmented_blocks"]
    assert blocks == ("gyro_bias", "gyro_scale", "mag_bias", "wind")
    xa, t = res.extra["x_augmented"], res.t
    start = FilterTuning().bias_learning_start_s
    assert np.all(xa[t < start - 0.005, -2:] == 0.0)             # held: exactly the initial estimate
    assert np.any(xa[t > start + 0.005, -2:] != 0.0)             # and learning afterwards
    assert np.all(np.abs(xa[-1, -2:]) < 1.0), xa[-1, -2:]        # no wind blows: |w_hat| < 1 m/s
    np.testing.assert_allclose(xa[-1, 3:6], REALISTIC_PROFILE.gyro_scale_error, atol=0.02)

"""Core tests of the sliding-mode controller (controller_fmu.gains / reference / smc)."""
from __future__ import annotations

import json
import math
from dataclasses import fields

import numpy as np
import pytest
from scipy.linalg import expm

from controller_fmu.gains import LOOPS, SMCGains, TABLE2
from controller_fmu.reference import (HelixReference, HoverReference, Reference, TABLE3_HELIX,
                                      make_reference)
from controller_fmu.smc import HoldReason, SMCConfig, SMCController, critically_damped_zoh
from plant_fmu.dynamics import QuadrotorModel, wrap_angle
from plant_fmu.params import TABLE4
from plant_fmu.plant import EndReason, PlantCore

DT = 0.01


# --------------------------------------------------------------------------- gains
def test_table2_defaults():
    # Table 2 of the paper (GWO column)
    expected = dict(lambda_phi=89.2344, k_phi=49.6759, lambda_theta=20.5841, k_theta=99.5799,
                    lambda_psi=8.6804, k_psi=7.8845, lambda_x=1.5213, k_x=5.0, lambda_y=1.5882,
                    k_y=3.4530, lambda_z=1.0014, k_z=10.5525)
    for k, v in expected.items():
        assert getattr(TABLE2, k) == v, k
    assert TABLE2.switching == "sat"
    assert TABLE2.lambdas() == tuple(expected[f"lambda_{n}"] for n in LOOPS)
    assert TABLE2.ks() == tuple(expected[f"k_{n}"] for n in LOOPS)


@pytest.mark.parametrize("name", [f.name for f in fields(SMCGains) if f.name != "switching"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_gains_validation_names_field(name, bad):
    with pytest.raises(ValueError, match=f"SMCGains.{name} "):
        SMCGains(**{name: bad})


def test_gains_switching_validation_and_roundtrip():
    with pytest.raises(ValueError, match="switching"):
        SMCGains(switching="tanh")
    g = SMCGains(k_x=2.5, switching="sign")
    assert SMCGains.from_dict(json.loads(json.dumps(g.to_dict()))) == g


def test_default_boundary_layers_are_discretely_stable():
    # The sampled error loop e_ddot = -(k/sigma) s[n] - lambda e_dot[n] under ZOH must have
    # spectral radius < 1 (design note of gains.py), with margin.
    for lam, k, sig in zip(TABLE2.lambdas(), TABLE2.ks(), TABLE2.sigmas()):
        c = k / sig
        a = np.array([[1 - 0.5 * DT**2 * lam * c, DT - 0.5 * DT**2 * (c + lam)],
                      [-DT * lam * c, 1 - DT * (c + lam)]])
        assert max(abs(np.linalg.eigvals(a))) < 0.995
        assert DT * (c + lam) < 1.5


# ----------------------------------------------------------------------- reference
def _num_derivs(ref, t, h=1e-4):
    p0 = np.array(ref.evaluate(t - h)[0])
    p1 = np.array(ref.evaluate(t)[0])
    p2 = np.array(ref.evaluate(t + h)[0])
    return (p2 - p0) / (2 * h), (p2 - 2 * p1 + p0) / h**2


def test_table3_helix_values():
    assert isinstance(TABLE3_HELIX, Reference)
    for t in (0.0, 0.37, 5.0, 123.45):
        (x, y, z), vel, acc, psi, psid, psidd = TABLE3_HELIX.evaluate(t)
        w = 0.3 * math.pi
        assert x == pytest.approx(2 * math.sin(w * t), abs=1e-13)
        assert y == pytest.approx(2 * math.cos(w * t), abs=1e-13)
        assert z == pytest.approx(t, abs=1e-13)
        assert (psi, psid, psidd) == (0.1, 0.0, 0.0)
    assert TABLE3_HELIX.evaluate(-0.5)[3] == 0.0   # 0.1 u_d(t): zero before t = 0


@pytest.mark.parametrize("ref", [
    TABLE3_HELIX,
    HelixReference(radius_m=3.3, omega_rad_s=-0.7, climb_m_s=-0.4, psi_rad=-2.0, phase_rad=1.1,
                   center_m=(1.0, -2.0, 5.0)),
    HoverReference((1.0, 2.0, 3.0), 0.4),
])
def test_reference_derivatives_are_consistent(ref):
    for t in (0.5, 3.0, 17.3):
        _, vel, acc, *_ = ref.evaluate(t)
        v_num, a_num = _num_derivs(ref, t)
        np.testing.assert_allclose(vel, v_num, atol=1e-7)
        np.testing.assert_allclose(acc, a_num, atol=2e-5)


def test_reference_validation_and_factory():
    with pytest.raises(ValueError, match="radius_m"):
        HelixReference(radius_m=-1.0)
    with pytest.raises(ValueError, match="omega_rad_s"):
        HelixReference(omega_rad_s=float("nan"))
    with pytest.raises(ValueError, match="trajectory"):
        make_reference("circle")
    assert isinstance(make_reference("hover", hover_position_m=(1, 2, 3)), HoverReference)
    assert make_reference("helix") == TABLE3_HELIX


# ------------------------------------------------------------------- command filter
@pytest.mark.parametrize("w", [5.0, 50.0, 120.0])
def test_command_filter_is_exact_zoh(w):
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
    b = np.array([0.0, w * w])
    ad = expm(a * DT)
    bd = np.linalg.solve(a, (ad - np.eye(2)) @ b)
    f11, f12, f21, f22, g1, g2 = critically_damped_zoh(w, DT)
    np.testing.assert_allclose([[f11, f12], [f21, f22]], ad, rtol=1e-12, atol=1e-12 * w * w)
    np.testing.assert_allclose([g1, g2], bd, rtol=1e-12, atol=1e-12 * w * w)


# ------------------------------------------------------- surface dynamics on the model
def _settled_command(ctrl: SMCController, x: np.ndarray, t: float, offsets: dict):
    """Iterate the controller at the same (t, filter offsets) until the state's attitude
    equals (phi_d, theta_d, psi_d) and the Omega_bar used equals that of the output
    command ("command held"), so that the control law can be checked exactly."""
    base = ctrl.get_state()
    base.update(n_steps=1, t_prev_s=t - DT, filter_started=True)
    u = np.array(base["last_u"])
    for _ in range(60):
        st = dict(base, last_u=list(u),
                  phi_c=x[0] + offsets["phi"], phi_c_dot=x[3] + offsets["phi_dot"],
                  theta_c=x[1] + offsets["theta"], theta_c_dot=x[4] + offsets["theta_dot"])
        ctrl.set_state(st)
        u_new, reason = ctrl.step(x, t)
        assert reason is HoldReason.NONE
        att = np.array([ctrl.phi_d_rad, ctrl.theta_d_rad, ctrl.psi_d_rad])
        converged = np.max(np.abs(att - x[:3])) < 1e-15 and np.max(np.abs(u_new - u)) < 1e-13
        u = u_new
        x[:3] = att
        if converged:
            break
    assert converged
    return u


CASES = {
    # inside every boundary layer: |s| < sigma for all six loops
    "inside": dict(dp=0.01, dv=0.05, rate=0.3, r=0.02,
                   off=dict(phi=0.002, phi_dot=0.1, theta=0.01, theta_dot=0.2), max_tilt=0.5),
    # outside every boundary layer (the tilt limit is widened so that eq. (6) is not clipped)
    "outside": dict(dp=0.4, dv=1.2, rate=0.5, r=0.6,
                    off=dict(phi=0.05, phi_dot=0.3, theta=0.15, theta_dot=0.3), max_tilt=1.2),
}


@pytest.mark.parametrize("switching", ["sat", "sign"])
@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_surface_dynamics(case, switching):
    """Applying the law to the model gives s_dot = -k sw(s) in each of the six loops."""
    cfg = CASES[case]
    gains = SMCGains(switching=switching)
    ctrl = SMCController(gains=gains, config=SMCConfig(max_tilt_rad=cfg["max_tilt"]))
    model = QuadrotorModel(TABLE4)
    t = 3.7
    (pd, vd, ad, psi_d, psi_d_dot, psi_d_ddot) = TABLE3_HELIX.evaluate(t)
    sgn = np.array([1.0, -1.0, 1.0])
    x = np.zeros(12)
    x[3:5] = cfg["rate"] * np.array([0.8, -1.0])
    x[5] = cfg["r"]
    x[6:9] = np.array(pd) - cfg["dp"] * sgn          # position errors e = +dp, -dp, +dp
    x[9:12] = np.array(vd) - cfg["dv"] * sgn
    u = _settled_command(ctrl, x, t, cfg["off"])

    xdot = model.f(x, u)                              # plant accelerations with U held
    phc, phcd, phcdd, thc, thcd, thcdd = ctrl.command
    lam, k, sig = gains.lambdas(), gains.ks(), gains.sigmas()
    # surfaces recomputed independently from their definition, eq. (7)
    s = [phcd - x[3] + lam[0] * (phc - x[0]),
         thcd - x[4] + lam[1] * (thc - x[1]),
         psi_d_dot - x[5] + lam[2] * wrap_angle(psi_d - x[2]),
         vd[0] - x[9] + lam[3] * (pd[0] - x[6]),
         vd[1] - x[10] + lam[4] * (pd[1] - x[7]),
         vd[2] - x[11] + lam[5] * (pd[2] - x[8])]
    np.testing.assert_allclose(ctrl.surfaces, s, rtol=1e-12, atol=1e-12)
    s_dot = [phcdd - xdot[3] + lam[0] * (phcd - x[3]),
             thcdd - xdot[4] + lam[1] * (thcd - x[4]),
             psi_d_ddot - xdot[5] + lam[2] * (psi_d_dot - x[5]),
             ad[0] - xdot[9] + lam[3] * (vd[0] - x[9]),
             ad[1] - xdot[10] + lam[4] * (vd[1] - x[10]),
             ad[2] - xdot[11] + lam[5] * (vd[2] - x[11])]
    ratio = np.abs(s) / np.array(sig)
    if case == "inside":
        assert np.all(ratio < 1.0), ratio
    else:
        assert np.all(ratio > 1.0), ratio
    if switching == "sat":
        sw = np.clip(np.array(s) / np.array(sig), -1.0, 1.0)
    else:
        sw = np.sign(s)
    expected = -np.array(k) * sw
    np.testing.assert_allclose(s_dot, expected, rtol=1e-9, atol=1e-9)


def test_sat_and_sign_agree_outside_and_differ_inside():
    # On the helix at t = 0 with a level attitude: s_phi = s_theta = s_y = s_z = 0 (both
    # switching functions give 0) and s_psi = 0.87 rad/s outside its layer.  The tilt limit
    # is widened so that it does not clip the sign law's larger u_vx.
    x = np.zeros(12)
    x[6:9] = TABLE3_HELIX.evaluate(0.0)[0]
    x[9:12] = TABLE3_HELIX.evaluate(0.0)[1]
    x[9] -= 0.1                # s_x = 0.1 m/s, inside sigma_x = 0.5 m/s
    wide = SMCConfig(max_tilt_rad=1.0)
    c_sat = SMCController(config=wide)
    c_sign = SMCController(gains=SMCGains(switching="sign"), config=wide)
    u_sat, _ = c_sat.step(x, 0.0)
    u_sign, _ = c_sign.step(x, 0.0)
    assert u_sat[0] == u_sign[0] and u_sat[3] == u_sign[3]      # z (s = 0) and saturated yaw
    s_x = c_sat.surfaces[3]
    assert s_x == pytest.approx(0.1, rel=1e-12)
    # eq. (18): the two differ by (m/u1) k_x (sign(s) - s/sigma)
    d = c_sign.u_virtual[0] - c_sat.u_virtual[0]
    assert d == pytest.approx(TABLE4.m / u_sat[0] * TABLE2.k_x * (1.0 - s_x / TABLE2.sigma_x), rel=1e-12)
    assert u_sat[2] != u_sign[2]                                 # through theta_d
    # far outside every layer (or exactly on s = 0): identical commands
    x[9] -= 5.0
    x[2] = -1.0
    u_sat, _ = SMCController().step(x, 0.0)
    u_sign, _ = SMCController(gains=SMCGains(switching="sign")).step(x, 0.0)
    assert np.array_equal(u_sat, u_sign)


# ----------------------------------------------------------------------- closed loop
def _fly(ctrl: SMCController, t_end_s: float, x0=None, t_from_s: float = 10.0):
    plant = PlantCore(TABLE4, x0)
    n = int(round(t_end_s / DT))
    err2, cnt, max_tilt, max_tilt_all = 0.0, 0, 0.0, 0.0
    us = np.empty((n, 4))
    xs = np.empty((n + 1, 12))
    xs[0] = plant.state
    for i in range(n):
        t = i * DT
        u, reason = ctrl.step_tuple(plant.state, t)
        assert reason is HoldReason.NONE
        us[i] = u
        assert plant.step(u, DT) is EndReason.NONE
        xs[i + 1] = plant.state
    t = np.arange(n + 1) * DT
    ref = np.array([ctrl.reference.evaluate(ti)[0] for ti in t])
    sel = t >= t_from_s - 1e-9
    rms = math.sqrt(np.mean(np.sum((xs[sel, 6:9] - ref[sel]) ** 2, axis=1)))
    return rms, xs, us, t


@pytest.fixture(scope="module")
def helix_flight():
    return _fly(SMCController(), 200.0)


def test_helix_tracking_rms_10_40(helix_flight):
    _, xs, _, t = helix_flight
    sel = (t >= 10.0 - 1e-9) & (t <= 40.0 + 1e-9)
    ref = np.array([TABLE3_HELIX.evaluate(ti)[0] for ti in t[sel]])
    rms = math.sqrt(np.mean(np.sum((xs[sel, 6:9] - ref) ** 2, axis=1)))
    assert rms <= 0.01
    assert np.max(np.abs(xs[:, :2])) < 0.6              # whole flight, transient included
    assert np.max(np.abs(xs[sel, :2])) < 0.25           # ~ a/g = 0.18 rad on the helix
    assert np.all(np.abs(wrap_angle(0.1) - xs[sel, 2]) < 1e-4)


def test_helix_tracking_rms_10_200_acceptance(helix_flight):
    rms, xs, _, _ = helix_flight
    assert rms <= 0.01                                   # issue's acceptance criterion
    assert np.all(np.isfinite(xs))


def test_hover_reference_holds_position():
    ref = HoverReference((1.0, -1.0, 2.0), 0.3)
    rms, xs, us, t = _fly(SMCController(reference=ref), 20.0, t_from_s=15.0)
    assert rms < 1e-3
    last = xs[t >= 15.0]
    assert np.max(np.abs(last[:, 9:12])) < 1e-3
    assert np.max(np.abs(last[:, :2])) < 1e-3
    assert np.max(np.abs(last[:, 2] - 0.3)) < 1e-4
    np.testing.assert_allclose(us[-1, 0], TABLE4.m * TABLE4.g, rtol=1e-3)


def test_sign_switching_chatters_sat_does_not():
    ref = HoverReference((0.0, 0.0, 0.0), 0.0)
    x0 = [0.05, -0.03, 0.02, 0, 0, 0, 0.1, -0.1, 0.05, 0, 0, 0]
    _, xs_sat, us_sat, _ = _fly(SMCController(reference=ref), 10.0, x0, t_from_s=7.0)
    _, xs_sign, us_sign, _ = _fly(SMCController(gains=SMCGains(switching="sign"), reference=ref),
                                  10.0, x0, t_from_s=7.0)
    flips = lambda u: int(np.sum(np.diff(np.sign(u[-300:, 1])) != 0))  # noqa: E731
    assert flips(us_sat) < 5 and np.std(us_sat[-300:, 1]) < 1e-6
    assert flips(us_sign) > 100 and np.std(us_sign[-300:, 1]) > 1.0
    # chattering but bounded
    assert np.max(np.abs(xs_sign[-300:, :2])) < 0.5
    assert np.max(np.abs(xs_sign[-300:, 6:9])) < 0.1


def test_too_thin_boundary_layer_chatters():
    # Ts k_phi/sigma_phi = 1.5 > 2 - lambda_phi Ts = 1.11: the sampled roll loop is unstable
    # inside the layer (gains.py design note) and u2 flips at every step; 1.0 is still stable.
    ref = HoverReference((0.0, 0.0, 0.0), 0.0)
    x0 = [0.05, -0.03, 0.02, 0, 0, 0, 0.1, -0.1, 0.05, 0, 0, 0]
    for ratio, chatter in ((1.0, False), (1.5, True)):
        g = SMCGains(sigma_phi=DT * TABLE2.k_phi / ratio)
        _, _, us, _ = _fly(SMCController(gains=g, reference=ref), 10.0, x0, t_from_s=7.0)
        flips = int(np.sum(np.diff(np.sign(us[-300:, 1])) != 0))
        assert (flips > 250) is chatter, (ratio, flips)


# -------------------------------------------------------------------------- guards
def test_u1_guard_and_tilt_limit():
    c = SMCController(reference=HoverReference((0.0, 0.0, 0.0), 0.0))
    mg = TABLE4.m * TABLE4.g
    x = np.zeros(12)
    x[8], x[11] = 100.0, 10.0          # far above, climbing: the law asks for negative thrust
    u, _ = c.step(x, 0.0)
    assert u[0] == pytest.approx(0.05 * mg, rel=1e-12)
    c = SMCController(reference=HoverReference((0.0, 0.0, 0.0), 0.0))
    x = np.zeros(12)
    x[0] = 1.55                        # cos(phi) cos(theta) ~ 0.02 < 0.1: guarded, then clipped
    x[8], x[11] = -100.0, -10.0
    x[6], x[9] = 50.0, 20.0            # huge horizontal error: desired tilt limited
    u, _ = c.step(x, 0.0)
    assert u[0] == pytest.approx(4.0 * mg, rel=1e-12)
    assert np.all(np.isfinite(u))
    tilt_d = math.acos(math.cos(c.phi_d_rad) * math.cos(c.theta_d_rad))
    assert tilt_d == pytest.approx(0.5, abs=1e-12)
    c2 = SMCController(reference=HoverReference((0.0, 0.0, 0.0), 0.0),
                       config=SMCConfig(u1_max_factor=2.0, max_tilt_rad=0.3))
    u2, _ = c2.step(x, 0.0)
    assert u2[0] == pytest.approx(2.0 * mg, rel=1e-12)
    assert math.acos(math.cos(c2.phi_d_rad) * math.cos(c2.theta_d_rad)) == pytest.approx(0.3, abs=1e-12)


def test_config_validation_names_parameter():
    with pytest.raises(ValueError, match="max_tilt_rad"):
        SMCConfig(max_tilt_rad=2.0)
    with pytest.raises(ValueError, match="filter_omega_rad_s"):
        SMCConfig(filter_omega_rad_s=0.0)
    with pytest.raises(ValueError, match="u1_min_factor"):
        SMCConfig(u1_min_factor=5.0)


def test_yaw_error_is_wrapped():
    c = SMCController(reference=HoverReference((0.0, 0.0, 0.0), 3.1))
    x = np.zeros(12)
    x[2] = -3.1                         # 0.083 rad away across +-pi, not 6.2 rad
    c.step(x, 0.0)
    expected = TABLE2.lambda_psi * wrap_angle(3.1 - (-3.1))
    assert c.surfaces[2] == pytest.approx(expected, rel=1e-12)
    assert abs(c.surfaces[2]) < TABLE2.lambda_psi * 0.1


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_estimate_holds_command(bad):
    c = SMCController()
    plant = PlantCore()
    for i in range(50):
        u, _ = c.step_tuple(plant.state, i * DT)
        plant.step(u, DT)
    x = list(plant.state)
    x[4] = bad
    u_held, reason = c.step_tuple(x, 50 * DT)
    assert reason is HoldReason.NON_FINITE_ESTIMATE
    assert "theta_dot" in c.last_detail
    assert u_held == u and c.n_held == 1
    u_next, reason = c.step_tuple(plant.state, 51 * DT)
    assert reason is HoldReason.NONE and u_next != u
    assert c.n_held == 1 and c.n_steps == 52


def test_fixed_step_is_enforced():
    c = SMCController()
    c.step(np.zeros(12), 0.0)
    with pytest.raises(ValueError, match="fixed step"):
        c.step(np.zeros(12), 0.02)
    with pytest.raises(ValueError, match="12 elements"):
        c.step(np.zeros(11), 0.01)


def test_get_set_state_reproduces_the_rest_exactly():
    c = SMCController()
    plant = PlantCore()
    for i in range(300):
        u, _ = c.step_tuple(plant.state, i * DT)
        plant.step(u, DT)
    snap = json.loads(json.dumps(c.get_state()))
    plant_snap = plant.state

    def rest(ctrl, s0):
        p = PlantCore()
        p.state = s0
        out = []
        for i in range(300, 500):
            u, _ = ctrl.step_tuple(p.state, i * DT)
            out.append(u)
            p.step(u, DT)
        return out, p.state

    a, sa = rest(c, plant_snap)
    fresh = SMCController()
    fresh.set_state(snap)
    b, sb = rest(fresh, plant_snap)
    assert a == b and sa == sb
    with pytest.raises(ValueError, match="missing"):
        fresh.set_state({"n_steps": 0})


def test_mismatched_control_model_still_tracks():
    # control law built on a +10 % mass / inertia / drag model, plant on Table 4
    ctrl = SMCController(params=TABLE4.scaled(mass=1.1, inertia=1.1, drag=1.1))
    rms, xs, _, _ = _fly(ctrl, 40.0)
    rms_nominal, *_ = _fly(SMCController(), 40.0)
    assert rms < 0.1
    assert rms > rms_nominal   # mismatch costs accuracy (the test would catch a law ignoring params)


# ------------------------------------------------------------------ motor-lag compensation
def _fly_lagged(ctrl: SMCController, t_end_s: float, tau_s: float, x0=None):
    """Closed loop on the true state of a plant whose motors lag by ``tau_s`` (plant_fmu.airframe)."""
    from plant_fmu.airframe import NO_AIRFRAME
    from dataclasses import replace
    plant = PlantCore(TABLE4, x0, airframe=replace(NO_AIRFRAME, tau_motor_s=tau_s))
    n = int(round(t_end_s / DT))
    xs = np.empty((n + 1, 12))
    xs[0] = plant.state
    applied = []
    for i in range(n):
        u, reason = ctrl.step_tuple(plant.state, i * DT)
        assert reason is HoldReason.NONE
        assert plant.step(u, DT) is EndReason.NONE
        xs[i + 1] = plant.state
        applied.append(plant.u_applied)
    return xs, applied


def test_motor_lag_zero_is_the_paper_law():
    """motor_lag_s = 0 (the default) is the paper's law: same commands, no lag model kept."""
    x0 = [0.05, -0.03, 0.02, 0, 0, 0, 0.1, -0.1, 0.05, 0, 0, 0]
    a, b = SMCController(), SMCController(config=SMCConfig(motor_lag_s=0.0))
    plant = PlantCore(TABLE4, x0)
    for i in range(200):
        ua, _ = a.step_tuple(plant.state, i * DT)
        ub, _ = b.step_tuple(plant.state, i * DT)
        assert ua == ub and ua == a.u_law
        plant.step(ua, DT)
    assert a.u_applied is None and b.u_applied is None


def test_lag_aware_command_brings_the_motors_to_the_law_input():
    """With the lag known, the plant's lagged motors deliver the law's input at the end of
    every step (after the first, where the motors start at the command)."""
    tau = 0.02
    ctrl = SMCController(config=SMCConfig(motor_lag_s=tau))
    x0 = [0.05, -0.03, 0.02, 0, 0, 0, 0.1, -0.1, 0.05, 0, 0, 0]
    from plant_fmu.airframe import NO_AIRFRAME
    from dataclasses import replace
    plant = PlantCore(TABLE4, x0, airframe=replace(NO_AIRFRAME, tau_motor_s=tau))
    for i in range(300):
        u, _ = ctrl.step_tuple(plant.state, i * DT)
        plant.step(u, DT)
        np.testing.assert_allclose(plant.u_applied, ctrl.u_law, rtol=1e-12, atol=1e-12)
        assert ctrl.u_applied == plant.u_applied          # the controller's lag model is the plant's
    # the command leads the law's input where the law moves (it is not the law's input)
    assert ctrl.last_u != ctrl.u_law


def test_lag_aware_controller_removes_the_lag_limit_cycle():
    """A 20 ms motor lag puts the Table 2 roll loop into a limit cycle on the helix even on the
    true state (docs/airframe.md); the controller that knows the lag flies it at the rates of the
    lag-free plant (measured: 74 -> 14.5 deg/s rms roll rate on a campaign helix)."""
    tau = 0.02
    xs_plain, _ = _fly_lagged(SMCController(), 20.0, tau)
    xs_aware, _ = _fly_lagged(SMCController(config=SMCConfig(motor_lag_s=tau)), 20.0, tau)
    xs_free, _ = _fly_lagged(SMCController(), 20.0, 0.0)
    rms = lambda xs: float(np.degrees(np.std(xs[1000:, 3])))  # noqa: E731  roll rate, [10, 20] s
    assert rms(xs_plain) > 3.0 * rms(xs_aware)
    assert rms(xs_aware) < 1.5 * rms(xs_free) + 1.0
    ref = np.array([TABLE3_HELIX.evaluate(i * DT)[0] for i in range(1000, 2001)])
    assert math.sqrt(np.mean(np.sum((xs_aware[1000:, 6:9] - ref) ** 2, axis=1))) < 0.02


def test_lag_aware_state_roundtrip_and_hold():
    """The lag model is part of the controller's state (a restored controller continues bit for
    bit); a state written before it existed restores as after reset(); a held command keeps the
    lag model following it."""
    tau = 0.02
    cfg = SMCConfig(motor_lag_s=tau)
    c = SMCController(config=cfg)
    plant = PlantCore()
    for i in range(150):
        u, _ = c.step_tuple(plant.state, i * DT)
        plant.step(u, DT)
    snap = json.loads(json.dumps(c.get_state()))
    assert len(snap["u_applied"]) == 4
    fresh = SMCController(config=cfg)
    fresh.set_state(snap)
    s = plant.state
    assert c.step_tuple(s, 150 * DT) == fresh.step_tuple(s, 150 * DT)
    assert c.get_state() == fresh.get_state()
    old = {k: v for k, v in snap.items() if k not in ("u_applied", "u_law")}
    fresh.set_state(old)
    assert fresh.u_applied is None and fresh.u_law == fresh.last_u
    with pytest.raises(ValueError, match="u_applied must have 4"):
        fresh.set_state({**snap, "u_applied": [1.0, 2.0]})
    # hold: a non-finite estimate holds the command; the motors' model moves towards it
    c.set_state(snap)
    before = c.u_applied
    u_held, reason = c.step_tuple([float("nan")] * 12, 150 * DT)
    assert reason is HoldReason.NON_FINITE_ESTIMATE
    from plant_fmu.airframe import lagged_input
    assert c.u_applied == lagged_input(u_held, before, DT, tau)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf"), True])
def test_motor_lag_validation(bad):
    with pytest.raises(ValueError, match="SMCConfig.motor_lag_s"):
        SMCConfig(motor_lag_s=bad)

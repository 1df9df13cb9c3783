"""Tier 1: the plant model (eqs 1-4, 25) and its integrator."""
import math

import numpy as np
import pytest

from plant_fmu.dynamics import (QuadrotorModel, euler_rates_to_body_rates, rotation_body_to_earth,
                                wrap_angle, wrap_angles)
from plant_fmu.params import TABLE4, QuadrotorParams
from plant_fmu.plant import EndReason, PlantConfig, PlantCore

RNG = np.random.default_rng(12345)


def random_states(n):
    x = RNG.normal(size=(n, 12)) * np.array([0.4, 0.4, 2.0, 1, 1, 1, 5, 5, 5, 2, 2, 2])
    return x


def random_inputs(n):
    return np.column_stack([RNG.uniform(1, 9, n), RNG.normal(0, 0.05, n), RNG.normal(0, 0.05, n),
                            RNG.normal(0, 0.002, n)])


def test_corrected_coefficients():
    p = TABLE4
    assert p.a1 == pytest.approx((p.Iy - p.Iz) / p.Ix)   # not the paper's (Ix - Iy)/Iz
    assert p.a1 != pytest.approx((p.Ix - p.Iy) / p.Iz)
    assert p.a7 == pytest.approx((p.Ix - p.Iy) / p.Iz)
    assert p.b3 == pytest.approx(1.0 / p.Iz)
    assert p.a3 == pytest.approx(-p.Jr / p.Ix) and p.a6 == pytest.approx(p.Jr / p.Iy)


def test_params_validation_names_field():
    with pytest.raises(ValueError, match="QuadrotorParams.m"):
        QuadrotorParams(m=0.0)
    with pytest.raises(ValueError, match="QuadrotorParams.Kfdx"):
        QuadrotorParams(Kfdx=-1.0)
    with pytest.raises(ValueError, match="QuadrotorParams.Ix"):
        QuadrotorParams(Ix=float("nan"))


def test_hover_equilibrium():
    m = QuadrotorModel()
    x = np.zeros(12)
    x[8] = 10.0
    u = np.array([m.hover_thrust(), 0, 0, 0])
    assert np.max(np.abs(m.f(x, u))) < 1e-12
    plant = PlantCore(x0=x)
    for _ in range(1000):
        assert plant.step(u, 0.01) is EndReason.NONE
    assert np.max(np.abs(plant.x - x)) < 1e-9


def test_free_fall_matches_analytic_with_drag():
    m = QuadrotorModel()
    plant = PlantCore(x0=np.zeros(12), config=PlantConfig(n_substeps=4))
    for _ in range(100):
        plant.step((0.0, 0.0, 0.0, 0.0), 0.01)
    t = 1.0
    k = -TABLE4.a11  # dz'' = -k z' - g
    g = TABLE4.g
    v = -g / k * (1 - math.exp(-k * t))
    z = -g / k * t + g / k ** 2 * (1 - math.exp(-k * t))
    assert plant.x[11] == pytest.approx(v, rel=1e-9)
    assert plant.x[8] == pytest.approx(z, rel=1e-8)


def test_rotation_matrix_orthonormal_and_corrected_element():
    for _ in range(50):
        phi, theta, psi = RNG.uniform(-1.5, 1.5), RNG.uniform(-1.5, 1.5), RNG.uniform(-3, 3)
        R = rotation_body_to_earth(phi, theta, psi)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        # eq (25) element (2,2) corrected: s(phi)s(theta)s(psi) + c(phi)c(psi)
        assert R[1, 1] == pytest.approx(math.sin(phi) * math.sin(theta) * math.sin(psi)
                                        + math.cos(phi) * math.cos(psi))
        Rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        Ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
        Rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
        assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-12)


def test_thrust_direction_matches_eq4():
    """The third column of R_b is the body z axis: (u_x, u_y, c(phi)c(theta)) of eq. (4)."""
    phi, theta, psi = 0.2, -0.3, 1.1
    R = rotation_body_to_earth(phi, theta, psi)
    m = QuadrotorModel()
    x = np.zeros(12)
    x[:3] = phi, theta, psi
    u = np.array([5.0, 0, 0, 0])
    acc = m.f(x, u)[9:12] + np.array([0, 0, TABLE4.g])
    assert np.allclose(acc, R[:, 2] * 5.0 / TABLE4.m, atol=1e-12)


def test_body_rate_matrix():
    phi, theta = 0.3, -0.2
    W = euler_rates_to_body_rates(phi, theta)
    # p = phi_dot - s(theta) psi_dot for a pure yaw rate
    assert W @ np.array([0, 0, 1.0]) == pytest.approx([-math.sin(theta), math.sin(phi) * math.cos(theta),
                                                       math.cos(phi) * math.cos(theta)])


def test_jacobian_matches_central_differences():
    m = QuadrotorModel()
    for x, u in zip(random_states(30), random_inputs(30)):
        J = m.jacobian(x, u)
        e = 1e-6
        Jn = np.empty((12, 12))
        for i in range(12):
            d = np.zeros(12)
            d[i] = e
            Jn[:, i] = (m.f(x + d, u) - m.f(x - d, u)) / (2 * e)
        assert np.allclose(J, Jn, rtol=1e-6, atol=1e-7), np.abs(J - Jn).max()
    out = np.full((12, 12), 7.0)
    assert np.array_equal(m.jacobian(x, u, out=out), J)


def test_rotor_speed_recovery_roundtrip():
    m = QuadrotorModel()
    p = TABLE4
    w = np.array([210.0, 190.0, 205.0, 198.0])
    w2 = w ** 2
    u1 = p.Kp * w2.sum()
    u2 = p.Kp * (w2[3] - w2[1])
    u3 = p.Kp * (w2[0] - w2[2])
    u4 = p.CD * (w2[0] - w2[1] + w2[2] - w2[3])
    assert np.allclose(m.rotor_speeds(u1, u2, u3, u4), w, rtol=1e-12)
    assert m.omega_bar(u1, u2, u3, u4) == pytest.approx(w[0] - w[1] + w[2] - w[3])
    assert all(v >= 0 for v in m.rotor_speeds(0.0, 1.0, 1.0, 0.0))  # infeasible: clipped


def test_rk4_converges_fourth_order():
    m = QuadrotorModel()
    x = random_states(1)[0] * 0.3
    u = random_inputs(1)[0]
    ref = m.rk4(x, u, 0.1, 256)
    e1 = np.abs(m.rk4(x, u, 0.1, 4) - ref).max()
    e2 = np.abs(m.rk4(x, u, 0.1, 8) - ref).max()
    assert e1 / e2 > 12  # ~16 for a 4th-order method


def test_roll_limit_ends_with_reason_not_clamped():
    x0 = np.zeros(12)
    x0[0], x0[3] = 1.5, 10.0
    plant = PlantCore(x0=x0)
    before = plant.x.copy()
    reason = plant.step((4.76, 0, 0, 0), 0.01)
    assert reason is EndReason.ROLL_LIMIT
    assert "phi" in plant.end_detail
    assert np.array_equal(plant.x, before)  # state kept, not clamped


def test_non_finite_input_reported():
    plant = PlantCore()
    assert plant.step((float("nan"), 0, 0, 0), 0.01) is EndReason.NON_FINITE_INPUT


def test_yaw_wrapped():
    x0 = np.zeros(12)
    x0[2], x0[5] = math.pi - 0.001, 1.0
    plant = PlantCore(x0=x0)
    u = (TABLE4.m * TABLE4.g, 0, 0, 0)
    plant.step(u, 0.01)
    assert -math.pi <= plant.x[2] < -math.pi + 0.02
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    assert np.allclose(wrap_angles(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])

"""Physical checks of the single-track model (thesis chapter 3)."""

import math

import numpy as np
import pytest

from orca_estimator.core.model import PSI, PSI_DOT, PX, PY, VX, VY, SingleTrackModel
from orca_estimator.core.tyres import (
    fiala,
    fiala_many,
    friction_ellipse_factor,
    linear_saturated,
)


def test_straight_line_has_no_lateral_motion(model):
    x = np.array([0.3, 1.2, -0.4, 0.0, 0.7, 0.0])
    u = np.array([0.4, 0.0])
    xdot = model.derivatives(x, u)
    assert xdot[VY] == pytest.approx(0.0, abs=1e-12)
    assert xdot[PSI_DOT] == pytest.approx(0.0, abs=1e-12)
    assert xdot[PX] == pytest.approx(1.2 * math.cos(0.7))
    assert xdot[PY] == pytest.approx(1.2 * math.sin(0.7))
    frx = model.tyre_forces(x, u).Frx
    assert xdot[VX] == pytest.approx(frx / model.m)
    assert frx > 0.0  # D = 0.4 drives the car forward


def test_global_velocity_sign_of_vy(model):
    # Eq. 3.1 as printed has -cos(psi) vy; a car sliding left (vy > 0) at psi = 0 moves to +y.
    xdot = model.derivatives(np.array([0, 0.0, 0, 0.2, 0.0, 0]), np.zeros(2))
    assert xdot[PY] == pytest.approx(0.2)
    xdot = model.derivatives(np.array([0, 0.0, 0, 0.2, math.pi / 2, 0]), np.zeros(2))
    assert xdot[PX] == pytest.approx(-0.2)


def test_pure_yaw_rotation_is_damped_and_stays_in_place(model):
    x = np.array([0.5, 0.0, 0.5, 0.0, 0.0, 3.0])
    xdot = model.derivatives(x, np.zeros(2))
    assert xdot[PX] == 0.0 and xdot[PY] == 0.0
    assert xdot[PSI] == pytest.approx(3.0)
    assert xdot[PSI_DOT] < 0.0  # tyre forces oppose the rotation
    x_end = model.step(x, np.zeros(2), 1.0, substeps=400)
    assert abs(x_end[PSI_DOT]) < 0.05 and np.all(np.isfinite(x_end))
    assert math.hypot(x_end[PX] - 0.5, x_end[PY] - 0.5) < 1e-3


@pytest.mark.parametrize("theta", [0.3, -2.0, 3.1])
def test_rotating_the_track_frame_rotates_only_the_position_rates(model, theta):
    x = np.array([0.2, 1.4, -0.1, 0.05, 0.4, 1.5])
    u = np.array([0.3, 0.12])
    c, s = math.cos(theta), math.sin(theta)
    xr = x.copy()
    xr[PX], xr[PY] = c * x[PX] - s * x[PY], s * x[PX] + c * x[PY]
    xr[PSI] = x[PSI] + theta
    d, dr = model.derivatives(x, u), model.derivatives(xr, u)
    for i in (VX, VY, PSI, PSI_DOT):
        assert dr[i] == pytest.approx(d[i], rel=1e-12, abs=1e-12)
    assert dr[PX] == pytest.approx(c * d[PX] - s * d[PY])
    assert dr[PY] == pytest.approx(s * d[PX] + c * d[PY])


def test_steady_state_circle_matches_the_understeer_formula(params):
    # Linear tyres (no saturation, no degradation): r = vx delta / (L + K_us vx^2),
    # K_us = (m / L) (lr / Cf - lf / Cr).
    p = params.replace(**{"tyres.rear_force_degradation": False,
                          "tyres.saturation_force_front_n": 100.0,
                          "tyres.saturation_force_rear_n": 100.0})
    model = SingleTrackModel(p)
    delta, v_target = 0.05, 1.2
    x = np.array([0.0, v_target, 0.0, 0.0, 0.0, 0.0])
    for _ in range(4000):  # 4 s at 1 ms; a speed loop holds vx
        duty = 0.3 + 2.0 * (v_target - x[VX])
        x = model.step(x, np.array([duty, delta]), 0.001)
    L = model.lf + model.lr
    k_us = model.m / L * (model.lr / model.cf - model.lf / model.cr)
    r_expected = x[VX] * delta / (L + k_us * x[VX] ** 2)
    assert x[VX] == pytest.approx(v_target, abs=0.05)
    assert x[PSI_DOT] == pytest.approx(r_expected, rel=0.01)


def test_lateral_force_saturates():
    assert linear_saturated(0.01, 0.6, 0.16) == (pytest.approx(0.006), 0.6)
    assert linear_saturated(1.0, 0.6, 0.16) == (0.16, 0.0)
    assert linear_saturated(-1.0, 0.6, 0.16) == (-0.16, 0.0)


def test_fialas_law_has_the_stiffness_at_zero_and_reaches_the_limit_smoothly():
    C, F = 80.0, 5.0
    alpha_sl = math.atan(3 * F / C)  # full sliding
    assert fiala(0.0, C, F) == (0.0, C)
    assert fiala(1e-4, C, F)[0] == pytest.approx(C * 1e-4, rel=1e-3)
    assert fiala(alpha_sl - 1e-9, C, F)[0] == pytest.approx(F, rel=1e-6)
    assert fiala(alpha_sl - 1e-9, C, F)[1] == pytest.approx(0.0, abs=1e-4)  # no kink at the limit
    assert fiala(alpha_sl + 1e-3, C, F) == (F, 0.0)
    assert fiala(2.0, C, F) == (F, 0.0)  # past 90 deg: still sliding, not tan's sign flip
    alphas = np.linspace(-0.5, 0.5, 201)
    for a in alphas:
        fy, d = fiala(a, C, F)
        assert fiala(-a, C, F)[0] == pytest.approx(-fy)
        assert abs(fy) <= F and abs(fy) <= C * abs(a) + 1e-12  # below the linear law
        h = 1e-7
        if abs(abs(a) - alpha_sl) > 1e-5:
            assert d == pytest.approx((fiala(a + h, C, F)[0] - fiala(a - h, C, F)[0]) / (2 * h),
                                      rel=1e-5, abs=1e-6)
    np.testing.assert_allclose(fiala_many(alphas, C, F), [fiala(a, C, F)[0] for a in alphas],
                               rtol=1e-12, atol=1e-12)


def test_friction_ellipse_weakens_the_rear_and_is_guarded_at_the_limit():
    eta0, _ = friction_ellipse_factor(0.0, 0.18, 0.99)
    eta_half, d_half = friction_ellipse_factor(0.09, 0.18, 0.99)
    eta_max, d_max = friction_ellipse_factor(0.18, 0.18, 0.99)
    assert eta0 == 1.0
    assert eta_half == pytest.approx(math.sqrt(1 - 0.25))
    assert d_half < 0.0
    assert eta_max == pytest.approx(math.sqrt(1 - 0.99**2)) and eta_max > 0.0
    assert d_max == 0.0


def test_throttle_in_a_corner_reduces_rear_grip(model):
    x = np.array([0, 1.0, 0, -0.05, 0, 2.0])
    soft = model.tyre_forces(x, np.array([0.2, 0.2]))
    hard = model.tyre_forces(x, np.array([1.0, 0.2]))
    assert hard.Frx > soft.Frx
    assert abs(hard.Fry) < abs(soft.Fry)


@pytest.mark.parametrize("vx", [0.0, 1e-9, -1e-9, 0.01, -0.5, -2.0])
def test_low_speed_and_reversing_are_finite(model, vx):
    for vy, r, duty, delta in [(0, 0, 0, 0), (0.1, -2, 0.5, 0.3), (-0.3, 5, -0.1, -0.35)]:
        x = np.array([0, vx, 0, vy, 1.0, r])
        u = np.array([duty, delta])
        a, b = model.jacobians(x, u)
        tf = model.tyre_forces(x, u)
        vals = [*model.derivatives(x, u), *a.ravel(), *b.ravel(), tf.slip_angle_front,
                tf.slip_angle_rear, tf.Ffy, tf.Fry, tf.Frx]
        assert np.all(np.isfinite(vals))


def test_standing_car_stays_standing(model):
    x = np.array([0.1, 0.0, 0.2, 0.0, 0.3, 0.0])
    x_end = model.step(x, np.zeros(2), 5.0, substeps=500)
    np.testing.assert_allclose(x_end, x, atol=1e-9)


def test_euler_substeps_follow_the_fastest_mode(params):
    """The dNano is stable with Euler at Ts (the thesis' one step); a 1.6 kg car with stiff
    tyres is not at low speed: the filter takes more sub-steps and stays bounded, where one
    Euler step per Ts diverges."""
    from orca_estimator.core.stability import integration
    from orca_estimator.filters.thesis_ekf import ThesisEKF

    assert integration(params).substeps == 1 == ThesisEKF(params).substeps
    stiff = params.replace(**{"vehicle.mass_kg": 1.58, "vehicle.inertia_z_kg_m2": 0.0048,
                              "vehicle.lf_m": 0.08, "vehicle.lr_m": 0.094,
                              "tyres.cornering_stiffness_front_n_per_rad": 40.0,
                              "tyres.cornering_stiffness_rear_n_per_rad": 40.0,
                              "tyres.saturation_force_front_n": 8.0,
                              "tyres.saturation_force_rear_n": 8.0})
    info = integration(stiff)
    assert info.substeps >= 3 and "raised" in info.line(0.01)
    assert ThesisEKF(stiff).substeps == info.substeps
    model = SingleTrackModel(stiff)
    x0 = np.array([0.0, 0.35, 0.0, 0.02, 0.0, 0.3])
    for n, bounded in ((1, False), (info.substeps, True)):
        x = x0.copy()
        for _ in range(100):
            x = model.step(x, np.zeros(2), 0.01, n)
        assert bool(np.all(np.abs(x[[3, 5]]) < 1.0)) is bounded, (n, x)


def test_a_steering_trim_turns_the_wheels_by_its_angle(params):
    """limits.steering_offset_rad: the model at command delta is the untrimmed model at
    delta + trim, forces, derivatives and Jacobians alike; straight ahead it turns."""
    trimmed = SingleTrackModel(params.replace(**{"limits.steering_offset_rad": 0.02}))
    plain = SingleTrackModel(params)
    x = np.array([0.0, 1.5, 0.0, 0.05, 0.3, 0.4])
    for delta in (-0.1, 0.0, 0.2):
        np.testing.assert_allclose(trimmed.derivatives(x, np.array([0.3, delta])),
                                   plain.derivatives(x, np.array([0.3, delta + 0.02])))
        for a, b in zip(trimmed.jacobians(x, np.array([0.3, delta])),
                        plain.jacobians(x, np.array([0.3, delta + 0.02]))):
            np.testing.assert_allclose(a, b)
    straight = np.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    assert trimmed.derivatives(straight, np.array([0.3, 0.0]))[5] > 0.0  # yaws left

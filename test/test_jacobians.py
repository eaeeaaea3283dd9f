"""Analytic Jacobians against central finite differences in every saturation regime."""

import numpy as np
import pytest

from orca_estimator.core.model import NX, SingleTrackModel

# A four-wheel-drive car with a motor dead zone and back-EMF, beside the dNano's defaults
AWD = {"motor.drive_share_front": 0.54, "motor.duty_deadzone": 0.05, "motor.cm1_n_s_per_m": 0.04}


@pytest.fixture(params=["rear drive", "four-wheel drive", "four-wheel drive, Fiala tyres"])
def model(request, params) -> SingleTrackModel:
    if request.param == "rear drive":
        return SingleTrackModel(params)
    fiala = {"tyres.lateral_force_law": "fiala"} if "Fiala" in request.param else {}
    return SingleTrackModel(params.replace(**AWD, **fiala))


def _regime(model: SingleTrackModel, x, u) -> tuple[bool, bool, bool]:
    tf = model.tyre_forces(x, u)
    front = abs(model.cf * tf.slip_angle_front) > model.ff_max
    rear = abs(model.cr * tf.slip_angle_rear) > model.fr_max
    return front, rear, abs(tf.Frx + tf.Ffx) >= model.frx_max


def _near_kink(model, x, u, h) -> bool:
    """True when a step of h could cross a switch of the piecewise model (regime borders)."""
    for i in range(NX + 2):
        for sign in (-1, 1):
            xp, up = x.copy(), u.copy()
            if i < NX:
                xp[i] += sign * 2 * h
            else:
                up[i - NX] += sign * 2 * h
            if _regime(model, xp, up) != _regime(model, x, u):
                return True
            if (abs(xp[1]) > model.vx_min) != (abs(x[1]) > model.vx_min):
                return True
            if (abs(xp[1]) > model.c0_ramp) != (abs(x[1]) > model.c0_ramp):
                return True
            if (abs(up[0]) > model.deadzone) != (abs(u[0]) > model.deadzone):
                return True
            tp, t0 = model.tyre_forces(xp, up), model.tyre_forces(x, u)
            rho, rho0 = (tp.Frx + tp.Ffx) / model.frx_max, (t0.Frx + t0.Ffx) / model.frx_max
            if (abs(rho) >= model.ratio_max) != (abs(rho0) >= model.ratio_max):
                return True
    return False


def _fd(model, x, u, h):
    a = np.zeros((NX, NX))
    b = np.zeros((NX, 2))
    for i in range(NX):
        e = np.zeros(NX)
        e[i] = h
        a[:, i] = (model.derivatives(x + e, u) - model.derivatives(x - e, u)) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        b[:, j] = (model.derivatives(x, u + e) - model.derivatives(x, u - e)) / (2 * h)
    return a, b


def test_jacobians_match_finite_differences_in_every_regime(model, rng):
    h = 1e-6
    seen: dict[tuple[bool, bool, bool], int] = {}
    checked = 0
    while checked < 600:
        vx = rng.choice([rng.uniform(0.4, 3.5), rng.uniform(-1.5, -0.4), rng.uniform(-0.25, 0.25)])
        x = np.array([rng.uniform(-2, 2), vx, rng.uniform(-2, 2), rng.uniform(-1, 1),
                      rng.uniform(-7, 7), rng.uniform(-8, 8)])
        u = np.array([rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)])
        if _near_kink(model, x, u, h):
            continue
        a, b = model.jacobians(x, u)
        a_fd, b_fd = _fd(model, x, u, h)
        scale_a = np.maximum(1.0, np.abs(a_fd))
        scale_b = np.maximum(1.0, np.abs(b_fd))
        assert np.all(np.abs(a - a_fd) / scale_a < 1e-4), (x, u, a - a_fd)
        assert np.all(np.abs(b - b_fd) / scale_b < 1e-4), (x, u, b - b_fd)
        reg = _regime(model, x, u)
        seen[reg] = seen.get(reg, 0) + 1
        checked += 1
    # all four lateral saturation regimes (chapter 4.2), with and without a saturated motor
    lateral = {(f, r) for f, r, _ in seen}
    assert lateral == {(False, False), (True, False), (False, True), (True, True)}, seen
    assert any(m for *_, m in seen) and any(not m for *_, m in seen), seen


def test_a_reused_jacobian_array_gives_the_same_product(model):
    """The EKF keeps one F array: a second sub-stepped predict must not see the first one's
    fill-in (entries a single Euler step leaves at identity)."""
    u = np.array([0.4, 0.1])
    for substeps in (1, 3):
        F = np.eye(NX)
        model.step_jacobian_into(np.array([0.1, 1.3, -0.2, 0.05, 0.4, 1.0]), u, 0.01,
                                 substeps, F)
        x = np.array([0.3, 2.0, 0.1, -0.1, 1.2, -2.0])
        model.step_jacobian_into(x, u, 0.01, substeps, F)
        fresh = np.eye(NX)
        model.step_jacobian_into(x, u, 0.01, substeps, fresh)
        np.testing.assert_array_equal(F, fresh)


def test_discrete_jacobian_is_the_product_of_euler_steps(model, rng):
    for substeps in (1, 3):
        x = np.array([0.1, 1.3, -0.2, 0.05, 0.4, 1.0])
        u = np.array([0.4, 0.1])
        F = np.eye(NX)
        x_next = model.step_jacobian_into(x, u, 0.01, substeps, F)
        np.testing.assert_allclose(x_next, model.step(x, u, 0.01, substeps), rtol=1e-12)
        h = 1e-7
        F_fd = np.zeros((NX, NX))
        for i in range(NX):
            e = np.zeros(NX)
            e[i] = h
            F_fd[:, i] = (model.step(x + e, u, 0.01, substeps)
                          - model.step(x - e, u, 0.01, substeps)) / (2 * h)
        np.testing.assert_allclose(F, F_fd, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("vx", [0.0, 0.1, -0.1])
def test_jacobians_at_low_speed_are_finite_and_match(model, vx):
    x = np.array([0.0, vx, 0.0, 0.02, 0.1, 0.3])
    u = np.array([0.0, 0.05])
    a, b = model.jacobians(x, u)
    a_fd, b_fd = _fd(model, x, u, 1e-7)
    np.testing.assert_allclose(a, a_fd, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(b, b_fd, rtol=1e-4, atol=1e-4)


def test_linearise_many_matches_one_point_at_a_time(model, rng):
    """The MPC's batched linearisation: the same dx/dt, A and B as linearise, point by point."""
    xs = np.column_stack([rng.uniform(-1, 1, 12), rng.uniform(-0.5, 3.0, 12),
                          rng.uniform(-1, 1, 12), rng.uniform(-0.5, 0.5, 12),
                          rng.uniform(-4, 4, 12), rng.uniform(-6, 6, 12)])
    us = np.column_stack([rng.uniform(-0.1, 1.0, 12), rng.uniform(-0.35, 0.35, 12)])
    xdot, a, b = model.linearise_many(xs, us)
    for k in range(len(xs)):
        xd1, a1, b1 = model.linearise(xs[k].tolist(), us[k].tolist())
        assert np.allclose(xdot[k], xd1) and np.allclose(a[k], a1) and np.allclose(b[k], b1)

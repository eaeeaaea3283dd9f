"""The IMM blend of the dynamic and the kinematic EKF: the model's accuracy where it fits, a
kinematic filter's where it does not, and a bounded estimate throughout."""

import numpy as np
import pytest
from helpers import MISMATCH

from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.imm import IMMFilter, KinematicMode
from orca_estimator.filters.kalman import Filter
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import make_scenario


@pytest.fixture(scope="module")
def limit_run():
    return make_scenario("limit", 4, duration_s=12.0).run(4)


def _scores(params, run):
    imm = params.replace(**{"filter.imm_enabled": True})
    return {name: score(run_estimator(cls(p), run), run) for name, cls, p in (
        ("dynamic", ThesisEKF, params), ("kinematic", KinematicMode, params),
        ("imm", IMMFilter, imm))}


def test_imm_keeps_the_models_accuracy_where_the_model_fits(params, limit_run):
    s = _scores(params, limit_run)
    assert isinstance(IMMFilter(params), Filter)
    assert s["imm"]["rmse_slip_rear_deg"] < 1.3 * s["dynamic"]["rmse_slip_rear_deg"], s
    assert s["imm"]["rmse_slip_rear_deg"] < 0.7 * s["kinematic"]["rmse_slip_rear_deg"], s


def test_imm_is_no_worse_than_kinematic_when_the_model_is_wrong(params, limit_run):
    s = _scores(params.replace(**MISMATCH), limit_run)
    for q in ("rmse_vy", "rmse_yaw_rate", "rmse_slip_rear_deg"):
        assert s["imm"][q] <= 1.05 * s["kinematic"][q], (q, s)
        assert s["imm"][q] < s["dynamic"][q], (q, s)
    assert not s["imm"]["diverged"]


def test_mode_probabilities_follow_the_fit(params, limit_run):
    probs = {}
    for name, p in (("fits", params), ("wrong", params.replace(**MISMATCH))):
        f = IMMFilter(p.replace(**{"filter.imm_enabled": True}))
        est = run_estimator(f, limit_run)
        probs[name] = float(np.mean(est.extras["model_probability"][200:]))
    assert probs["fits"] > 0.9 and probs["wrong"] < probs["fits"], probs


def test_an_uncertain_input_reaches_the_dynamic_mode_only(params):
    """add_input_noise: the dynamic mode's rates grow; the kinematic mode has no input, and
    the blend's covariance is the modes' again."""
    imm = IMMFilter(params)
    imm.initialize(np.zeros(3))
    for m in imm.modes:
        m.x = np.array([0.0, 1.0, 0.0, 0.05, 0.0, 0.5])
    imm._combine()
    before = [m.P.copy() for m in imm.modes]
    imm.add_input_noise(np.array([0.1, 0.0]), np.array([0.6, 0.2]), 0.01)
    dyn, kin = (m.P - b for m, b in zip(imm.modes, before))
    assert dyn[1, 1] > 0.0 and dyn[5, 5] > 0.0
    assert not kin.any()
    expected = IMMFilter(params)
    expected.modes, expected.mu = imm.modes, imm.mu
    expected._combine()
    np.testing.assert_array_equal(imm.P, expected.P)


def test_the_kinematic_modes_lateral_noise_is_its_own(params):
    """Car-frame vy barely changes while a car turns at a steady speed, vx changes with the
    throttle: with the lateral white-noise acceleration a tenth of the longitudinal one, the
    kinematic mode's vy is closer to the truth and its vx no worse."""
    run = make_scenario("nominal", 4, duration_s=12.0).run(4)
    s = {}
    for ay in (3.0, 0.3):
        p = params.replace(**{"filter.imm_sigma_accel_x_mps2": 3.0,
                              "filter.imm_sigma_accel_y_mps2": ay})
        s[ay] = score(run_estimator(KinematicMode(p), run), run)
    assert s[0.3]["rmse_vy"] < 0.8 * s[3.0]["rmse_vy"], s
    assert s[0.3]["rmse_vx"] < 1.05 * s[3.0]["rmse_vx"], s


def test_a_restored_state_carries_the_adaptive_noise(params):
    """get_state/set_state (the pipeline's history, for late measurements) keep the kinematic
    mode's mean NIS: a filter set back to a state goes on exactly as it did from there."""
    from orca_estimator.filters.kalman import step

    run = make_scenario("envelope", 1, duration_s=6.0).run(1)
    p = params.replace(**{**MISMATCH, "filter.imm_enabled": True,
                          "filter.imm_sigma_accel_y_mps2": 0.3,
                          "filter.imm_sigma_yaw_accel_rad_s2": 3.0,
                          "filter.imm_adaptive_tau_s": 0.1})
    f = IMMFilter(p)
    u, dt, k0 = np.zeros(2), 0.01, 400  # k0: within the spin, where the noise is raised
    for k in range(k0):
        step(f, run.cam_z[k], u, dt if k else 0.0)
    saved = f.get_state()
    assert saved.memory[3][0] > 3.0  # the mean NIS is above its expectation here
    first = [step(f, run.cam_z[k], u, dt).x for k in range(k0, k0 + 50)]
    f.set_state(saved)
    again = [step(f, run.cam_z[k], u, dt).x for k in range(k0, k0 + 50)]
    np.testing.assert_array_equal(np.array(first), np.array(again))


def test_a_frame_continues_the_track_only_as_a_car_can_move(params):
    """_continues: a frame on from the two admitted before it, evenly spaced, with a second
    difference a car can make, continues the camera's track; a 1 cm jump (a step of the
    level), a 0.1 rad jump of the yaw, a frame after a gap, or with the bound at 0 does not."""
    p = params.replace(**{"filter.imm_enabled": True})
    f = IMMFilter(p)
    f.initialize(np.array([0.0, 0.0, 0.0]))
    dt = 0.01
    for k in (1, 2):  # a car at 2 m/s turning at 1 rad/s
        f.predict(np.zeros(2), dt)
        f.update_pose(np.array([0.02 * k, 0.0, 0.01 * k]))
    f.predict(np.zeros(2), dt)
    track = f._track
    on = np.array([0.06, 0.0, 0.03])
    assert len(track[0]) == 2 and f._continues(on)
    assert f._continues(on + [0.0, 0.001, 0.005])  # 10 m/s^2 and 50 rad/s^2 more
    assert not f._continues(on + [0.0, 0.01, 0.0])
    assert not f._continues(on + [0.0, 0.0, 0.1])
    f.predict(np.zeros(2), dt)  # a frame missed: the next is 2 frames on
    assert not f._continues(on + [0.02, 0.0, 0.01])
    off = IMMFilter(p.replace(**{"filter.gate_continue_accel_mps2": 0.0}))
    off._track = track
    assert not off._continues(on)

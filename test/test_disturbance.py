"""The model's own error as filter states (noise.disturbance_*, filters/fusion_ekf.py): on the
simulated car (Pacejka plant) estimated with a mis-identified model, and along the horizon."""

import numpy as np
import pytest

from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.horizon import predict_horizon
from orca_estimator.filters.imm import IMMFilter
from orca_estimator.filters.kalman import Disturbance
from orca_estimator.sim.scenarios import make_scenario

YAW = {"noise.disturbance_yaw_accel_std_rad_s2": 20.0}
ALL = {**YAW, "noise.disturbance_accel_x_std_mps2": 1.0,
       "noise.disturbance_accel_y_std_mps2": 1.0}


@pytest.fixture(scope="module")
def limit_run():
    return make_scenario("limit", 3, duration_s=15.0).run(3)


@pytest.fixture
def misidentified(params):
    """The car's parameters as a first identification might get them wrong: the inertia 1.5x,
    the rear cornering stiffness 0.7x."""
    return params.replace(**{
        "vehicle.inertia_z_kg_m2": 1.5 * params.vehicle.inertia_z_kg_m2,
        "tyres.cornering_stiffness_rear_n_per_rad":
            0.7 * params.tyres.cornering_stiffness_rear_n_per_rad})


def test_the_states_appear_only_when_asked(params):
    assert FusionEKF(params).nx == 6
    assert FusionEKF(params.replace(**YAW)).nx == 7
    assert FusionEKF(params.replace(**ALL)).nx == 9
    # with the IMU, its d_ax and d_ay are the accelerations' disturbance: only d_r is added
    imu = params.replace(**{**ALL, "sensors.imu_enabled": True})
    assert FusionEKF(imu).nx == 6 + 5 + 1
    assert IMMFilter(params.replace(**ALL)).nx == 9


def test_a_yaw_disturbance_state_takes_up_a_misidentified_yaw_moment(params, misidentified,
                                                                     limit_run):
    wrong = score(run_estimator(FusionEKF(misidentified), limit_run), limit_run)
    with_d = score(run_estimator(FusionEKF(misidentified.replace(**YAW)), limit_run), limit_run)
    for q in ("rmse_yaw_rate", "rmse_slip_rear_deg", "rmse_vy"):
        assert with_d[q] < 0.7 * wrong[q], (q, with_d, wrong)
    assert not with_d["diverged"]
    # where the model is right, the state costs little: it is a prior, not a second model
    right = score(run_estimator(FusionEKF(params), limit_run), limit_run)
    right_d = score(run_estimator(FusionEKF(params.replace(**YAW)), limit_run), limit_run)
    assert right_d["rmse_yaw_rate"] < 1.15 * right["rmse_yaw_rate"], (right_d, right)


def test_the_horizon_carries_the_disturbance_and_lets_it_decay(params):
    from orca_estimator.core.model import SingleTrackModel

    model = SingleTrackModel(params)
    x0 = np.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.5])
    u = (0.3, 0.1)
    plain = predict_horizon(model, x0, 0.0, u, 10, 0.01)
    fast = Disturbance(yaw=20.0, tau_xy_s=0.02, tau_yaw_s=0.02)
    slow = Disturbance(yaw=20.0, tau_xy_s=10.0, tau_yaw_s=10.0)
    h_fast, h_slow = (predict_horizon(model, x0, 0.0, u, 10, 0.01, disturbance=d)
                      for d in (fast, slow))
    # the first step adds Ts d_r to the yaw rate, before the model can react
    assert h_slow.x[1, 5] - plain.x[1, 5] == pytest.approx(0.01 * 20.0, rel=1e-9)
    assert h_fast.x[1, 5] - plain.x[1, 5] == pytest.approx(0.01 * 20.0, rel=1e-9)
    # a disturbance that decays fast adds less yaw than one that persists
    gain_fast, gain_slow = (h.x[-1, 4] - plain.x[-1, 4] for h in (h_fast, h_slow))
    assert 0.0 < gain_fast < 0.5 * gain_slow

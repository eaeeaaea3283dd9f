"""The horizon's own one-step error, averaged (filters/horizon.py HorizonBias,
PipelineConfig.horizon_bias_tau_s): zero where the horizon predicts right, the plant's missing
acceleration where it does not, and on the simulated car with a mis-identified model a better
100 ms horizon against the truth. And the horizon blended with constant turn rate by their
recent errors (HorizonBlend, horizon_blend_tau_s)."""

import dataclasses

import numpy as np
import pytest

from orca_estimator.core.model import SingleTrackModel
from orca_estimator.eval.evaluation import run_pipeline
from orca_estimator.filters.horizon import (
    Horizon,
    HorizonBias,
    HorizonBlend,
    ctrv_poses,
    predict_horizon,
)
from orca_estimator.filters.kalman import Disturbance
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

TS = 0.01
U = (0.3, 0.15)
EXTRA = np.array([0.4, -0.6, 3.0])  # what the plant has and the model lacks [m/s^2, rad/s^2]


def _one_step(model):
    def step(x0, t0, dt, d):
        return predict_horizon(model, x0, t0, U, 1, dt, 2, d).x[1]
    return step


def _drive(bias: HorizonBias, model, plant_extra: np.ndarray, frames: int,
           gap_at: int | None = None) -> np.ndarray:
    """A plant that is the horizon's model plus plant_extra, observed frame by frame."""
    step = _one_step(model)
    x, t = np.array([0.0, 1.5, 0.0, 0.05, 0.0, 0.8]), 0.0
    none = Disturbance()
    values = []
    for k in range(frames):
        dt = 0.2 if k == gap_at else TS
        x = step(x, t, dt, none)
        x[[1, 3, 5]] += dt * plant_extra
        t += dt
        bias.observe(t, x, none, step)
        values.append(bias.value.copy())
    return np.array(values)


def test_where_the_horizon_predicts_right_the_bias_stays_zero(params):
    values = _drive(HorizonBias(1.0), SingleTrackModel(params), np.zeros(3), 200)
    assert np.max(np.abs(values)) < 1e-9


def test_it_learns_what_the_plant_adds_and_the_horizon_then_follows_the_plant(params):
    model = SingleTrackModel(params)
    bias = HorizonBias(0.2)
    values = _drive(bias, model, EXTRA, 300)  # 3 s, 15 averaging times
    assert values[-1] == pytest.approx(EXTRA, rel=1e-3)
    assert np.abs(values[10] - EXTRA).max() > 0.3 * np.abs(EXTRA).max()  # it is an average
    # the horizon with the bias follows the plant over 100 ms; without it, it does not
    x0 = np.array([0.0, 1.5, 0.0, 0.05, 0.0, 0.8])
    plant, x = [x0], x0.copy()
    for _ in range(10):
        x = _one_step(model)(x, 0.0, TS, Disturbance())
        x[[1, 3, 5]] += TS * EXTRA
        plant.append(x)
    held = Disturbance(tau_xy_s=np.inf, tau_yaw_s=np.inf)
    with_bias = predict_horizon(model, x0, 0.0, U, 10, TS, 2, bias.applied(held)).x
    without = predict_horizon(model, x0, 0.0, U, 10, TS, 2, held).x
    assert np.abs(with_bias[-1] - plant[-1]).max() < 1e-3 * np.abs(without[-1] - plant[-1]).max()


def test_a_gap_is_not_averaged_and_reset_starts_again(params):
    model = SingleTrackModel(params)
    bias = HorizonBias(0.5)
    values = _drive(bias, model, EXTRA, 50, gap_at=30)
    assert np.array_equal(values[30], values[29])  # the 0.2 s step: another prediction
    assert not np.array_equal(values[31], values[30])
    bias.reset()
    assert not bias.value.any()
    bias.observe(1.0, np.zeros(6), Disturbance(), _one_step(model))  # a first frame: no step
    assert not bias.value.any()


def _misidentified(params):
    """The inertia 1.5x and the rear cornering stiffness 0.7x, with a yaw disturbance state."""
    return params.replace(**{
        "vehicle.inertia_z_kg_m2": 1.5 * params.vehicle.inertia_z_kg_m2,
        "tyres.cornering_stiffness_rear_n_per_rad":
            0.7 * params.tyres.cornering_stiffness_rear_n_per_rad,
        "noise.disturbance_yaw_accel_std_rad_s2": 5.0})


def _sim_horizon_error(p, run, **config) -> float:
    """RMS distance of the 100 ms horizon's end from the simulated car's true position [m]."""
    car = CarEstimator(p, dataclasses.replace(PipelineConfig(), **config))
    log = run_pipeline(car, run, imu=False, wheel=False, horizon_steps=10)
    keep = (log.t > 1.0) & (log.t + 10 * TS < run.t[-1])
    truth = run.x[run.truth_index(log.t[keep] + 10 * TS)][:, [0, 2]]
    err = np.hypot(*(log.extras["horizon_xy"][keep, -1] - truth).T)
    return float(np.sqrt(np.mean(err**2)))


def test_on_the_simulated_car_the_horizon_gets_closer_to_the_truth(params):
    """The simulated car (Pacejka plant, not the filter's tyre law), estimated with its own
    parameters and with the inertia 1.5x and the rear cornering stiffness 0.7x (with a yaw
    disturbance state): the 100 ms horizon's end against the true position, with and without
    the bias."""
    run = make_scenario("limit", 3, duration_s=12.0).run(3)
    for p in (params, _misidentified(params)):
        off = _sim_horizon_error(p, run, horizon_bias_tau_s=0.0)
        on = _sim_horizon_error(p, run, horizon_bias_tau_s=0.3)
        assert on < 0.96 * off, (on, off)


def _straight_horizon(x0: np.ndarray, t0: float, along_error_m: float) -> Horizon:
    """CTRV's path from x0 over 100 ms, its end along_error_m ahead along the heading."""
    t = t0 + TS * np.arange(11)
    poses = ctrv_poses(x0, t - t0)
    x = np.tile(x0, (11, 1))
    x[:, 0], x[:, 2], x[:, 4] = poses[:, 0], poses[:, 1], poses[:, 2]
    frac = np.arange(11) / 10.0
    x[:, 0] += along_error_m * frac * np.cos(x0[4])
    x[:, 2] += along_error_m * frac * np.sin(x0[4])
    return Horizon(t, x, np.zeros(11), np.zeros(11), (0.0, 0.0))


def test_the_blend_weights_each_component_by_how_each_predictor_did():
    """A car on a straight line at 2 m/s: constant turn rate predicts it exactly; the model
    runs 1 cm ahead. Judged frame by frame, the along-track weight goes to CTRV (0), and the
    blended horizon's end is CTRV's; across and in yaw the two agree, so nothing is learnt
    there and the model's weight stays 1. A reset forgets."""
    blend = HorizonBlend(1.0)
    heading, v = 0.3, 2.0
    assert blend.weights() == (1.0, 1.0, 1.0)
    for k in range(300):
        t = k * TS
        x = np.array([v * t * np.cos(heading), v * np.cos(0.0), v * t * np.sin(heading), 0.0,
                      heading, 0.0])
        blend.observe(t, x, TS)
        out = blend.blend(_straight_horizon(x, t, 0.01), x)
    w = blend.weights()
    assert w[0] < 1e-6 and w[1] == 1.0 and w[2] == 1.0
    end_ctrv = ctrv_poses(x, np.array([0.1]))[0]
    assert np.hypot(out.x[-1, 0] - end_ctrv[0], out.x[-1, 2] - end_ctrv[1]) < 1e-9
    blend.reset()
    assert blend.weights() == (1.0, 1.0, 1.0)


@pytest.mark.parametrize("model", ["right", "wrong"])
def test_on_the_simulated_car_the_blend_keeps_a_good_model_and_helps_a_wrong_one(params, model):
    """The simulated car (Pacejka plant), estimated with its own parameters: the blend costs
    the 100 ms horizon at most 3 %. With the inertia 1.5x and the rear cornering stiffness
    0.7x, it makes it better than the model's alone."""
    p = params if model == "right" else _misidentified(params)
    run = make_scenario("nominal", 3, duration_s=12.0).run(3)
    off = _sim_horizon_error(p, run, horizon_blend_tau_s=0.0)
    on = _sim_horizon_error(p, run, horizon_blend_tau_s=2.0)
    if model == "right":
        assert on < 1.03 * off, (on, off)
    else:
        assert on < 0.93 * off, (on, off)

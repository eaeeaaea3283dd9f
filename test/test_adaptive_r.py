"""R raised from the camera's own noise (filters/adaptive_r.py): it finds the noise under
motion, keeps the file's R where the camera is as good as the file says, shrugs off single
outliers and gaps, and keeps the IMM on the car when the camera is noisier than R."""

import dataclasses
import math

import numpy as np
import pytest

from orca_estimator.core.params import NoiseParams
from orca_estimator.eval.evaluation import run_pipeline, score
from orca_estimator.filters.adaptive_r import CameraNoiseTracker
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

NOISE = NoiseParams(r_px_m2=1e-8, r_py_m2=1e-8, r_yaw_rad2=1e-6, camera_noise_tau_s=1.0)
R_STD = np.sqrt([1e-8, 1e-8, 1e-6])


def _path(n: int, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """A car that speeds up and weaves through a turn, yaw running past +-pi."""
    t = np.arange(n) * dt
    v = 1.0 + 0.5 * t / t[-1]
    yaw = 0.8 * t + 0.3 * np.sin(2.0 * t)
    x, y = np.cumsum(v * np.cos(yaw)) * dt, np.cumsum(v * np.sin(yaw)) * dt
    return t, np.stack([x, y, yaw], axis=1)


def _feed(tracker, t, z):
    for tk, zk in zip(t, z):
        scale = tracker.add(float(tk), (float(zk[0]), float(zk[1]),
                                        math.remainder(float(zk[2]), 2 * math.pi)))
    return np.array(scale)


def test_the_tracker_finds_white_noise_under_motion(rng):
    t, z = _path(600)
    noisy = z + rng.normal(0.0, 1.0, z.shape) * 4.0 * R_STD  # 16x the file's variance
    assert _feed(CameraNoiseTracker(NOISE, 0.01), t, noisy) == pytest.approx(16.0, rel=0.3)
    # a camera as good as the file, or better, and the motion alone: R stays the file's
    quiet = z + rng.normal(0.0, 1.0, z.shape) * 0.5 * R_STD
    assert np.all(_feed(CameraNoiseTracker(NOISE, 0.01), t, quiet) == 1.0)
    assert np.all(_feed(CameraNoiseTracker(NOISE, 0.01), t, z) == 1.0)


def test_an_outlier_or_a_gap_barely_moves_it(rng):
    t, z = _path(600)
    z = z + rng.normal(0.0, 1.0, z.shape) * 0.5 * R_STD
    jumped = z.copy()
    jumped[300, :2] += 0.05  # a 5 cm outlier, 500 sigma
    jumped[400:, 2] += 0.5  # the tracker's yaw steps for good
    tr = CameraNoiseTracker(NOISE, 0.01)
    worst = 1.0
    for tk, zk in zip(t, jumped):
        worst = max(worst, max(tr.add(float(tk), tuple(map(float, zk)))))
    assert worst < 1.5
    # 0.2 s without frames while the car drives on: no third difference spans the gap
    keep = (t < 2.0) | (t > 2.2)
    assert np.all(_feed(CameraNoiseTracker(NOISE, 0.01), t[keep], z[keep]) == 1.0)


def test_a_dropped_frame_is_not_taken_for_noise(rng):
    """Across one missing frame the third difference would keep a frame's travel (10 mm at
    1 m/s, 100x the noise): the frames must be evenly spaced, so it starts a new chain."""
    t, z = _path(600)
    z = z + rng.normal(0.0, 1.0, z.shape) * 2.0 * R_STD
    keep = np.ones(len(t), bool)
    keep[::25] = False  # a frame in 25 lost
    found = []
    for k in (np.ones(len(t), bool), keep):
        tracker = CameraNoiseTracker(NOISE, 0.01)
        _feed(tracker, t[k], z[k])
        found.append(np.array(tracker.var))
    assert found[1] == pytest.approx(found[0], rel=0.15)


@pytest.fixture(scope="module")
def noisy_runs():
    """A simulated run (Pacejka plant), and the same with the camera 4x noisier than R."""
    from orca_estimator.core.params import default_params_path, load_params

    params = load_params(default_params_path())
    run = make_scenario("nominal", 3, duration_s=10.0).run(3)
    n = params.noise
    std = np.sqrt([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2])
    z = run.cam_z + np.random.default_rng(7).normal(0.0, 1.0, run.cam_z.shape) * 4.0 * std
    return run, dataclasses.replace(run, cam_z=z)


def test_with_a_noisy_camera_the_imm_follows_the_car_not_the_noise(params, noisy_runs):
    """With R 16x too small, the IMM's mode likelihoods swing on noise and its yaw rate is off
    by rad/s; with R tracked it is about as good as with a camera that matches R."""
    clean, noisy = noisy_runs
    scores = {}
    for tau in (0.0, 1.0):
        p = params.replace(**{"filter.imm_enabled": True, "noise.camera_noise_tau_s": tau})
        for name, run in (("clean", clean), ("noisy", noisy)):
            car = CarEstimator(p, PipelineConfig())
            scores[tau, name] = score(run_pipeline(car, run, imu=False, wheel=False), run)
            if tau and name == "noisy":
                assert min(car.camera_noise_scale) > 8.0
    fixed, tracked = scores[0.0, "noisy"], scores[1.0, "noisy"]
    for q in ("rmse_vy", "rmse_yaw_rate", "rmse_slip_rear_deg"):
        assert tracked[q] < 0.2 * fixed[q], (q, tracked, fixed)
        assert tracked[q] < 3.0 * scores[0.0, "clean"][q], (q, tracked)
        # where the camera matches R, tracking it changes next to nothing
        assert scores[1.0, "clean"][q] == pytest.approx(scores[0.0, "clean"][q], rel=0.03)
    assert not tracked["diverged"]


def test_late_frames_meet_the_r_they_would_have_met_in_order(params, noisy_runs):
    """R follows the frames in time order, whatever order they arrive in: delivered up to
    30 ms late, inserted and re-run, the noisy run ends in the in-order state exactly."""
    _, noisy = noisy_runs
    a, b = CarEstimator(params), CarEstimator(params)
    run_pipeline(a, noisy, imu=False, wheel=False)
    run_pipeline(b, noisy, imu=False, wheel=False, late_max_s=0.03, seed=5)
    assert b.counters.late_inserted > 50 and b.counters.rejected_out_of_order == 0
    assert min(a.camera_noise_scale) > 8.0 and a.camera_noise_scale == b.camera_noise_scale
    np.testing.assert_array_equal(b.ekf.x, a.ekf.x)

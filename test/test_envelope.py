"""Out of the model's envelope: a spin (up to ~27 rad/s, 90 deg of slip), a sideways slide and
rolling backwards, on the simulator's Pacejka plant. The estimate stays bounded and within
0.5 s of the car gripping again it is as good as before the spin. The IMM never restarts; the
plain EKF, whose model cannot follow a spin, restarts from the camera (counted) where, after a
run of refused frames, the next is far beyond the gate: better than forcing it in."""

import math

import numpy as np
import pytest
from helpers import MISMATCH

from orca_estimator.eval.evaluation import run_pipeline, state_errors
from orca_estimator.pipeline import CarEstimator
from orca_estimator.sim.scenarios import make_scenario

GRIP_SLIP_RAD = math.radians(5.0)  # "gripping": rear slip below this for GRIP_HOLD_S
GRIP_HOLD_S = 0.3


def _grip_time(run, t_from: float) -> float:
    idx = run.truth_index(run.cam_t)
    ok = np.abs(run.slip_angle_rear[idx]) < GRIP_SLIP_RAD
    hold = int(GRIP_HOLD_S / 0.01)
    return next(float(run.cam_t[k]) for k in np.flatnonzero(run.cam_t >= t_from)
                if ok[k:k + hold].all())


# the model's error as states (noise.disturbance_*): they must not carry a spin into the grip
DISTURBANCES = {"noise.disturbance_yaw_accel_std_rad_s2": 20.0,
                "noise.disturbance_accel_x_std_mps2": 1.0,
                "noise.disturbance_accel_y_std_mps2": 1.0}


@pytest.mark.parametrize("variant", ["ekf", "imm", "imm+disturbances"])
@pytest.mark.parametrize("seed", [1, 2])
def test_a_spin_slide_and_reverse_stay_bounded_and_recover(params, seed, variant):
    sc = make_scenario("envelope", seed, duration_s=9.0)
    run = sc.run(seed)
    assert run.x[:, 1].min() < -0.3 and np.abs(run.x[:, 5]).max() > 15.0  # it did leave
    extra = DISTURBANCES if variant.endswith("disturbances") else {}
    car = CarEstimator(params.replace(**{"filter.imm_enabled": variant != "ekf", **extra}))
    log = run_pipeline(car, run, imu=False, wheel=False)
    assert np.all(np.isfinite(log.x))
    f = params.filter
    assert np.abs(log.x[:, [1, 3]]).max() < f.max_speed_mps
    assert np.abs(log.x[:, 5]).max() < f.max_yaw_rate_rad_s
    assert car.counters.resets == 0
    assert car.counters.divergences <= (3 if variant == "ekf" else 0)
    err = state_errors(log, run)
    t_grip = _grip_time(run, sc.override.end_s)
    before = (log.t >= 1.0) & (log.t < sc.override.phases[0][0])
    after = (log.t >= t_grip + 0.5) & (log.t < t_grip + 2.0)
    for i, floor in ((1, 0.02), (3, 0.02), (5, 0.2)):  # vx, vy, yaw rate
        rms_after = float(np.sqrt(np.mean(err[after, i] ** 2)))
        rms_before = float(np.sqrt(np.mean(err[before, i] ** 2)))
        assert rms_after < max(1.5 * rms_before, floor), (i, rms_after, rms_before)


TIGHT = {"filter.imm_enabled": True, "filter.imm_sigma_accel_y_mps2": 0.3,
         "filter.imm_sigma_yaw_accel_rad_s2": 3.0}
NO_CONTINUE = {"filter.gate_continue_accel_mps2": 0.0}


@pytest.mark.parametrize("seed", [1, 2])
def test_an_adaptive_kinematic_mode_follows_a_spin_a_tight_one_loses(params, seed):
    """A model that does not fit leaves the spin to the IMM's kinematic mode. With its lateral
    and yaw-rate noise tight (a tenth of the defaults) and fixed, it cannot follow: both modes
    miss the frames and the filter diverges. With that noise raised by its own innovations
    (filter.imm_adaptive_tau_s) it follows the spin: no divergence, no frame refused. (With
    the gate's admission of frames that continue the camera's track off, which would follow
    the spin too: the next test.)"""
    sc = make_scenario("envelope", seed, duration_s=9.0)
    run = sc.run(seed)
    out = {}
    for tau in (0.0, 0.1):
        p = params.replace(**{**MISMATCH, **TIGHT, **NO_CONTINUE,
                              "filter.imm_adaptive_tau_s": tau})
        car = CarEstimator(p)
        log = run_pipeline(car, run, imu=False, wheel=False)
        err = state_errors(log, run)
        ok = np.all(np.isfinite(err), axis=1)
        out[tau] = (car.counters, float(np.sqrt(np.mean(err[ok, 5] ** 2))))
    (fixed, r_fixed), (adaptive, r_adaptive) = out[0.0], out[0.1]
    assert fixed.divergences >= 1 and fixed.gated >= 5, fixed  # the spin bites
    assert adaptive.divergences == 0 and adaptive.gated == 0 and adaptive.resets == 0, adaptive
    assert r_adaptive < 0.8 * r_fixed, (r_adaptive, r_fixed)


@pytest.mark.parametrize("seed", [1, 2])
def test_frames_that_continue_the_cameras_track_are_the_cars_motion(params, seed):
    """The spin again, with the tight kinematic noise fixed: both modes miss the frames. Each
    of them moves on from the two before it as a car can (filter.gate_continue_*), so it is
    the car that moved, not an outlier: admitted, the filter follows the spin with no frame
    refused and no divergence, where the gate alone refuses them until the filter diverges.
    The same gate still refuses what jumps: a 2 cm outlier in the spin, and a 0.5 rad one."""
    sc = make_scenario("envelope", seed, duration_s=9.0)
    run = sc.run(seed)
    out = {}
    for name, extra in (("gate alone", NO_CONTINUE), ("continued", {})):
        p = params.replace(**{**MISMATCH, **TIGHT, **extra, "filter.imm_adaptive_tau_s": 0.0})
        car = CarEstimator(p)
        log = run_pipeline(car, run, imu=False, wheel=False)
        err = state_errors(log, run)
        ok = np.all(np.isfinite(err), axis=1)
        out[name] = (car.counters, float(np.sqrt(np.mean(err[ok, 5] ** 2))))
    (alone, r_alone), (cont, r_cont) = out["gate alone"], out["continued"]
    assert alone.divergences >= 1 and alone.gated >= 5, alone
    assert cont.divergences == 0 and cont.gated == 0 and cont.resets == 0, cont
    assert r_cont < 0.9 * r_alone, (r_cont, r_alone)
    # outliers inside the spin still jump from the track: refused
    spin = np.flatnonzero(run.cam_t > sc.override.phases[0][0] + 0.3)[:50]
    bad = run.cam_z.copy()
    bad[spin[10], 0] += 0.02
    bad[spin[30], 2] += 0.5
    car = CarEstimator(params.replace(**{**MISMATCH, **TIGHT,
                                         "filter.imm_adaptive_tau_s": 0.0}))
    import copy
    spoilt = copy.copy(run)
    spoilt.cam_z = bad
    run_pipeline(car, spoilt, imu=False, wheel=False)
    assert car.counters.gated >= 2 and car.counters.divergences == 0, car.counters

"""The real-data scoring (eval/real_data.py): the smoothing-derivative reference recovers a known
motion from noisy marker poses, better than causal differencing does."""

import math

import numpy as np

from orca_estimator.core.params import MarkerParams
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.pose_smoothing import smooth
from orca_estimator.pipeline import PipelineConfig


def _circle(params, rng, noise=(1e-4, 1e-3)):
    """A car on a circle at 2 m/s, 2 rad/s, sliding at vy = 0.1 m/s, seen through a marker
    2 cm ahead of the CoG, with white pose noise."""
    t = 1.7e9 + np.arange(1000) * 0.01
    s = t - t[0]
    vx, vy, r = 2.0, 0.1, 2.0
    yaw = r * s
    speed = math.hypot(vx, vy)
    course = yaw + math.atan2(vy, vx)
    x = speed / r * np.sin(course)
    y = -speed / r * np.cos(course)
    marker = MarkerParams(x_m=0.02, y_m=-0.01, yaw_offset_rad=0.0)
    z = np.c_[x + np.cos(yaw) * 0.02 + np.sin(yaw) * 0.01,
              y + np.sin(yaw) * 0.02 - np.cos(yaw) * 0.01, yaw]
    z += rng.standard_normal(z.shape) * [noise[0], noise[0], noise[1]]
    from orca_estimator.filters.camera import cog_pose
    cog = np.array([cog_pose(zz, marker) for zz in z])
    cog[:, 2] = np.unwrap(cog[:, 2])
    truth = np.c_[np.full(len(t), vx), np.full(len(t), vy), np.full(len(t), r),
                  np.full(len(t), math.atan2(params.vehicle.lr_m * r - vy, vx))]
    return rd.Recording(t, z, cog), truth


def test_reference_recovers_the_motion_and_beats_differencing(params, rng):
    rec, truth = _circle(params, rng)
    ref = rd.reference(rec, params)
    err_ref = rd.rmse(ref, truth, rec.t)
    err_diff = rd.rmse(rd.causal_difference(rec, params), truth, rec.t)
    assert err_ref["vy"] < 0.005 and err_ref["yaw_rate"] < 0.02, err_ref
    for q in ("vx", "vy", "yaw_rate", "slip_rear"):
        assert err_ref[q] < 0.3 * err_diff[q], (q, err_ref, err_diff)
    # differencing rotated at the chord's mean yaw carries no vy bias on a steady circle
    d = rd.causal_difference(rec, params)
    assert abs(float(np.mean(d[100:, 1])) - 0.1) < 0.003


def _with_messages(rec):
    """The recording's poses as the bag messages the estimators read."""
    from msg_adapters import cdr
    from msg_adapters.geometry import xyzw_from_yaw
    from orca_estimator.bag.reader import BagMessage
    msgs = []
    for t, z in zip(rec.t, rec.z):
        ns = int(round(t * 1e9))
        data = cdr.encode_pose_stamped(ns, "track", (z[0], z[1], 0.0, *xyzw_from_yaw(z[2])))
        msgs.append(BagMessage("/camera/pose", "geometry_msgs/msg/PoseStamped", ns, ns, data))
    return rd.Recording(rec.t, rec.z, rec.cog, msgs)


def test_tracking_faults_are_kept_out_of_the_reference(params, rng):
    """A one-frame yaw glitch is dropped, a jump of 5 m (the tracker took another object) and a
    step of 1 cm (it re-fitted the marker) split the run: the reference stays true on every side,
    the second after the break is not scored, and the estimator's restart there is counted as at
    the break."""
    rec, truth = _circle(params, rng)
    rec.z[300, 2] += 0.5
    rec.cog[300, 2] += 0.5
    rec.z[600:, 0] += 5.0
    rec.cog[600:, 0] += 5.0
    rec.z[800:, 1] += 0.01
    rec.cog[800:, 1] += 0.01
    s = smooth(rec.t, rec.cog)
    assert list(s.glitches) == [300] and list(s.breaks) == [600] and list(s.steps) == [800]
    ref = rd.reference(rec, params)
    after = (rec.t >= rec.t[600]) & (rec.t < rec.t[600] + rd.WARMUP_S)
    one_sided = np.abs(np.arange(len(rec.t)) - 800) <= rd.REFERENCE_WINDOW // 2
    unscored = after | one_sided
    assert np.all(np.isnan(ref[unscored])) and np.all(np.isfinite(ref[~unscored]))
    err = rd.rmse(ref, truth, rec.t)
    assert err["vy"] < 0.005 and err["yaw_rate"] < 0.02, err
    run = rd.run_estimator(_with_messages(rec), params, PipelineConfig())
    assert run.resets_at_breaks >= 1
    assert any(0.0 <= t - rec.t[600] < rd.WARMUP_S for t in run.reinit_times)


def test_a_dropout_is_not_bridged_by_a_straight_line(params, rng):
    """The tracker loses the car on the circle for 0.3 s (DART's 9 September 15_29_52 has
    dropouts of 0.05 to 1.7 s). Interpolated, the chord across it would cut the arc, and the
    reference beside the dropout would be off by far more than its own error: each side is
    smoothed on its own. The estimator's restart after a dropout longer than the camera's
    timeout is counted apart, and it publishes nothing at rest: the first frame back is held,
    the next starts from their chord."""
    rec, truth = _circle(params, rng)
    lost = np.arange(400, 430)
    keep = np.setdiff1d(np.arange(len(rec.t)), lost)
    rec = rd.Recording(rec.t[keep], rec.z[keep], rec.cog[keep])
    truth = truth[keep]
    ref = rd.reference(rec, params)
    near = np.abs(keep - 415) < 15 + rd.REFERENCE_WINDOW
    assert np.all(np.isfinite(ref[near]))
    err = np.abs(ref[near] - truth[near])
    assert err[:, 1].max() < 0.02 and err[:, 2].max() < 0.1, err.max(axis=0)
    s = smooth(rec.t, rec.cog)
    assert s.segment[415] == -1  # the dropout's slots are in no segment
    run = rd.run_estimator(_with_messages(rec), params, PipelineConfig(camera_timeout_s=0.2))
    assert run.resets_at_dropouts == 1 and np.isnan(run.states[400]).all()  # held: nothing out
    assert abs(run.states[401, 0] - 2.0) < 0.2  # from the chord, not from rest


def test_a_20_hz_log_is_smoothed_over_the_same_time_and_its_horizon_scored_in_time(params, rng):
    """Some of the rig's logs were resampled to 20 Hz. Fifteen frames there would smooth over
    0.75 s, 1.5 rad of this circle, which a cubic does not follow; the reference keeps to
    about 0.15 s (5 frames, the fewest a cubic takes), and the 100 ms horizon ends 2 frames
    on, not 10."""
    from orca_estimator.offline.pose_smoothing import window_frames

    assert (window_frames(0.01), window_frames(0.05), window_frames(1 / 120)) == (15, 5, 19)
    rec, truth = _circle(params, rng, noise=(2e-5, 2e-4))
    rec20 = rd.Recording(rec.t[::5], rec.z[::5], rec.cog[::5])
    err = rd.rmse(rd.reference(rec20, params), truth[::5], rec20.t)
    wide = smooth(rec20.t, rec20.cog, 15)
    _, vy_wide, _ = wide.car_frame()
    ok = np.isfinite(vy_wide) & (rec20.t - rec20.t[0] > 1.0)
    vy_wide_err = float(np.sqrt(np.mean((vy_wide[ok] - 0.1) ** 2)))
    assert err["vx"] < 0.001 and err["vy"] < 0.002 < vy_wide_err
    # horizons that end where the car is 0.1 s on: the scoring must look 2 frames ahead
    starts = [(k, np.array([rec20.cog[k + 2, 0], 0, rec20.cog[k + 2, 1]]),
               (0, 2.0, 0, 0.1, rec20.cog[k, 2], 2.0)) for k in range(150, 180)]
    he, _, _ = rd._horizon_errors(rec20, starts, params)
    assert len(he) == 30 and he.max() < 0.003


def test_a_yaw_flipped_for_a_while_is_kept_out_of_the_reference(params, rng):
    """The tracker's fit flips the yaw by 0.5 rad for 12 frames, back for one in the middle
    (DART's 4 April 2025 15_23_12): those frames' yaw is not the car's, so the velocities in
    their frame are none of its either. Smoothed as they are, the reference's vy there is the
    speed times sin(0.5), about 1 m/s off; they are dropped as a dropout is, each side
    smoothed on its own, and the reference stays true beside them."""
    rec, truth = _circle(params, rng)
    flipped = np.r_[400:403, 404:413]
    rec.z[flipped, 2] += 0.5
    rec.cog[flipped, 2] += 0.5
    s = smooth(rec.t, rec.cog)
    # and the true frame among them, far from its neighbours' median: a glitch
    assert set(flipped) <= set(s.glitches) <= set(flipped) | {403}
    ref = rd.reference(rec, params)
    scored = np.isfinite(ref[:, 1])
    assert scored[380:400].all() and scored[413:440].all()
    err = np.abs(ref[scored] - truth[scored])
    assert err[:, 1].max() < 0.02 and err[:, 2].max() < 0.1, err.max(axis=0)
    # a turn of the car, however sharp, flips nothing
    rec2, _ = _circle(params, rng)
    rec2.cog[500:, 2] += np.linspace(0.0, 1.0, len(rec2.t) - 500)
    assert not len(smooth(rec2.t, rec2.cog).glitches)

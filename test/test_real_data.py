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

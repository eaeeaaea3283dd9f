"""CarEstimator: timing from stamps and what each bad input gets (no ROS)."""

import math

import numpy as np
import pytest

from orca_estimator.pipeline import CarEstimator, Event, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario


@pytest.fixture(scope="module")
def run():
    return make_scenario("nominal", 3, duration_s=6.0).run(3)


def _feed(car: CarEstimator, run, start: int = 0, stop: int | None = None, t_offset=0.0):
    out = []
    for k in range(start, stop if stop is not None else len(run.cam_t)):
        if k > 0:
            car.on_command(run.cmd_t[k - 1] + t_offset, *run.cmd_u[k - 1])
        out.append(car.on_pose(run.cam_t[k] + t_offset, run.cam_z[k]))
    return out


def test_follows_a_simulated_run(params, run):
    car = CarEstimator(params)
    res = _feed(car, run)
    assert res[0].event is Event.INITIALISED
    x = np.array([r.estimate.x for r in res[100:]])
    truth = run.x[run.truth_index(run.cam_t[100:])]
    assert np.sqrt(np.mean((x[:, 1] - truth[:, 1]) ** 2)) < 0.02
    assert np.sqrt(np.mean((x[:, 3] - truth[:, 3]) ** 2)) < 0.02
    assert car.counters.accepted == len(run.cam_t) - 1
    assert car.counters.command_timeouts == 1  # the first frame comes before any command


def test_nonfinite_duplicate_and_out_of_order_frames_are_rejected(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 200)
    x_before = car.ekf.x.copy()
    t_last = run.cam_t[199]
    z = run.cam_z[199]
    assert car.on_pose(t_last + 0.01, np.array([math.nan, 0, 0])).event is Event.REJECTED_NONFINITE
    assert car.on_pose(t_last + 0.01, np.array([0, math.inf, 0])).event is Event.REJECTED_NONFINITE
    assert car.on_pose(t_last, z).event is Event.REJECTED_DUPLICATE
    assert car.on_pose(t_last - 0.05, z).event is Event.REJECTED_DUPLICATE  # in the history
    # older than the history (0.1 s): too late to insert
    assert car.on_pose(t_last - 0.105, z).event is Event.REJECTED_OUT_OF_ORDER
    np.testing.assert_array_equal(car.ekf.x, x_before)
    c = car.counters
    assert (c.rejected_nonfinite, c.rejected_duplicate, c.rejected_out_of_order) == (2, 2, 1)
    r = car.on_pose(run.cam_t[200], run.cam_z[200])
    assert r.event is Event.ESTIMATED and r.estimate.status.value == "accepted"


def test_a_jump_back_in_time_resets(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 300)
    res = _feed(car, run, 0, 50)  # the bag restarts at its beginning
    assert res[0].event is Event.HELD and "time jumped back" in res[0].log
    assert res[0].estimate is None  # no recent frame: it waits for the next one's chord
    assert res[1].event is Event.REINITIALISED
    assert car.counters.time_jumps == 1 and car.counters.restarts_held == 1
    assert res[-1].event is Event.ESTIMATED


def test_a_camera_timeout_reinitialises_when_frames_return(params, run):
    car = CarEstimator(params, PipelineConfig(camera_timeout_s=0.3))
    _feed(car, run, 0, 100)
    held, r = _feed(car, run, 150, 152)  # 0.5 s later
    assert held.event is Event.HELD and held.estimate is None and "no camera frame" in held.log
    assert r.event is Event.REINITIALISED and car.counters.camera_timeouts == 1
    # a held frame is what the next is checked against: its duplicate, one just before it,
    # and one from a restarted source get what they get with a running filter
    again = CarEstimator(params, PipelineConfig(camera_timeout_s=0.3))
    _feed(again, run, 0, 100)
    assert _feed(again, run, 150, 151)[0].event is Event.HELD
    assert _feed(again, run, 150, 151)[0].event is Event.REJECTED_DUPLICATE
    assert _feed(again, run, 149, 150)[0].event is Event.REJECTED_OUT_OF_ORDER
    assert _feed(again, run, 0, 1)[0].event is Event.HELD and again.counters.time_jumps == 1
    assert _feed(again, run, 1, 2)[0].event is Event.REINITIALISED
    short = CarEstimator(params, PipelineConfig(camera_timeout_s=0.3))
    _feed(short, run, 0, 100)
    r = _feed(short, run, 120, 121)[0]  # 0.2 s: predicted across
    assert r.event is Event.ESTIMATED and short.counters.camera_timeouts == 0


def test_stale_commands_give_the_neutral_input(params, run):
    car = CarEstimator(params, PipelineConfig(command_timeout_s=0.1))
    _feed(car, run, 0, 100)
    for k in range(100, 130):  # frames keep coming, commands stop
        r = car.on_pose(run.cam_t[k], run.cam_z[k])
    assert r.command_stale and r.command == (0.0, 0.0)
    last_cmd = run.cmd_t[98]
    expected = 1 + sum(run.cam_t[k] - last_cmd > 0.1 for k in range(100, 130))
    assert car.counters.command_timeouts == expected  # stale once older than 0.1 s
    assert np.all(np.isfinite(r.estimate.x))


def test_out_of_range_commands_are_clamped_and_counted(params):
    car = CarEstimator(params)
    assert car.on_command(0.0, 1.7, -0.9)
    assert car.command_at(0.0) == ((1.0, -0.35), False)
    assert car.on_command(0.01, -0.5, 0.1)
    assert car.command_at(0.015)[0] == (-0.1, 0.1)
    assert car.command_at(0.01)[0] == (1.0, -0.35)  # at its own stamp it has not acted yet
    assert not car.on_command(0.02, math.nan, 0.0)
    c = car.counters
    assert (c.commands, c.commands_clamped, c.commands_rejected) == (3, 2, 1)


def test_actuation_delay_picks_the_older_command(params):
    car = CarEstimator(params, PipelineConfig(actuation_delay_s=0.03))
    for k in range(10):
        car.on_command(k * 0.01, 0.1 * k, 0.0)
    (duty, _), stale = car.command_at(0.09)
    assert duty == pytest.approx(0.6) and not stale


def test_reset_request_reinitialises_from_the_next_frame(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 100)
    car.request_reset()
    r = _feed(car, run, 100, 101)[0]
    assert r.event is Event.REINITIALISED and car.counters.resets == 1
    np.testing.assert_allclose(r.estimate.x[[0, 2]], run.cam_z[100, :2])


def test_divergence_resets_with_a_log_line(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 100)
    car.ekf.P[1, 1] = -1.0  # a covariance that is no longer positive definite
    res = _feed(car, run, 100, 120)
    hit = [r for r in res if r.event is Event.REINITIALISED]
    assert hit and "not positive definite" in hit[0].log
    assert car.counters.divergences == 1
    assert all(np.all(np.isfinite(r.estimate.x)) for r in res)


def test_an_estimate_its_filter_found_not_finite_resets_and_is_not_published(params, run,
                                                                               monkeypatch):
    """The filter checks its estimate's numbers as it makes it (Estimate.finite, in the tyre
    forces' compiled call): one it found not finite is a divergence, never an output."""
    car = CarEstimator(params)
    _feed(car, run, 0, 100)
    make = type(car.ekf).estimate
    calls = {"n": 0}

    def once_not_finite(self, u, update):
        est = make(self, u, update)
        calls["n"] += 1
        return est._replace(finite=False) if calls["n"] == 1 else est

    monkeypatch.setattr(type(car.ekf), "estimate", once_not_finite)
    res = _feed(car, run, 100, 110)
    assert res[0].event is Event.REINITIALISED and "not finite" in res[0].log
    assert car.counters.divergences == 1
    assert [r.event for r in res[1:]] == [Event.ESTIMATED] * 9


def test_persistently_high_nis_resets(params, run):
    # without the gate, whose run of refused frames would restart the filter first
    car = CarEstimator(params.replace(**{"filter.gate_chi2": 0.0}),
                       PipelineConfig(nis_reset_threshold=5.0, nis_window=20))
    # A filter far too sure of itself: tiny process and measurement noise.
    car.ekf.R = car.ekf.R * 1e-4
    car.ekf.Q = car.ekf.Q * 1e-6
    res = _feed(car, run, 0, 200)
    assert any(r.log and "mean NIS" in r.log for r in res)


def test_the_mean_nis_is_the_windows_mean_however_long_the_run(params):
    """The divergence check's mean NIS comes from a running sum (summed afresh once per
    window): after every append, and after the window is resized, it is the mean of the last
    nis_window values, to rounding, over values from 1e-3 to 1e4."""
    car = CarEstimator(params, PipelineConfig(nis_window=30))
    car.on_pose(0.0, np.zeros(3))  # initialised: a resize keeps the newest values
    rng = np.random.default_rng(4)
    for k in range(1000):
        car._add_nis(float(10.0 ** rng.uniform(-3, 4)))
        assert car._nis_sum == pytest.approx(sum(car._nis), rel=1e-12)
        if k == 500:
            car.update_params(params, PipelineConfig(nis_window=7))
            assert len(car._nis) == 7 and car._nis_sum == pytest.approx(sum(car._nis))
    car._reset_filter()
    assert car._nis_sum == 0.0 and not car._nis


def test_outliers_are_gated_and_counted(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 100)
    z = run.cam_z[100].copy()
    z[0] += 0.03
    car.on_command(run.cmd_t[99], *run.cmd_u[99])
    r = car.on_pose(run.cam_t[100], z)
    assert r.estimate.status.value == "gated" and car.counters.gated == 1


def test_a_command_inside_the_frame_interval_splits_the_prediction(params):
    car = CarEstimator(params, PipelineConfig(command_timeout_s=0.1))
    car.on_command(0.000, 0.2, 0.0)
    car.on_command(0.004, 0.5, 0.1)  # changed 4 ms into the interval
    segs = car.input_segments(0.0, 0.01)
    assert segs == [((0.2, 0.0), pytest.approx(0.004)), ((0.5, 0.1), pytest.approx(0.006))]
    # stale by the end of a long interval: neutral from the timeout on
    segs = car.input_segments(0.004, 0.3)
    assert segs[0] == ((0.5, 0.1), pytest.approx(0.1))
    assert segs[-1] == ((0.0, 0.0), pytest.approx(0.196))


def test_piecewise_input_reaches_the_filter(params, run):
    """A mid-interval command change must change the estimate; holding one command would not."""
    a, b = CarEstimator(params), CarEstimator(params)
    for car in (a, b):
        car.on_command(run.cmd_t[0], *run.cmd_u[0])
        car.on_pose(run.cam_t[0], run.cam_z[0])
        car.on_command(run.cmd_t[0] + 0.001, *run.cmd_u[0])
    a.on_command(run.cam_t[0] + 0.005, 1.0, 0.3)  # a hard input half-way through
    ea = a.on_pose(run.cam_t[1], run.cam_z[1]).estimate
    eb = b.on_pose(run.cam_t[1], run.cam_z[1]).estimate
    assert not np.allclose(ea.x, eb.x)


def test_input_segments_without_commands_and_from_the_newest_acting(params):
    car = CarEstimator(params)
    assert car.input_segments(0.0, 0.01) == [((0.0, 0.0), 0.01)]
    for k in range(200):  # 2 s of commands; only the last ones matter for a late interval
        car.on_command(0.01 * k, 0.001 * k, 0.0)
    segs = car.input_segments(1.955, 1.975)
    assert [round(dt, 9) for _, dt in segs] == [0.005, 0.01, 0.005]
    assert [u[0] for u, _ in segs] == pytest.approx([0.195, 0.196, 0.197])


def test_a_state_beyond_the_physical_bounds_is_a_divergence_never_published(params, run):
    car = CarEstimator(params)
    _feed(car, run, 0, 100)
    car.ekf.x[1] = 3e7  # the blow-up seen when Euler was unstable
    car.on_command(run.cmd_t[99], *run.cmd_u[99])
    r = car.on_pose(run.cam_t[100], run.cam_z[100])
    assert r.event is Event.REINITIALISED and r.log_level == "error"
    assert "physical bounds" in r.log and car.counters.divergences == 1
    assert abs(r.estimate.x[1]) < params.filter.max_speed_mps  # the restarted state is published
    res = _feed(car, run, 101, 200)
    assert all(abs(x.estimate.x[1]) < 5.0 for x in res if x.estimate is not None)


@pytest.mark.parametrize("imm", [False, True], ids=["ekf", "imm"])
def test_single_bad_frames_are_gated_and_do_not_trip_divergence(params, run, imm):
    """A 10 cm position outlier and a 0.5 rad yaw glitch (a motion-capture artefact), each for
    one frame: gated, counted, and the mean-NIS divergence check never sees them."""
    car = CarEstimator(params.replace(**{"filter.imm_enabled": imm}),
                       PipelineConfig(nis_window=100, nis_reset_threshold=50.0))
    bad = {250: (0.10, 0.0, 0.0), 400: (0.0, 0.0, 0.5)}
    for k in range(len(run.cam_t)):
        if k > 0:
            car.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
        z = run.cam_z[k] + np.array(bad.get(k, (0.0, 0.0, 0.0)))
        r = car.on_pose(run.cam_t[k], z)
        if k in bad:
            assert r.estimate.status.value == "gated"
    c = car.counters
    assert c.gated == 2 and c.divergences == 0 and c.resets == 0
    assert car.healthy


def test_an_uncertain_command_time_grows_the_rates_covariance_near_each_change(params, run):
    """command_time_uncertainty_s: around a change of command the prediction carries the
    difference the other command would make (ThesisEKF.add_input_noise), and nowhere else."""
    from orca_estimator.filters.thesis_ekf import ThesisEKF

    ekf = ThesisEKF(params)
    ekf.initialize(np.zeros(3))
    ekf.x = np.array([0.0, 1.0, 0.0, 0.05, 0.0, 0.5])
    u, alt = np.array([0.1, 0.0]), np.array([0.6, 0.2])
    P0 = ekf.P.copy()
    ekf.add_input_noise(u, alt, 0.01)
    rates = [1, 3, 5]
    d = (ekf.model.derivatives(ekf.x, alt) - ekf.model.derivatives(ekf.x, u))[rates] * 0.005
    dP = ekf.P - P0
    np.testing.assert_allclose(dP[np.ix_(rates, rates)], np.outer(d, d), rtol=1e-12)
    dP[np.ix_(rates, rates)] = 0.0
    assert not dP.any() and d[0] > 0.0  # more throttle: faster
    # through the pipeline: larger vx variance than with exact stamps, the same state otherwise
    plain = CarEstimator(params)
    unsure = CarEstimator(params, PipelineConfig(command_time_uncertainty_s=0.05))
    a, b = _feed(plain, run, 0, 300), _feed(unsure, run, 0, 300)
    var_a = np.array([r.estimate.P[1, 1] for r in a[50:]])
    var_b = np.array([r.estimate.P[1, 1] for r in b[50:]])
    assert np.all(var_b >= var_a * (1 - 1e-9)) and np.mean(var_b > var_a * 1.01) > 0.5
    # commands that never change: nothing added
    steady = CarEstimator(params, PipelineConfig(command_time_uncertainty_s=0.05))
    ref = CarEstimator(params)
    for k in range(100):
        for car in (steady, ref):
            car.on_command(run.cam_t[k] - 0.005, 0.3, 0.0)
            car.on_pose(run.cam_t[k], run.cam_z[k])
    assert steady.ekf.P[1, 1] == ref.ekf.P[1, 1]


@pytest.mark.parametrize("jump_m", [0.015, 2.0])
def test_a_step_of_the_tracker_is_followed_and_a_jump_of_metres_restarts(params, run, jump_m):
    """From frame 200 on every pose is off by jump_m: 1.5 cm (the tracker re-fitted its marker)
    is one pose step, logged and counted, with no restart and vy kept; 2 m (another object) is
    gated, fused after the run of gated frames, and restarts the filter. Never a NaN."""
    import copy

    shifted = copy.copy(run)
    shifted.cam_z = run.cam_z.copy()
    shifted.cam_z[200:, 1] += jump_m
    car = CarEstimator(params)
    res = _feed(car, shifted, 0, 300)
    assert all(r.estimate is not None and np.all(np.isfinite(r.estimate.x)) for r in res)
    restarts = [k for k, r in enumerate(res) if r.event is Event.REINITIALISED]
    if jump_m < 0.1:
        assert car.counters.pose_steps == 1 and not restarts
        assert any(r.log and "camera pose stepped by 1" in r.log for r in res[200:203])
        truth = run.x[run.truth_index(run.cam_t[195:260])]
        vy = np.array([r.estimate.x[3] for r in res[195:260]])
        assert np.max(np.abs(vy - truth[:, 3])) < 0.05
    else:
        assert car.counters.pose_steps == 0 and restarts and 200 < restarts[0] < 260


@pytest.mark.parametrize("wait_frames", [20, 0])
def test_a_flipped_yaw_is_waited_out_not_restarted_from(params, run, wait_frames):
    """The tracker's fit flips the yaw by 0.5 rad and the position by 1 cm for 12 frames, back
    for one in the middle (DART's 4 April 2025 15_23_12). Waited out (the default), the filter
    predicts through it, logs and counts it, and takes the frames back with no restart; with
    no wait (gate_fault_max_consecutive 0) it restarts from the flipped frames after 5, and
    again when they flip back, as it did on that log."""
    import copy

    flipped = copy.copy(run)
    flipped.cam_z = run.cam_z.copy()
    k = np.r_[200:203, 204:213]
    flipped.cam_z[k, 2] += 0.5
    flipped.cam_z[k, 1] += 0.01
    car = CarEstimator(params.replace(**{"filter.gate_fault_max_consecutive": wait_frames}))
    res = _feed(car, flipped, 0, 300)
    assert all(r.estimate is not None and np.all(np.isfinite(r.estimate.x)) for r in res)
    restarts = [i for i, r in enumerate(res) if r.event is Event.REINITIALISED]
    x = np.array([r.estimate.x for r in res[195:260]])
    truth = run.x[run.truth_index(run.cam_t[195:260])]
    err = np.abs(x - truth).max(axis=0)
    if wait_frames:
        assert not restarts and car.counters.divergences == 0
        assert car.counters.tracker_faults == 2  # one a run: the true frame splits it
        assert any(r.log and "the tracker's fault" in r.log for r in res[200:206])
        assert err[1] < 0.05 and err[3] < 0.05 and err[5] < 0.3, err  # vx, vy, yaw rate
        assert all(r.estimate.status.value == "accepted" for r in res[213:300])
    else:
        assert len(restarts) == 2 and car.counters.tracker_faults == 0
        assert err[3] > 0.1  # vy: from the flipped frames' chord


def test_a_restart_mid_run_starts_from_the_chord_of_two_frames_not_at_rest(params, run):
    """A reset while the car moves: the restart's velocities come from the frame before (the
    car is at about 1 m/s here; at rest would be 1 m/s off). After a camera timeout there is no
    recent frame: the first frame back is held, nothing is published, and the filter starts
    from its chord with the next one."""
    car = CarEstimator(params)
    _feed(car, run, 0, 300)
    car.request_reset()
    res = car.on_pose(run.cam_t[300], run.cam_z[300])
    assert res.event is Event.REINITIALISED
    truth = run.x[run.truth_index(run.cam_t[300:301])][0]
    assert truth[1] > 0.5
    assert abs(res.estimate.x[1] - truth[1]) < 0.05 and abs(res.estimate.x[3] - truth[3]) < 0.05
    chord_std = math.sqrt(2.0 * params.noise.r_yaw_rad2) / params.filter.ts_s  # yaw noise
    assert abs(res.estimate.x[5] - truth[5]) < 4.0 * chord_std
    res = car.on_pose(run.cam_t[400], run.cam_z[400])  # 1 s later: a camera timeout
    assert res.event is Event.HELD and res.estimate is None
    assert car.on_lost_frame(run.cam_t[400]) is None  # nothing to predict from either
    res = car.on_pose(run.cam_t[401], run.cam_z[401])
    assert res.event is Event.REINITIALISED
    truth = run.x[run.truth_index(run.cam_t[401:402])][0]
    assert truth[1] > 0.5 and abs(res.estimate.x[1] - truth[1]) < 0.05
    assert car.counters.camera_timeouts == 1 and car.counters.restarts_held == 1


def test_a_restart_that_finds_no_usable_chord_starts_at_rest_after_a_few_frames(params, run):
    """Held frames that give no usable chord (here each arrives 50 ms after the last, beyond a
    partner's reach) are held at most MAX_HELD_FRAMES times: then the filter starts at rest
    rather than never."""
    from orca_estimator.pipeline import MAX_HELD_FRAMES

    car = CarEstimator(params)
    _feed(car, run, 0, 300)
    ks = [400 + 5 * i for i in range(MAX_HELD_FRAMES + 1)]
    res = [car.on_pose(run.cam_t[k], run.cam_z[k]) for k in ks]
    assert [r.event for r in res] == [Event.HELD] * MAX_HELD_FRAMES + [Event.REINITIALISED]
    assert res[-1].estimate.x[1] == res[-1].estimate.x[3] == res[-1].estimate.x[5] == 0.0


def test_a_filter_far_off_restarts_from_the_camera_instead_of_a_forced_update(params, run):
    """A filter knocked far off (its yaw 0.48 rad and its yaw rate 4 rad/s wrong, as wrong
    yaws that a motion-capture system sent after a dropout left one in a real log) refuses
    the true frames that follow. Forcing one in after gate_max_consecutive would turn the
    yaw's offset into a yaw rate far off; the filter restarts from the camera instead, and
    from then on it follows the car."""
    car = CarEstimator(params)
    _feed(car, run, 0, 250)
    state = car.ekf.get_state()
    x = state.x.copy()
    x[4] += 0.48
    x[5] += 4.0
    car.ekf.set_state(state._replace(x=x))
    res = _feed(car, run, 250, 400)
    restarts = [i for i, r in enumerate(res) if r.event is Event.REINITIALISED]
    assert restarts == [params.filter.gate_max_consecutive]  # where the forced update was
    assert "in a row" in res[restarts[0]].log
    assert car.counters.divergences == 1
    x = np.array([r.estimate.x for r in res[restarts[0]:]])
    truth = run.x[run.truth_index(run.cam_t[250 + restarts[0]:400])]
    assert np.abs(x[:, 1] - truth[:, 1]).max() < 0.1
    assert np.sqrt(np.mean((x[:, 5] - truth[:, 5]) ** 2)) < 0.5


def test_a_filter_that_drifted_across_the_gate_is_forced_back_without_a_restart(params, run):
    """A filter just beyond the gate (its yaw rate 6 rad/s wrong: its yaw drifts out over a
    few frames) takes the forced update after gate_max_consecutive refused frames, as a filter
    that is off by little should, and recovers from it without a restart."""
    car = CarEstimator(params)
    _feed(car, run, 0, 250)
    state = car.ekf.get_state()
    x = state.x.copy()
    x[5] += 6.0
    car.ekf.set_state(state._replace(x=x))
    res = _feed(car, run, 250, 400)
    forced = [i for i, r in enumerate(res) if r.estimate.status.value == "forced"]
    assert forced == [params.filter.gate_max_consecutive]
    assert car.counters.divergences == 0
    x = np.array([r.estimate.x for r in res[20:]])
    truth = run.x[run.truth_index(run.cam_t[270:400])]
    assert np.sqrt(np.mean((x[:, 5] - truth[:, 5]) ** 2)) < 0.5


def test_waiting_samples_keep_time_order_a_window_and_duplicates():
    from orca_estimator.waiting import WaitingSamples

    w = WaitingSamples()
    # out of order; an IMU and a wheel sample share 0.20
    for t, kind in ((0.30, "imu"), (0.10, "imu"), (0.20, "imu"), (0.20, "wheel")):
        assert w.add(t, kind, (t,), 1.0) == 0
    assert w.has(0.20, "imu") and w.has(0.20, "wheel") and not w.has(0.25, "imu")
    assert [s[0] for s in w.take(0.20, inclusive=False)] == [0.10]  # before 0.20 only
    assert [s[0] for s in w.take(0.20)] == [0.20, 0.20] and w.newest() == 0.30
    assert w.add(1.35, "imu", (1.35,), 1.0) == 1  # 0.30 is more than 1 s older: dropped
    assert w.keep_within(1.0, 2.0) == 0 and len(w) == 1
    assert w.keep_within(1.35, 2.0) == 1 and not w and w.newest() is None

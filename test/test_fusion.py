"""Sensor fusion without ROS: the IMU and wheel-speed updates against the simulator's truth (Pacejka
plant, not the filter's model), time order and late data, latency and the horizon."""

import dataclasses
import math
import re

import numpy as np
import pytest

from orca_estimator.core.estimate import UpdateStatus
from orca_estimator.eval.evaluation import run_estimator, run_pipeline, score, state_errors
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

IMU = {"sensors.imu_enabled": True}
IMU_WHEEL = {"sensors.imu_enabled": True, "sensors.wheel_enabled": True}


@pytest.fixture(scope="module")
def drift_run():
    return make_scenario("drift", 1, duration_s=8.0).run(1)


@pytest.fixture(scope="module")
def dropout_run():
    sc = make_scenario("dropouts", 2, duration_s=10.0)
    return sc.run(2), sc.config.camera.bursts


def _rmse(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_sensors_off_is_the_thesis_ekf(params, drift_run):
    a = run_estimator(ThesisEKF(params), drift_run)
    b = run_estimator(FusionEKF(params), drift_run)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    # and through the pipeline (no dropouts in this run, R the file's): the same numbers as
    # the thesis EKF
    c = run_pipeline(CarEstimator(params.replace(**{"noise.camera_noise_tau_s": 0.0})),
                     drift_run)
    np.testing.assert_allclose(c.x, a.x, rtol=0, atol=1e-12)


def test_gyro_and_accelerometer_improve_yaw_rate_and_rear_slip(params, drift_run):
    cam = score(run_pipeline(CarEstimator(params), drift_run), drift_run)
    imu = score(run_pipeline(CarEstimator(params.replace(**IMU)), drift_run), drift_run)
    assert imu["rmse_yaw_rate"] < 0.4 * cam["rmse_yaw_rate"]
    assert imu["rmse_slip_rear_deg"] < 0.85 * cam["rmse_slip_rear_deg"]
    assert imu["rmse_vx"] < cam["rmse_vx"]
    assert imu["diverged"] == 0.0 and 1.0 < imu["nees_mean"] < 12.0


def test_biases_converge_to_the_simulated_ones(params, drift_run):
    log = run_pipeline(CarEstimator(params.replace(**IMU)), drift_run)
    true = drift_run.imu_bias[np.clip(np.searchsorted(drift_run.imu_t, log.t), 0,
                                      len(drift_run.imu_t) - 1)]
    err = np.abs(log.extras["imu_bias"] - true)
    start = np.abs(true[0])  # the filter starts from zero bias
    late = err[log.t > 6.0].mean(axis=0)
    assert late[0] < 0.01 and late[0] < 0.5 * start[0]  # gyro [rad/s]
    assert np.all(late[1:] < 0.06) and np.all(late[1:] < 0.4 * start[1:])  # accel [m/s^2]


def test_imu_holds_position_through_a_camera_dropout(params, dropout_run):
    run, bursts = dropout_run
    start, dur = bursts[0]
    cfg = PipelineConfig(camera_timeout_s=2.0)
    growth = {}
    for name, p in (("cam", params), ("imu", params.replace(**IMU))):
        log = run_pipeline(CarEstimator(p, cfg), run)
        e = state_errors(log, run)
        pe = np.hypot(e[:, 0], e[:, 2])
        i0, i1 = np.searchsorted(log.t, [start, start + dur]) - 1
        growth[name] = pe[i1] - pe[i0]
    assert growth["imu"] < 0.5 * growth["cam"]


def test_wheel_speed_corrects_a_wrong_motor_model_in_a_dropout(params, dropout_run):
    # the filter's motor gain 30 % low: without the camera only the wheel can tell vx
    run, bursts = dropout_run
    start, dur = bursts[0]
    cfg = PipelineConfig(camera_timeout_s=2.0)
    wrong = {"motor.cm0_n": 0.7 * params.motor.cm0_n}
    err = {}
    for name, over in (("cam", wrong), ("wheel", {**wrong, "sensors.wheel_enabled": True})):
        log = run_pipeline(CarEstimator(params.replace(**over), cfg), run)
        inside = (log.t > start + 0.1) & (log.t < start + dur)
        err[name] = _rmse(state_errors(log, run)[inside, 1])
    assert err["wheel"] < 0.7 * err["cam"]


def test_an_encoder_that_reads_zero_or_spins_is_refused_not_fused(params, drift_run):
    """Real logs of a real car have both: an encoder reading 0 while the car does 3 m/s, and
    slip ratios of 3 in a drift. Such a wheel speed measures the wheel, not the ground: refused
    and counted (wheel_rejected), so vx stays as good as with no encoder at all; the clean
    samples are still fused."""
    bad = dataclasses.replace(drift_run, wheel_omega=drift_run.wheel_omega.copy())
    dead = (bad.wheel_t > 2.0) & (bad.wheel_t < 3.5)
    spin = (bad.wheel_t > 4.5) & (bad.wheel_t < 6.0)
    bad.wheel_omega[dead] = 0.0
    bad.wheel_omega[spin] *= 3.0
    moving = bad.x[bad.truth_index(bad.wheel_t), 1] > 0.5
    assert (dead & moving).sum() > 50 and (spin & moving).sum() > 50
    err, cars = {}, {}
    for name, over, run in (("imu", IMU, drift_run), ("bad wheel", IMU_WHEEL, bad)):
        cars[name] = car = CarEstimator(params.replace(**over))
        log = run_pipeline(car, run)
        window = (log.t > 2.0) & (log.t < 6.5)
        err[name] = _rmse(state_errors(log, run)[window, 1])
    assert err["bad wheel"] < 1.2 * err["imu"], err
    c = cars["bad wheel"].counters
    assert c.wheel_rejected >= 0.9 * ((dead | spin) & moving).sum()
    assert c.wheel_fused >= 0.9 * (~(dead | spin)).sum()


def test_the_encoder_measures_the_slip_ratio_the_model_gets_wrong(params, drift_run):
    """The simulated tyre slips kappa = Frx / 1 N. The model's slip ratio Frx / C_kappa is only
    as right as C_kappa; the one from the encoder does not depend on it."""
    err = {}
    for c_kappa in (1.0, 4.0):
        p = params.replace(**IMU_WHEEL, **{"sensors.wheel_slip_stiffness_n": c_kappa})
        log = run_pipeline(CarEstimator(p), drift_run)
        keep = log.t > 1.0
        truth = drift_run.Frx[drift_run.truth_index(log.t)][keep] / 1.0
        model, wheel = log.extras["slip_ratio_rear"][keep].T
        err[c_kappa] = (_rmse(model - truth), _rmse(wheel - truth), _rmse(truth))
    (model1, wheel1, scale), (model4, wheel4, _) = err[1.0], err[4.0]
    assert model1 < 0.3 * scale  # right stiffness: the model's ratio follows the truth
    assert model4 > 0.6 * scale  # a quarter of it: the model's ratio cannot
    assert wheel4 < 0.8 * scale and wheel4 < 0.8 * model4  # the encoder still can
    assert abs(wheel4 - wheel1) < 0.3 * wheel1


@pytest.mark.parametrize("over", [{}, IMU_WHEEL], ids=["camera", "imu+wheel"])
def test_out_of_order_delivery_gives_the_in_order_result(params, over):
    run = make_scenario("nominal", 4, duration_s=3.0).run(4)
    p = params.replace(**over)
    a, b = CarEstimator(p), CarEstimator(p)
    run_pipeline(a, run)
    run_pipeline(b, run, late_max_s=0.03, seed=5)  # every measurement up to 30 ms late
    assert b.counters.late_inserted > 50
    assert b.counters.rejected_out_of_order == 0 and b.counters.imu_rejected == 0
    # once everything has arrived the state is the in-order one: exactly with the camera alone;
    # with the IMU to 1e-3, since a camera frame and an IMU sample with the same stamp are
    # applied in the order they arrive
    if not over:
        np.testing.assert_array_equal(b.ekf.x, a.ekf.x)
    else:
        np.testing.assert_allclose(b.ekf.x, a.ekf.x, rtol=0, atol=1e-3)
    assert a.newest_time == b.newest_time


def test_a_late_frame_is_inserted_at_its_time(params):
    run = make_scenario("nominal", 4, duration_s=2.0).run(4)
    ref, car = CarEstimator(params), CarEstimator(params)
    for k in range(len(run.cam_t)):
        ref.on_command(run.cmd_t[k], *run.cmd_u[k])
        ref.on_pose(run.cam_t[k], run.cam_z[k])
    order = list(range(len(run.cam_t)))
    for k in range(50, len(order) - 3, 7):  # swap neighbours: frame k arrives after k+1, k+2
        order[k], order[k + 1], order[k + 2] = order[k + 1], order[k + 2], order[k]
    for k in range(len(run.cam_t)):  # commands first, as they came from the PC's own clock
        car.on_command(run.cmd_t[k], *run.cmd_u[k])
    late = [car.on_pose(run.cam_t[k], run.cam_z[k]) for k in order]
    n_late = sum(r.late for r in late)
    assert n_late > 10 and car.counters.late_inserted == n_late
    r = next(r for r in late if r.late)
    assert r.stamp < car.newest_time  # published at its own time
    np.testing.assert_allclose(car.ekf.x, ref.ekf.x, rtol=0, atol=1e-12)


def test_too_late_is_rejected_and_counted(params):
    run = make_scenario("nominal", 4, duration_s=2.0).run(4)
    car = CarEstimator(params.replace(**IMU), PipelineConfig(history_s=0.05))
    run_pipeline(car, run)
    x = car.ekf.x.copy()
    t_head = car.newest_time
    ignored = car.counters.sensor_ignored
    assert car.on_imu(t_head - 0.08, 0.0, 0.0, 0.0) is UpdateStatus.REJECTED_TOO_OLD
    assert car.on_pose(t_head - 0.075, run.cam_z[-1]).event.value == "rejected_out_of_order"
    assert car.on_imu(t_head - 0.01, math.nan, 0.0, 0.0) is UpdateStatus.REJECTED_NONFINITE
    assert car.on_wheel(t_head - 0.01, 100.0) is None  # the wheel is off: ignored
    t_imu = run.imu_t[-1]  # fused already: the same sample again is refused
    assert car.on_imu(t_imu, *run.imu[-1]) is UpdateStatus.REJECTED_DUPLICATE
    np.testing.assert_array_equal(car.ekf.x, x)
    c = car.counters
    assert (c.imu_rejected, c.rejected_out_of_order, c.sensor_ignored - ignored) == (3, 1, 1)
    # no history: every late measurement is refused
    none = CarEstimator(params.replace(**IMU), PipelineConfig(history_s=0.0))
    run_pipeline(none, run)
    assert none.on_imu(none.newest_time - 0.001, 0.0, 0.0, 0.0) is UpdateStatus.REJECTED_TOO_OLD


def test_sensor_samples_before_the_first_frame_are_ignored(params):
    car = CarEstimator(params.replace(**IMU_WHEEL))
    assert car.on_imu(0.0, 0.1, 0.0, 0.0) is None and car.on_wheel(0.0, 10.0) is None
    assert car.counters.sensor_ignored == 2


def test_camera_latency_moves_the_measurement_time(params):
    run = make_scenario("nominal", 4, duration_s=2.0).run(4)
    a = CarEstimator(params)
    b = CarEstimator(params, PipelineConfig(camera_latency_s=0.025))
    for k in range(len(run.cam_t)):
        for car in (a, b):
            car.on_command(run.cmd_t[k], *run.cmd_u[k])
        ra = a.on_pose(run.cam_t[k], run.cam_z[k])
        rb = b.on_pose(run.cam_t[k] + 0.025, run.cam_z[k])  # stamped on arrival
    assert rb.stamp == pytest.approx(ra.stamp)
    np.testing.assert_allclose(rb.estimate.x, ra.estimate.x, rtol=0, atol=1e-9)


def test_publish_now_predicts_to_the_callers_time(params):
    run = make_scenario("nominal", 4, duration_s=3.0).run(4)
    cfg = PipelineConfig(publish_time="now")
    car = CarEstimator(params, cfg)
    errs_now, errs_meas = [], []
    for k in range(len(run.cam_t)):
        car.on_command(run.cmd_t[k], *run.cmd_u[k])
        now = run.cam_t[k] + 0.03  # the frame reaches the node 30 ms after capture
        r = car.on_pose(run.cam_t[k], run.cam_z[k], now=now)
        assert r.stamp == now
        if k > 100:
            x_now = run.x[run.truth_index(now)]
            errs_now.append(math.hypot(r.estimate.x[0] - x_now[0], r.estimate.x[2] - x_now[2]))
            errs_meas.append(math.hypot(run.cam_z[k, 0] - x_now[0], run.cam_z[k, 1] - x_now[1]))
    # the measurement is 30 ms (about 5 cm) old by now; the prediction is within millimetres
    assert np.mean(errs_now) < 0.1 * np.mean(errs_meas) and np.mean(errs_now) < 0.005


def test_horizon_shape_stamps_and_accuracy(params, drift_run):
    car = CarEstimator(params.replace(**IMU))
    log = run_pipeline(car, drift_run, horizon_steps=10)
    h = car.horizon(10)
    ts = params.filter.ts_s
    assert h.steps == 10 and h.x.shape == (11, 6) and h.slip_angle_rear.shape == (11,)
    np.testing.assert_allclose(np.diff(h.t), ts, rtol=1e-12)
    assert h.t[0] == car.last_stamp
    np.testing.assert_array_equal(h.x[0], car.last_estimate.x)
    assert h.u == car.command_at(car.last_stamp)[0]
    assert np.all(np.isfinite(h.x)) and np.all(np.isfinite(h.slip_angle_front))
    pred = log.extras["horizon_xy"]  # [K, 10, 2]
    assert pred.shape == (len(log.t), 10, 2)
    keep = log.t > 1.0
    err = {}
    for k in (1, 10):
        truth = drift_run.x[drift_run.truth_index(log.t + k * ts)][:, [0, 2]]
        err[k] = _rmse(np.linalg.norm(pred[:, k - 1] - truth, axis=1)[keep])
    assert err[1] < 0.002 and err[10] < 0.03 and err[1] < err[10]


def test_trapezoid_kinematics_cut_the_euler_lag_of_yaw_and_position():
    from orca_estimator.core.model import _trapezoid_kinematics

    # a circular arc: speed 2 m/s, yaw rate 3 rad/s, over 20 ms steps; exact: chord of the arc
    v, r, h, n = 2.0, 3.0, 0.02, 10
    x_euler = [0.0, v, 0.0, 0.0, 0.0, r]
    x_trap = list(x_euler)
    for _ in range(n):
        e = x_euler
        x_euler = [e[0] + h * v * math.cos(e[4]), v, e[2] + h * v * math.sin(e[4]), 0.0,
                   e[4] + h * r, r]
        t1 = [x_trap[0], v, x_trap[2], 0.0, x_trap[4], r]
        _trapezoid_kinematics(x_trap, t1, h)
        x_trap = t1
    T = n * h
    exact = (v / r * math.sin(r * T), v / r * (1 - math.cos(r * T)))
    err_e = math.hypot(x_euler[0] - exact[0], x_euler[2] - exact[1])
    err_t = math.hypot(x_trap[0] - exact[0], x_trap[2] - exact[1])
    assert err_t < 0.1 * err_e
    # yaw: exact for a yaw rate that changes linearly over the step, Euler lags by h^2/2 r'
    x0, x1 = [0.0, 1.0, 0.0, 0.0, 0.2, 0.5], [0.0, 1.0, 0.0, 0.0, 0.0, -3.0]
    _trapezoid_kinematics(x0, x1, 0.2)
    assert x1[4] == pytest.approx(0.2 + 0.2 * (0.5 - 3.0) / 2, abs=1e-15)


def test_a_500_hz_imu_and_a_50_hz_wheel_are_fused_at_their_own_rates(params):
    sc = make_scenario("limit", 2, duration_s=4.0)
    sc.config.imu.rate_hz = 500.0
    sc.config.wheel.rate_hz = 50.0
    run = sc.run(2)
    car = CarEstimator(params.replace(**IMU_WHEEL))
    log = run_pipeline(car, run)
    c = car.counters
    assert len(run.imu_t) > 1900 and c.imu_fused >= len(run.imu_t) - 3  # all but pre-init
    assert c.wheel_fused >= len(run.wheel_t) - 2
    m = score(log, run)
    assert m["rmse_yaw_rate"] < 0.08 and m["rmse_slip_rear_deg"] < 0.6 and m["diverged"] == 0


@pytest.mark.parametrize("lag_s", [0.15, 0.4])
def test_a_camera_stream_behind_the_imu_is_fused_in_order(params, drift_run, lag_s):
    """Frames that reach the node lag_s after the IMU's samples of the same time (a slow camera
    PC, a loaded machine): more than history_s behind, they were too old to insert once the IMU
    had moved the filter on, so every frame was refused and the IMU dead-reckoned alone, with
    no warning. The IMU's samples now wait for the frames."""
    p = params.replace(**IMU)
    ref = CarEstimator(p)
    ref_log = run_pipeline(ref, drift_run)
    behind = dataclasses.replace(drift_run, cam_arrival=drift_run.cam_arrival + lag_s)
    car = CarEstimator(p)
    log = run_pipeline(car, behind)
    c = car.counters
    assert lag_s > car.config.history_s
    assert c.accepted == ref.counters.accepted and c.rejected_out_of_order == 0
    before_first = c.sensor_ignored - ref.counters.sensor_ignored  # came before the 1st frame
    assert 0 < before_first <= 200 * lag_s + 1
    assert c.imu_fused + before_first == ref.counters.imu_fused and c.sensor_waited > 0
    assert c.time_jumps == c.divergences == c.camera_timeouts == 0
    # the same measurements in nearly the same order: a sample and a frame with one stamp may
    # go in either way round (so may they with today's insertion of a frame 50 ms late)
    np.testing.assert_allclose(car.ekf.x[:6], ref.ekf.x[:6], rtol=0, atol=5e-3)
    a, b = score(ref_log, drift_run), score(log, behind)
    assert b["rmse_slip_rear_deg"] < 1.05 * a["rmse_slip_rear_deg"]
    assert b["rmse_yaw_rate"] < 1.05 * a["rmse_yaw_rate"]


def test_frames_held_back_for_seconds_then_delivered_are_no_time_jump(params, drift_run):
    """DDS resends a lost reliable sample at the writer's next heartbeat and holds the topic's
    later samples back until then: seen on this VM, the camera's frames came 3.4 s behind the
    IMU, all at once. The camera's own stamps still increase, so this is no restarted source:
    the frames are fused in order; the IMU samples that waited past camera_timeout_s are
    dropped (counted), not dead-reckoned ahead of the frames."""
    p = params.replace(**IMU)
    arrival = drift_run.cam_arrival.copy()
    held = (drift_run.cam_t > 3.0) & (drift_run.cam_t < 6.4)
    arrival[held] = 6.4  # delivered together, in order
    run = dataclasses.replace(drift_run, cam_arrival=arrival)
    car = CarEstimator(p)
    log = run_pipeline(car, run, wheel=False)
    c = car.counters
    assert c.time_jumps == c.divergences == c.camera_timeouts == c.rejected_out_of_order == 0
    assert c.accepted >= np.count_nonzero(drift_run.cam_valid) - 2
    assert c.sensor_dropped > 0.8 * 200 * (3.4 - car.config.camera_timeout_s)  # 200 Hz IMU
    assert c.imu_fused + c.imu_rejected + c.sensor_dropped + c.sensor_ignored == c.imu_samples
    m = score(log, run)
    assert m["diverged"] == 0 and m["rmse_slip_rear_deg"] < 1.0


def test_imu_samples_wait_for_a_silent_camera_no_longer_than_its_timeout(params):
    """The camera stops; the IMU goes on. What waits is bounded by camera_timeout_s, and the
    frame that returns restarts the filter (a camera timeout), with nothing from before it."""
    run = make_scenario("nominal", 4, duration_s=3.0).run(4)
    car = CarEstimator(params.replace(**IMU), PipelineConfig(camera_timeout_s=0.3))
    for k in range(100):
        car.on_command(run.cmd_t[k], *run.cmd_u[k])
        car.on_pose(run.cam_t[k], run.cam_z[k])
        for j in np.flatnonzero((run.imu_t >= run.cam_t[k]) & (run.imu_t < run.cam_t[k] + 0.01)):
            car.on_imu(run.imu_t[j], *run.imu[j])
    t_cam = car.newest_time
    x = car.ekf.x.copy()
    for j in np.flatnonzero((run.imu_t > run.cam_t[99] + 0.01) & (run.imu_t < 2.0)):
        assert car.on_imu(run.imu_t[j], *run.imu[j]) in (UpdateStatus.WAITING,
                                                          UpdateStatus.ACCEPTED)
        assert len(car._waiting) <= 200 * 0.3 + 1  # what waits spans camera_timeout_s at most
    assert car.camera_behind_s > 0.8  # how far the IMU is ahead: diagnostics show it
    assert car.newest_time <= t_cam + car.config.history_s + 1e-9  # no dead-reckoning on
    assert not np.array_equal(car.ekf.x, x)  # what was within history_s went in
    assert car.counters.sensor_dropped > 100
    k = int(np.searchsorted(run.cam_t, 2.0))
    r = car.on_pose(run.cam_t[k], run.cam_z[k])
    assert car.counters.camera_timeouts == 1 and r.event.value in ("held", "reinitialised")
    # the drops are logged with the frame, and then at most once a second: the restart drops
    # what waited before it too, which the next line (1 s on) reports
    said = [int(m) for m in re.findall(r"(\d+) IMU/wheel samples waited", r.log)]
    dropped = car.counters.sensor_dropped
    assert said and said[0] == dropped
    quiet = [car.on_pose(run.cam_t[i], run.cam_z[i]).log or "" for i in range(k + 1, k + 50)]
    assert not any("waited" in line for line in quiet) and car.counters.sensor_dropped > dropped
    later = car.on_pose(run.cam_t[k + 100], run.cam_z[k + 100]).log or ""
    assert f"{car.counters.sensor_dropped - dropped} IMU/wheel samples waited" in later
    assert car.camera_behind_s < 0.05


@pytest.mark.parametrize("late_s", [0.03, 0.08])
def test_a_late_command_re_runs_the_history_once(params, late_s):
    """An MPC on a loaded PC sends its command after the camera's next frames: the filter had
    predicted through them with the command before. The history re-runs from where the late
    command acts, once for all that came since the last measurement; once the commands are
    in, the state is the one on-time commands give."""
    run = make_scenario("drift", 1, duration_s=4.0).run(1)
    on_time, late = CarEstimator(params), CarEstimator(params)
    events = sorted([(a, 0, k) for k, a in enumerate(run.cam_arrival)]
                    + [(t + late_s, 1, k) for k, t in enumerate(run.cmd_t)])
    for k in range(len(run.cam_t)):
        on_time.on_command(run.cmd_t[k], *run.cmd_u[k])
        on_time.on_pose(run.cam_t[k], run.cam_z[k])
    for _, kind, k in events:
        if kind:
            late.on_command(run.cmd_t[k], *run.cmd_u[k])
        else:
            late.on_pose(run.cam_t[k], run.cam_z[k])
    t_next = run.cam_t[-1] + 0.01  # one more frame: the last commands' re-run comes first
    for car in (on_time, late):
        car.on_pose(t_next, run.cam_z[-1])
    n_late = len(run.cmd_t) - 1  # all but the first, which acts at the first frame's time
    assert late.counters.commands_late == n_late and on_time.counters.commands_late == 0
    assert 0.5 * n_late <= late.counters.command_reruns <= len(run.cam_t)  # one a frame at most
    np.testing.assert_allclose(late.ekf.x, on_time.ekf.x, rtol=0, atol=1e-9)
    # and without the history to re-run: counted, and the state is the late one
    none = CarEstimator(params, PipelineConfig(history_s=0.0))
    for _, kind, k in events:
        if kind:
            none.on_command(run.cmd_t[k], *run.cmd_u[k])
        else:
            none.on_pose(run.cam_t[k], run.cam_z[k])
    none.on_pose(t_next, run.cam_z[-1])
    assert none.counters.commands_late == n_late
    assert np.max(np.abs(none.ekf.x - on_time.ekf.x)) > 1e-4


def test_a_command_clock_far_behind_costs_no_re_runs(params):
    """Commands stamped 0.5 s behind the camera's clock are a clock offset, not late messages:
    counted as late, but beyond the history, so nothing is re-run for them."""
    run = make_scenario("nominal", 4, duration_s=2.0).run(4)
    car = CarEstimator(params, PipelineConfig(command_timeout_s=1.0))
    for k in range(len(run.cam_t)):
        car.on_command(run.cmd_t[k] - 0.5, *run.cmd_u[k])
        car.on_pose(run.cam_t[k], run.cam_z[k])
    c = car.counters
    assert c.commands_late == len(run.cmd_t) - 1 and c.command_reruns == 0

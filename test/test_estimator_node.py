"""estimator_node as a real process, fed over DDS on loopback by this test process."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, Quaternion  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import ROOT, Process, rclpy_session, spin_for, spin_until  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from msg_adapters.command import joint_state_command  # noqa: E402
from msg_adapters.diagnostics import values_of  # noqa: E402
from msg_adapters.outputs import state_from_odometry, tyres_from_msg  # noqa: E402
from msg_adapters.pose import quaternion_from_yaw  # noqa: E402
from msg_adapters.time import from_sec, to_sec  # noqa: E402
from orca_estimator.nodes.runner import make_executor  # noqa: E402
from orca_estimator.sim.scenarios import make_scenario  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with rclpy_session(tmp_path_factory.mktemp("ros"), 0) as session:
        yield session


class Probe:
    """This test's own node: publishes poses and commands for one or more cars, collects
    what the estimator publishes."""

    def __init__(self, cars=("",), node_name="estimator_node", executor=None) -> None:
        self.node = rclpy.create_node("probe")
        self.ex = executor or SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.pose_pub, self.cmd_pub, self.states, self.tyres = {}, {}, {}, {}
        self.arrivals: dict[str, list[float]] = {}  # wall-clock arrival of each state
        self.sent_at: dict[float, float] = {}  # pose stamp -> wall clock just before publish
        for car in cars:
            p = f"{car}/" if car else ""
            self.pose_pub[car] = self.node.create_publisher(PoseStamped, f"{p}camera/pose", 50)
            self.cmd_pub[car] = self.node.create_publisher(JointState, f"{p}command", 50)
            self.states[car], self.tyres[car], self.arrivals[car] = [], [], []
            self.node.create_subscription(Odometry, f"{p}state",
                                          lambda m, c=car: self._on_state(c, m), 100)
            self.node.create_subscription(JointState, f"{p}tyres",
                                          lambda m, c=car: self.tyres[c].append(m), 100)
        self.diags: list[DiagnosticArray] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, 10)
        self.node_name = node_name

    def _on_state(self, car: str, msg) -> None:
        self.states[car].append(msg)
        self.arrivals[car].append(time.time())

    def wait_connected(self, timeout=15.0) -> None:
        ok = spin_until(self.ex, lambda: all(
            p.get_subscription_count() > 0 for p in self.pose_pub.values()) and
            self.node.count_publishers("/diagnostics") > 0, timeout)
        assert ok, "estimator_node did not come up"
        spin_for(self.ex, 0.3)

    def send(self, car, t, z, cmd=None, quat=None, unstamped=False, frame="track") -> None:
        """A command (if given) and a pose stamped t. A stamp of 0 is ROS's "not set", which
        the node stamps on arrival: a run's frame at t = 0 is left out unless unstamped."""
        if cmd is not None:
            self.cmd_pub[car].publish(joint_state_command(from_sec(cmd[0]), cmd[1], cmd[2]))
        if t == 0.0 and not unstamped:
            return
        msg = PoseStamped()
        msg.header.stamp = from_sec(t)
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y = float(z[0]), float(z[1])
        msg.pose.orientation = quat if quat is not None else quaternion_from_yaw(float(z[2]))
        self.sent_at[to_sec(msg.header.stamp)] = time.time()
        self.pose_pub[car].publish(msg)

    def feed(self, car, run, start=0, stop=None, t_offset=0.0, every=0.0025) -> None:
        stop = len(run.cam_t) if stop is None else stop
        for k in range(start, stop):
            cmd = None
            if k > 0:
                cmd = (run.cmd_t[k - 1] + t_offset, *run.cmd_u[k - 1])
            if run.cam_valid[k]:
                self.send(car, run.cam_t[k] + t_offset, run.cam_z[k], cmd)
            spin_for(self.ex, every)

    def diag(self, car_label="car", fresh_after=None, timeout=5.0) -> dict[str, str]:
        n0 = len(self.diags) if fresh_after is None else fresh_after
        assert spin_until(self.ex, lambda: len(self.diags) > n0 + 1, timeout)
        for st in self.diags[-1].status:
            if st.hardware_id == car_label:
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                return {"level": level, "message": st.message, **values_of(st)}
        raise AssertionError(f"no diagnostics for {car_label}")

    def call(self, srv_type, name, request, timeout=5.0):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), name
        fut = client.call_async(request)
        assert spin_until(self.ex, fut.done, timeout)
        return fut.result()

    def feed_realtime(self, car, run, seconds: float, actions=None) -> float:
        """Publish the run's frames and commands paced in real time and stamped on this
        process's clock, as a camera does; actions: {seconds into the feed: callable}.
        Returns the offset of the stamps from the run's times. A frame this probe sends late
        keeps its time on the grid, as a camera's capture stamp does: stamped when sent, a
        stall of the probe would be a gap in the camera's stamps."""
        actions = dict(actions or {})
        t0 = time.time() - run.cam_t[0]
        k = 0
        while k < len(run.cam_t) and run.cam_t[k] - run.cam_t[0] < seconds:
            for at in [a for a in actions if a <= run.cam_t[k] - run.cam_t[0]]:
                actions.pop(at)()
            wait = t0 + run.cam_t[k] - time.time()
            if wait > 0:
                spin_for(self.ex, wait)
            cmd = (t0 + run.cmd_t[k - 1], *run.cmd_u[k - 1]) if k else None
            if run.cam_valid[k]:
                self.send(car, t0 + run.cam_t[k], run.cam_z[k], cmd)
            k += 1
        return t0

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def start_node(env, tmp, name, *ros_args, params_file: bool = True,
               realtime: bool = False) -> Process:
    """The node under test. Probe.feed sends a run faster than real time and then pauses, so its
    stamps fall behind the node's clock as a late frame's would, and it bursts more than a
    camera's queue holds: unless the test feeds in real time, the node keeps every frame
    (max_input_lag_s 0, a deep queue)."""
    e, _ = env
    cfg = ["--params-file", str(ROOT / "config" / "dnano.yaml")] if params_file else []
    lag = [] if realtime else ["-p", "max_input_lag_s:=0.0", "-p", "input_queue_depth:=100"]
    return Process(["estimator_node", "--ros-args", *cfg, "-p", "diagnostics_period_s:=0.2",
                    *lag, *ros_args], e, tmp / f"{name}.log")


def _matched_errors(states, run, offset: float = 0.0):
    t = np.array([to_sec(m.header.stamp) for m in states]) - offset
    x = np.array([state_from_odometry(m) for m in states])
    truth = run.x[run.truth_index(t)]
    return t, x, truth


_BAD_INPUT_RUNS: dict[bool, tuple[dict, dict]] = {}


@pytest.mark.parametrize("params_file", [True, False], ids=["dnano.yaml", "no params file"])
def test_node_follows_a_run_and_counts_every_bad_input(env, tmp_path, params_file):
    """Without a params file the node is config/dnano.yaml's: the same bad input gets the same
    treatment, with the same accuracy; a 10 cm outlier is gated."""
    proc = start_node(env, tmp_path, "node", params_file=params_file)
    probe = Probe()
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 4, duration_s=5.0).run(4)
        probe.feed("", run)
        assert spin_until(probe.ex, lambda: len(probe.states[""]) >= 495, 5.0)
        states, tyres = probe.states[""], probe.tyres[""]
        _, x, truth = _matched_errors(states[100:], run)
        assert np.sqrt(np.mean((x[:, 1] - truth[:, 1]) ** 2)) < 0.03  # vx
        assert np.sqrt(np.mean((x[:, 3] - truth[:, 3]) ** 2)) < 0.02  # vy
        slip = np.array([tyres_from_msg(m)["slip_angle_rear"] for m in tyres[100:]])
        ts = np.array([to_sec(m.header.stamp) for m in tyres[100:]])
        slip_err = slip - run.slip_angle_rear[run.truth_index(ts)]
        assert math.degrees(np.sqrt(np.mean(slip_err**2))) < 1.0
        assert states[-1].header.frame_id == "track" and states[-1].child_frame_id == "base_link"
        cov = np.array(states[-1].pose.covariance).reshape(6, 6)
        assert cov[0, 0] > 0 and cov[5, 5] > 0 and np.allclose(cov, cov.T)
        sent = {to_sec(from_sec(v)) for v in run.cam_t}
        assert {to_sec(m.header.stamp) for m in states} <= sent  # stamped with its frame
        d0 = probe.diag()
        base = {k: int(d0[k]) for k in ("rejected_nonfinite", "rejected_duplicate",
                                        "rejected_out_of_order", "shed_frames", "gated",
                                        "commands_clamped",
                                        "camera_timeouts", "time_jumps", "command_timeouts",
                                        "divergences", "malformed_messages")}
        assert d0["level"] == 0 and int(d0["accepted"]) >= 480

        t_end, z_end = run.cam_t[-1], run.cam_z[-1]
        cmd = (t_end, 0.2, 0.0)
        probe.send("", t_end + 0.01, [math.nan, 0.0, 0.0], cmd)  # NaN
        zero_q = Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
        probe.send("", t_end + 0.01, z_end, cmd, quat=zero_q)  # zero quaternion
        probe.pose_pub[""].publish(b"\x00\x01\x00\x00\x05\x00")  # bytes that are no pose
        probe.cmd_pub[""].publish(b"\x00\x01\x00\x00" + b"\xff" * 12)  # nor a command
        probe.send("", t_end + 0.01, z_end, cmd)  # accepted
        probe.send("", t_end + 0.01, z_end, cmd)  # duplicate stamp
        probe.send("", t_end - 0.25, z_end, cmd)  # older than the state history (0.1 s)
        probe.send("", t_end + 0.02, z_end, (t_end + 0.01, 2.0, -1.0))  # out-of-range command
        outlier = np.array(z_end) + [0.10, 0.0, 0.0]
        probe.send("", t_end + 0.03, outlier, (t_end + 0.02, 0.2, 0.0))
        spin_for(probe.ex, 0.3)
        for k in range(1, 31):  # commands stop: 0.3 s of frames with a stale command
            probe.send("", t_end + 0.03 + 0.01 * k, z_end)
            spin_for(probe.ex, 0.005)
        probe.send("", t_end + 1.5, z_end, (t_end + 1.5, 0.1, 0.0))  # after a 1.2 s gap
        spin_for(probe.ex, 0.1)
        probe.send("", t_end - 4.0, z_end, (t_end - 4.0, 0.1, 0.0))  # the source restarted
        spin_for(probe.ex, 0.3)
        d = probe.diag()
        grew = {k: int(d[k]) - base[k] for k in base}
        assert grew["rejected_nonfinite"] == 2  # NaN and the zero quaternion
        assert grew["rejected_duplicate"] == 1
        assert grew["malformed_messages"] == 2
        assert grew["rejected_out_of_order"] == 1
        assert grew["commands_clamped"] == 1
        assert grew["gated"] >= 1
        assert grew["command_timeouts"] >= 20
        assert grew["camera_timeouts"] == 1
        assert grew["time_jumps"] == 1
        rmse = {"vx": float(np.sqrt(np.mean((x[:, 1] - truth[:, 1]) ** 2))),
                "vy": float(np.sqrt(np.mean((x[:, 3] - truth[:, 3]) ** 2)))}
        _BAD_INPUT_RUNS[params_file] = (grew, rmse)
        if len(_BAD_INPUT_RUNS) == 2:  # the same filter without a params file: same treatment
            (g1, r1), (g2, r2) = _BAD_INPUT_RUNS[True], _BAD_INPUT_RUNS[False]
            same = ("rejected_nonfinite", "rejected_duplicate", "rejected_out_of_order",
                    "shed_frames",
                    "commands_clamped", "camera_timeouts", "time_jumps", "divergences",
                    "malformed_messages")
            assert {k: g1[k] for k in same} == {k: g2[k] for k in same}
            for k in r1:
                assert abs(r1[k] - r2[k]) <= 0.1 * r1[k] + 1e-4, (k, r1, r2)
        for m in probe.states[""]:
            assert np.all(np.isfinite(state_from_odometry(m)))
            assert np.all(np.isfinite(m.pose.covariance))
            assert np.all(np.isfinite(m.twist.covariance))
        for m in probe.tyres[""]:
            assert np.all(np.isfinite(m.position))
        # No frames any more: WARN after the camera timeout (0.5 s).
        spin_for(probe.ex, 0.8)
        d = probe.diag()
        assert d["level"] == 1 and "no camera frame" in d["message"]
        took, rc = proc.stop(signal.SIGINT)
        assert took < 2.0 and rc == 0, proc.output()
        log = proc.output()
        assert "time jumped back" in log and "no camera frame" in log
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_two_cars_in_one_process_without_crosstalk(env, tmp_path):
    proc = start_node(env, tmp_path, "two", "-p", "cars:=[alpha, beta]")
    probe = Probe(cars=("alpha", "beta"))
    try:
        probe.wait_connected()
        runs = {"alpha": make_scenario("nominal", 5, duration_s=3.0).run(5),
                "beta": make_scenario("drift", 6, duration_s=3.0).run(6)}
        n = len(runs["alpha"].cam_t)
        for k in range(n):
            for car, run in runs.items():
                cmd = (run.cmd_t[k - 1], *run.cmd_u[k - 1]) if k else None
                probe.send(car, run.cam_t[k], run.cam_z[k], cmd)
            spin_for(probe.ex, 0.003)
        assert spin_until(probe.ex, lambda: min(len(v) for v in probe.states.values()) >= n - 5,
                          5.0)
        for car, run in runs.items():
            _, x, truth = _matched_errors(probe.states[car][50:], run)
            assert np.max(np.hypot(x[:, 0] - truth[:, 0], x[:, 2] - truth[:, 2])) < 0.005, car
            assert np.sqrt(np.mean((x[:, 1] - truth[:, 1]) ** 2)) < 0.05, car
        d = probe.diags[-1]
        assert {s.hardware_id for s in d.status} == {"alpha", "beta"}
        took, rc = proc.stop(signal.SIGTERM)
        assert took < 2.0 and rc == 0
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def _param(name, value) -> ParameterMsg:
    v = ParameterValue()
    if isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    else:
        v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
    return ParameterMsg(name=name, value=v)


def test_parameters_from_yaml_refused_values_and_the_reset_service(env, tmp_path):
    custom = yaml.safe_load((ROOT / "config" / "dnano.yaml").read_text())
    custom["/**"]["ros__parameters"]["vehicle"]["mass_kg"] = 0.05
    custom["/**"]["ros__parameters"]["camera_timout_s"] = 0.3  # a typo: warned, not taken
    custom["/**"]["ros__parameters"]["filter"]["gate_chi2"] = 41  # a whole number: a float
    path = tmp_path / "custom.yaml"
    path.write_text(yaml.safe_dump(custom))
    e, _ = env
    proc = Process(["estimator_node", "--ros-args", "--params-file", str(path),
                    "-p", "diagnostics_period_s:=0.2", "-p", "max_input_lag_s:=0.0",
                    "-p", "input_queue_depth:=100", "-p", "actuation_delay_s:=0"], e,
                   tmp_path / "params.log")
    probe = Probe()
    try:
        probe.wait_connected()
        got = probe.call(GetParameters, "/estimator_node/get_parameters", GetParameters.Request(
            names=["vehicle.mass_kg", "filter.gate_chi2", "actuation_delay_s"]))
        assert [v.double_value for v in got.values] == [0.05, 41.0, 0.0]
        assert {v.type for v in got.values} == {ParameterType.PARAMETER_DOUBLE}
        res = probe.call(SetParameters, "/estimator_node/set_parameters", SetParameters.Request(
            parameters=[_param("vehicle.mass_kg", -1.0), _param("filter.substeps", 2),
                        _param("limits.duty_min", 0.0), _param("tyres.rear_force_degradation",
                                                                False)]))
        ok = [r.successful for r in res.results]
        assert ok == [False, True, True, True], [r.reason for r in res.results]
        assert res.results[0].reason  # a reason is given
        res = probe.call(SetParameters, "/estimator_node/set_parameters", SetParameters.Request(
            parameters=[_param("limits.duty_max", 0.0)]))
        assert not res.results[0].successful and "duty_min" in res.results[0].reason
        got = probe.call(GetParameters, "/estimator_node/get_parameters",
                         GetParameters.Request(names=["vehicle.mass_kg", "filter.substeps"]))
        assert got.values[0].double_value == 0.05 and got.values[1].integer_value == 2

        run = make_scenario("nominal", 7, duration_s=2.0).run(7)
        probe.feed("", run, 0, 100)
        resp = probe.call(Trigger, "/estimator_node/reset", Trigger.Request())
        assert resp.success
        probe.feed("", run, 100, 150)
        d = probe.diag()
        assert int(d["resets"]) == 1
        assert probe.call(Trigger, "/reset", Trigger.Request()).success  # the car's own
        probe.feed("", run, 150, 200)
        assert int(probe.diag()["resets"]) == 2
        assert proc.stop()[1] == 0
        assert ("parameters this node does not have, ignored: camera_timout_s (did you mean "
                "camera_timeout_s?)") in proc.output()
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_poses_without_a_stamp_are_stamped_on_arrival_and_counted(env, tmp_path):
    """A camera driver that never sets header.stamp (0): the frames were all shed as seconds
    late or refused as duplicates. They are stamped on arrival, as commands are, warned of
    once and counted. Its frame is not the node's frame_id: estimated, and said once."""
    proc = start_node(env, tmp_path, "unstamped", realtime=True)
    probe = Probe()
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 9, duration_s=3.0).run(9)
        t0 = time.time()
        for k in range(200):  # 2 s at 100 Hz, paced as a camera
            spin_for(probe.ex, max(0.0, t0 + 0.01 * k - time.time()))
            cmd = (0.0, *run.cmd_u[k - 1]) if k else None
            probe.send("", 0.0, run.cam_z[k], cmd, unstamped=True, frame="world")
        spin_for(probe.ex, 0.3)
        states = probe.states[""]
        assert len(states) >= 150, len(states)  # the old code answered 1 of 200
        stamps = np.array([to_sec(m.header.stamp) for m in states])
        assert np.all(np.abs(stamps - time.time()) < 5.0) and np.all(np.diff(stamps) > 0)
        d = probe.diag()
        # best effort: a frame DDS lost never reached the node; each state is from one that did
        assert len(states) <= int(d["unstamped_messages"]) <= 200
        assert int(d["rejected_duplicate"]) == 0
        assert proc.stop()[1] == 0
        out = proc.output()
        assert out.count("camera/pose messages carry no stamp (0)") == 1
        assert out.count("camera poses are in frame 'world', but state is published in "
                         "frame_id 'track'") == 1
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_bad_start_settings_stop_the_node_with_one_clear_line(env, tmp_path):
    e, _ = env
    cases = {"cars:=[bad name!]": "Invalid topic name", "cars:=[a, a]": "must be unique",
             "pose_type:=Odometry": "pose_type must be one of",
             "horizon_steps:=-1": "horizon_steps out of range",
             "vehicle.mass_kg:=-1.0": "vehicle.mass_kg out of range"}
    procs = {arg: Process(["estimator_node", "--ros-args", "-p", arg], e,
                          tmp_path / f"start{i}.log") for i, arg in enumerate(cases)}
    for arg, why in cases.items():
        assert procs[arg].proc.wait(30) == 2, arg
        out = procs[arg].output()
        assert why in out and "Traceback" not in out, out


def test_a_namespaced_car_has_the_documented_reset_services(env, tmp_path):
    """`-r __ns:=/car1` with one unnamed car: /car1/reset (this car) and
    /car1/estimator_node/reset (every car of the node) both exist and reset."""
    proc = start_node(env, tmp_path, "ns", "-r", "__ns:=/car1")
    probe = Probe(cars=("/car1",))
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 8, duration_s=2.0).run(8)
        probe.feed("/car1", run, 0, 60)
        for k, name in enumerate(("/car1/reset", "/car1/estimator_node/reset")):
            assert probe.call(Trigger, name, Trigger.Request()).success, name
            probe.feed("/car1", run, 60 + 20 * k, 80 + 20 * k)
        assert int(probe.diag()["resets"]) == 2
        assert proc.stop()[1] == 0
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_a_node_that_was_frozen_sheds_the_backlog_and_answers_the_newest(env, tmp_path):
    """Frames at 100 Hz in real time; the node is stopped (SIGSTOP) for 0.3 s, as a starved
    process would be. When it runs again it sheds what waited too long, counts it and reports
    it, answers fresh frames, and does not reset the filter. Its queue holds 0.5 s of frames
    here, so every frame of the stop waits in it (a shallower queue drops the oldest, and a
    gap longer than the camera timeout is, by design, a camera timeout).

    Beside a busy process, DDS sometimes delivered only about half of the frames sent after
    the stop (the node counted 240 of 450, none shed, and then saw 0.6 s gaps): a loss before
    the node's queue, which the code does not control. Such an attempt is repeated once; the
    second must deliver, and every assertion holds on an attempt that delivered."""
    for attempt in range(2):
        result = _frozen_attempt(env, tmp_path, f"frozen{attempt}")
        if result is not None:
            break
    assert result is not None, "DDS lost a third of the frames or more in both attempts"
    d, after, settled_err = result
    assert int(d["shed_frames"]) > 0, d
    assert int(d["resets"]) == int(d["divergences"]) == int(d["camera_timeouts"]) == 0, d
    assert after > 190  # of 250 frames sent after the resume
    assert settled_err < 0.05  # vx right again


def _frozen_attempt(env, tmp_path, name: str):
    """(diagnostics, states answered after the resume, vx RMSE once settled), or None where
    DDS delivered under two thirds of the frames sent."""
    proc = start_node(env, tmp_path, name, "-p", "input_queue_depth:=50", realtime=True)
    probe = Probe()
    pid = proc.proc.pid
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 10, duration_s=5.0).run(10)
        t0 = probe.feed_realtime("", run, 4.5, {1.5: lambda: os.kill(pid, signal.SIGSTOP),
                                                1.8: lambda: os.kill(pid, signal.SIGCONT)})
        spin_for(probe.ex, 0.3)
        d = probe.diag()
        sent = len(probe.sent_at)
        if int(d["frames"]) + int(d["shed_frames"]) < 2 * sent / 3:
            return None
        after = [m for m in probe.states[""] if to_sec(m.header.stamp) - t0 > 2.0]
        settled = [m for m in probe.states[""] if to_sec(m.header.stamp) - t0 > 3.5]
        _, x, truth = _matched_errors(settled, run, offset=t0)
        assert proc.stop(signal.SIGINT)[1] == 0
        return d, len(after), float(np.sqrt(np.mean((x[:, 1] - truth[:, 1]) ** 2)))
    finally:
        probe.close()
        if proc.proc.poll() is None:
            os.kill(pid, signal.SIGCONT)
            proc.stop()


BUSY_LOOP = "while True: pass"


PROBE_LATE_S = 0.025  # a frame the probe itself sent later than this after its stamp
BEHIND_FRAMES = 10  # 0.1 s of frames at 100 Hz: twice the node's lag bound


def test_beside_two_busy_processes_the_node_answers_in_time(env, tmp_path):
    """The lab PC's load, as two busy processes on this 2-core machine: frames at 100 Hz in
    real time. The node never resets, in any attempt; and in an attempt it answers at least 95 %
    of the frames with a p99 latency of at most 20 ms. The latency runs from the probe's publish
    call to the state's arrival. The probe starves beside the same busy processes too, so it runs
    rclpy's C++ executor (the cheapest); the share is of the frames it managed to send within
    PROBE_LATE_S of their stamps (one it sent later reaches the node already stale, and the node
    rightly sheds it); and a second attempt may decide. A restart is allowed only in an attempt
    in which the node fell behind by BEHIND_FRAMES or more (shed, or dropped from its KEEP_LAST
    queue while the VM starved the process: a restart after that was seen once in some 60
    suite runs, with a third busy loop beside them; docs/benchmarks.md), and such an attempt
    cannot decide."""
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(2)]
    try:
        results = []
        for attempt in range(2):
            results.append(_busy_attempt(env, tmp_path, f"busy{attempt}"))
            share, p99, starved = results[-1]
            if share >= 0.95 and p99 <= 0.020 and not starved:
                break
        assert any(share >= 0.95 and p99 <= 0.020 and not starved
                   for share, p99, starved in results), results
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def _busy_attempt(env, tmp_path, name: str) -> tuple[float, float, bool]:
    """(the share of the frames sent on time that were answered, the p99 latency [s], whether
    the filter restarted: only after the node fell behind)."""
    proc = start_node(env, tmp_path, name, realtime=True)
    probe = Probe(executor=make_executor())  # the probe starves too: its cheapest executor
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 11, duration_s=7.0).run(11)
        t0 = probe.feed_realtime("", run, 6.0)
        spin_for(probe.ex, 0.3)
        sent = [t0 + t for t, ok in zip(run.cam_t, run.cam_valid)
                if ok and 1.0 <= t - run.cam_t[0] < 6.0]  # after the first second
        window = [s for s in probe.sent_at if sent[0] - 1e-6 <= s <= sent[-1] + 1e-6]
        on_time = {s for s in window if probe.sent_at[s] - s <= PROBE_LATE_S}
        assert len(window) >= 0.95 * len(sent) and len(on_time) >= 0.5 * len(window)
        stamps = np.array([to_sec(m.header.stamp) for m in probe.states[""]])
        arrival = np.array(probe.arrivals[""])
        keep = (stamps >= sent[0] - 1e-6) & (stamps <= sent[-1] + 1e-6)
        d = probe.diag()
        assert int(d["resets"]) == 0, d
        starved = int(d["divergences"]) + int(d["camera_timeouts"]) > 0
        missed = len(probe.sent_at) - int(d["frames"])  # shed, or dropped before it took them
        assert not starved or missed >= BEHIND_FRAMES, (missed, d)
        published = np.array([probe.sent_at[t] for t in stamps[keep]])
        latency = arrival[keep] - published
        assert latency.min() > 0.0  # the same clock on both sides
        share = len(on_time & set(stamps[keep].tolist())) / len(on_time)
        return share, float(np.percentile(latency, 99)), starved
    finally:
        probe.close()
        proc.stop()


def test_bad_parameters_file_stops_with_a_clear_error(env, tmp_path):
    custom = yaml.safe_load((ROOT / "config" / "dnano.yaml").read_text())
    custom["/**"]["ros__parameters"]["vehicle"]["mass_kg"] = -2.0
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(custom))
    e, _ = env
    proc = Process(["estimator_node", "--ros-args", "--params-file", str(path)], e,
                   tmp_path / "bad.log")
    rc = proc.proc.wait(20)
    assert rc != 0
    assert "vehicle.mass_kg" in proc.output()


IMU_AHEAD_S = 0.15


def test_node_fuses_imu_and_wheel_and_publishes_the_horizon(env, tmp_path):
    from nav_msgs.msg import Path
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64MultiArray

    from msg_adapters.horizon import SLIP_FIELDS, slip_angles_from_msg

    # every message counts here: reliable inputs with deep queues, and the run paced at the
    # camera's rate, so that a loaded machine delays messages rather than drops them. The
    # camera's stream runs IMU_AHEAD_S behind the IMU's (more than history_s): the IMU's
    # samples wait for the frames, which are fused, not refused as too old
    proc = start_node(env, tmp_path, "imu", "-p", "sensors.imu_enabled:=true",
                      "-p", "sensors.wheel_enabled:=true", "-p", "qos_reliability:=reliable",
                      "-p", "input_queue_depth:=600")
    probe = Probe()
    imu_pub = probe.node.create_publisher(Imu, "imu/data_raw", 1000)
    wheel_pub = probe.node.create_publisher(JointState, "wheel_speeds", 600)
    paths, slips = [], []
    probe.node.create_subscription(Path, "horizon/path", paths.append, 600)
    probe.node.create_subscription(Float64MultiArray, "horizon/slip_angles", slips.append, 600)
    try:
        probe.wait_connected()
        assert spin_until(probe.ex, lambda: imu_pub.get_subscription_count() > 0
                          and wheel_pub.get_subscription_count() > 0, 5.0)
        run = make_scenario("drift", 1, duration_s=5.0).run(1)
        i = w = 0
        t_start = time.time()
        for k in range(len(run.cam_t) - 30):
            while i < len(run.imu_t) and run.imu_t[i] <= run.cam_t[k] + IMU_AHEAD_S:
                m = Imu()
                m.header.stamp = from_sec(run.imu_t[i])
                m.header.frame_id = "imu_link"
                m.angular_velocity.z = float(run.imu[i, 0])
                m.linear_acceleration.x = float(run.imu[i, 1])
                m.linear_acceleration.y = float(run.imu[i, 2])
                imu_pub.publish(m)
                i += 1
            while w < len(run.wheel_t) and run.wheel_t[w] <= run.cam_t[k]:
                m = JointState()
                m.header.stamp = from_sec(run.wheel_t[w])
                m.name = ["rear_left_wheel_joint", "rear_right_wheel_joint"]
                m.velocity = [float(run.wheel_omega[w])] * 2
                wheel_pub.publish(m)
                w += 1
            cmd = (run.cmd_t[k - 1], *run.cmd_u[k - 1]) if k > 0 else None
            probe.send("", run.cam_t[k], run.cam_z[k], cmd)
            spin_until(probe.ex, lambda k=k: time.time() >= t_start + 0.01 * (k + 1), 1.0)
        assert spin_until(probe.ex, lambda: len(probe.states[""]) >= 460 and len(paths) >= 460,
                          20.0), (len(probe.states[""]), len(paths), proc.output()[-2000:])
        _, x, truth = _matched_errors(probe.states[""][100:], run)
        assert np.sqrt(np.mean((x[:, 5] - truth[:, 5]) ** 2)) < 0.1  # camera alone: about 0.2
        d = probe.diag()
        assert int(d["imu_fused"]) >= 0.9 * len(run.imu_t)  # the last frame's 0.15 s wait
        assert int(d["rejected_out_of_order"]) == 0 and int(d["sensor_waited"]) > 500
        assert float(d["camera_behind_s"]) > 0.1 and "behind the IMU" in d["message"]
        assert int(d["wheel_fused"]) >= 0.9 * len(run.wheel_t)
        assert abs(float(d["gyro_bias_z_rad_s"]) - run.imu_bias[-1, 0]) < 0.01
        names = probe.tyres[""][-1].name
        assert names[-3:] == ["slip_ratio_rear", "slip_ratio_rear_wheel", "Ffx"]

        by_stamp = {to_sec(m.header.stamp): m for m in probe.states[""]}
        errs = []
        for p in paths[100:]:
            t0 = to_sec(p.header.stamp)
            assert t0 in by_stamp and len(p.poses) == 11 and p.header.frame_id == "track"
            ts = np.array([to_sec(q.header.stamp) for q in p.poses])
            np.testing.assert_allclose(ts - t0, 0.01 * np.arange(11), atol=2e-9)
            end = run.x[run.truth_index(ts[-1])]
            errs.append(math.hypot(p.poses[-1].pose.position.x - end[0],
                                   p.poses[-1].pose.position.y - end[2]))
        assert np.sqrt(np.mean(np.square(errs))) < 0.03  # 100 ms ahead
        s = slips[-1]
        assert [d.size for d in s.layout.dim] == [11, 3] and s.layout.dim[1].label == SLIP_FIELDS
        rows = slip_angles_from_msg(s)
        np.testing.assert_allclose(np.diff([r[0] for r in rows]), 0.01, atol=2e-9)
        last = tyres_from_msg(probe.tyres[""][-1])
        assert rows[0][2] == pytest.approx(last["slip_angle_rear"], abs=1e-12)

        res = probe.call(SetParameters, "/estimator_node/set_parameters", SetParameters.Request(
            parameters=[_param("sensors.imu_enabled", False)]))
        assert not res.results[0].successful and "restart" in res.results[0].reason
        _, rc = proc.stop(signal.SIGINT)
        assert rc == 0, proc.output()
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_node_publishes_the_state_predicted_to_now(env, tmp_path):
    # frames stamped 30 ms before they are sent (a camera's latency): with publish_time now,
    # the state is stamped on arrival and predicted to it
    proc = start_node(env, tmp_path, "now", "-p", "publish_time:=now", "-p", "horizon_steps:=0")
    probe = Probe()
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 5, duration_s=3.0).run(5)
        clock = probe.node.get_clock()
        t_base = to_sec(clock.now().to_msg()) - 0.03
        sent = {}
        for k in range(len(run.cam_t)):
            cmd = (t_base + run.cmd_t[k - 1], *run.cmd_u[k - 1]) if k > 0 else None
            target = t_base + run.cam_t[k] + 0.03
            while to_sec(clock.now().to_msg()) < target:
                spin_for(probe.ex, 0.001)
            probe.send("", t_base + run.cam_t[k], run.cam_z[k], cmd)
            sent[k] = to_sec(clock.now().to_msg())
        assert spin_until(probe.ex, lambda: len(probe.states[""]) >= 290, 5.0)
        lags, errs = [], []
        for m in probe.states[""][100:]:
            t = to_sec(m.header.stamp) - t_base  # the state's time on the run's clock
            x = state_from_odometry(m)
            truth = run.x[run.truth_index(t)]
            errs.append(math.hypot(x[0] - truth[0], x[2] - truth[2]))
            k = int(round((t - 0.03) / 0.01))  # the frame it answers, sent about t
            lags.append(t - run.cam_t[min(max(k, 0), len(run.cam_t) - 1)])
        # stamped at the node's now: 30 ms after capture plus transport, not at capture
        assert 0.025 < np.median(lags) < 0.06
        assert np.sqrt(np.mean(np.square(errs))) < 0.005  # the car moved 4 to 7 cm meanwhile
        _, rc = proc.stop(signal.SIGINT)
        assert rc == 0, proc.output()
    finally:
        probe.close()
        if proc.proc.poll() is None:
            proc.stop()


def test_node_with_the_model_blend_reports_the_dynamic_models_share(env, tmp_path):
    """filter.imm_enabled from the command line: the node estimates as before and reports the
    IMM's dynamic-mode probability in /diagnostics (high: the simulator's car fits its model)."""
    proc = start_node(env, tmp_path, "imm", "-p", "filter.imm_enabled:=true",
                      "-p", "horizon_steps:=0")
    probe = Probe()
    try:
        probe.wait_connected()
        run = make_scenario("nominal", 6, duration_s=3.0).run(6)
        probe.feed("", run)
        assert spin_until(probe.ex, lambda: len(probe.states[""]) >= 280, 5.0)
        _, x, truth = _matched_errors(probe.states[""][100:], run)
        assert np.sqrt(np.mean((x[:, 3] - truth[:, 3]) ** 2)) < 0.03
        d = probe.diag()
        assert 0.5 < float(d["model_probability"]) <= 1.0, d
        assert int(d["resets"]) == 0
        assert proc.stop(signal.SIGINT)[1] == 0
    finally:
        probe.close()

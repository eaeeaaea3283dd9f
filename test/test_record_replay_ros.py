"""recorder and orca_play as real processes over DDS on loopback, and live replay against
offline replay."""

from __future__ import annotations

import re
import signal
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_helpers import BIN, ROOT, Process, rclpy_session, spin_for, spin_until  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from msg_adapters import cdr  # noqa: E402
from msg_adapters.outputs import state_from_odometry  # noqa: E402
from msg_adapters.time import from_sec, to_sec  # noqa: E402
from orca_estimator.bag import BagReader  # noqa: E402
from orca_estimator.offline.replay import replay  # noqa: E402
from orca_estimator.sim.scenarios import make_scenario  # noqa: E402
from orca_estimator.sim.sim_bag import write_run  # noqa: E402

pytestmark = pytest.mark.ros
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with rclpy_session(tmp_path_factory.mktemp("ros"), 7) as session:
        yield session


def _written(output: str) -> int:
    m = re.search(r"recorder: wrote (\d+) messages", output)
    assert m, output
    return int(m.group(1))


def _publisher(name: str):
    """A node of this test process to publish from, and its executor."""
    node = rclpy.create_node(name)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    return node, ex


def _wait_subscribed(ex, pubs, timeout=15.0):
    assert spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout)
    spin_for(ex, 0.3)


def test_sigint_at_full_rate_keeps_every_acknowledged_message(env, tmp_path):
    e, _ = env
    out = tmp_path / "fast.mcap"
    rec = Process(["recorder", "--ros-args", "-p", f"output:={out}",
                   "-p", "topics:=[/fast_a, /fast_b]"], e, tmp_path / "rec.log")
    node, ex = _publisher("fast_pub")
    pubs = [node.create_publisher(PoseStamped, t, RELIABLE) for t in ("/fast_a", "/fast_b")]
    try:
        _wait_subscribed(ex, pubs)
        sent, t_end = 0, time.monotonic() + 2.0
        killed = False
        while time.monotonic() < t_end + 0.5:
            msg = PoseStamped()
            msg.header.stamp = from_sec(1000.0 + sent * 1e-3)
            msg.pose.position.x = float(sent)
            pubs[sent % 2].publish(msg)
            sent += 1
            if not killed and time.monotonic() > t_end:
                rec.proc.send_signal(signal.SIGINT)  # while messages are still flowing
                killed = True
        _, rc = rec.stop(signal.SIGINT, timeout=5.0)
        assert rc == 0
        n = _written(rec.output())
        msgs = list(BagReader(out).messages())
        assert len(msgs) == n > 1000
        assert BagReader(out).message_count() == n  # summary and statistics were written
        assert n <= sent
        xs = [_x(m.data) for m in msgs]
        assert len(set(xs)) == n  # no duplicates
        # a second recorder on the same output refuses, and the recording is untouched
        before = out.read_bytes()
        again = Process(["recorder", "--ros-args", "-p", f"output:={out}"], e,
                        tmp_path / "again.log")
        assert again.proc.wait(20) == 2
        assert "exists" in again.output() and out.read_bytes() == before
    finally:
        ex.shutdown()
        node.destroy_node()


def _x(data: bytes) -> float:
    return cdr.decode_pose_stamped(data)[1][0]


def test_ten_topics_at_100_hz_are_recorded_without_loss(env, tmp_path):
    e, _ = env
    out = tmp_path / "load_bag"
    topics = [f"/load/t{i}" for i in range(10)]
    rec = Process(["recorder", "--ros-args", "-p", f"output:={out}", "-p", "folder:=true",
                   "-p", f"topics:=[{', '.join(topics)}]"], e, tmp_path / "load.log")
    node, ex = _publisher("load_pub")
    pubs = [node.create_publisher(Float64MultiArray, t, RELIABLE) for t in topics]
    try:
        _wait_subscribed(ex, pubs)
        period, n_ticks = 0.01, 500  # 5 s
        t_next = time.monotonic()
        for k in range(n_ticks):
            for p in pubs:
                p.publish(Float64MultiArray(data=[float(k)] * 8))
            t_next += period
            while time.monotonic() < t_next:
                ex.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
        spin_for(ex, 0.5)
        _, rc = rec.stop(signal.SIGINT, timeout=5.0)
        assert rc == 0
        counts: dict[str, int] = {}
        for m in BagReader(out).messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
        assert counts == {t: n_ticks for t in topics}
        assert (out / "metadata.yaml").is_file()
    finally:
        ex.shutdown()
        node.destroy_node()


def test_a_killed_recorder_loses_at_most_its_last_second(env, tmp_path):
    """SIGKILL gives the recorder no chance to close its file: what is on the disk is what it
    had written. Poses alone at 100 Hz fill a 256 KiB chunk in 23 s: with chunks written
    only when full, all 4 s would be lost. Every pose older than chunk_max_age_s (1 s) before
    the kill is in the file, read back as a truncated bag."""
    e, _ = env
    out = tmp_path / "killed.mcap"
    rec = Process(["recorder", "--ros-args", "-p", f"output:={out}",
                   "-p", "topics:=[/killed/pose]"], e, tmp_path / "killed.log")
    node, ex = _publisher("killed_pub")
    pub = node.create_publisher(PoseStamped, "/killed/pose", RELIABLE)
    try:
        _wait_subscribed(ex, [pub])
        sent: list[float] = []  # each pose's send time (monotonic)
        t_next = time.monotonic()
        while len(sent) < 400:  # 4 s at 100 Hz
            msg = PoseStamped()
            msg.header.stamp = from_sec(1000.0 + 0.01 * len(sent))
            msg.pose.position.x = float(len(sent))
            pub.publish(msg)
            sent.append(time.monotonic())
            t_next += 0.01
            spin_for(ex, max(0.0, t_next - time.monotonic()))
        rec.proc.kill()
        t_kill = time.monotonic()
        assert rec.proc.wait(10.0) == -9
        reader = BagReader(out)
        xs = [_x(m.data) for m in reader.messages()]
        assert reader.report.truncated  # no summary: the file was never closed
        older = sum(t < t_kill - 1.5 for t in sent)  # the age bound, and the flush timer's 0.5 s
        assert xs == [float(k) for k in range(len(xs))], "in order, none twice, none missing"
        assert len(xs) >= older > 200, (len(xs), older)
    finally:
        ex.shutdown()
        node.destroy_node()


def test_a_full_disk_stops_the_recorder_with_one_line_and_a_readable_bag(env, tmp_path):
    """The file may grow to 1 MiB only (RLIMIT_FSIZE: writes past it fail as on a full disk).
    The recorder stops by itself with status 1 and one line saying why, not a traceback; what
    it wrote whole before reads back, in order."""
    e, _ = env
    out = tmp_path / "full.mcap"
    rec = Process(["/bin/bash", "-c", f"ulimit -f 1024; exec {BIN / 'recorder'} --ros-args "
                   f"-p output:={out} -p 'topics:=[/full/data]'"], e, tmp_path / "full.log")
    node, ex = _publisher("full_pub")
    pub = node.create_publisher(Float64MultiArray, "/full/data", RELIABLE)
    rng = np.random.default_rng(3)
    try:
        _wait_subscribed(ex, [pub])
        for k in range(300):  # 8 KiB each that zstd cannot shrink: 2.4 MB in 3 s
            pub.publish(Float64MultiArray(data=[float(k), *rng.random(1000)]))
            spin_for(ex, 0.01)
            if rec.proc.poll() is not None:
                break
        assert rec.proc.wait(10.0) == 1
        log = rec.output()
        assert "recorder: cannot write" in log and "File too large" in log, log
        assert "Traceback" not in log and "Exception in" not in log, log
        reader = BagReader(out)
        ks = [cdr.decode_float64_multi_array(m.data)[0] for m in reader.messages()]
        assert reader.report.truncated and len(ks) > 50, (len(ks), reader.report)
        assert ks == [float(k) for k in range(len(ks))]
    finally:
        ex.shutdown()
        node.destroy_node()


# Fast DDS resends a reliable sample lost in transit at its writer's next heartbeat (every 3 s by
# default), and holds that topic's later samples until then while the other topics go on. The
# node then sees frames seconds behind its newest IMU sample: the IMU's samples wait for them,
# for camera_timeout_s at most, and those that waited longer are dropped (the log says so).
HELD_UP = ("time jumped back", "waited for the camera")


@pytest.mark.parametrize("sensors", [False, True], ids=["camera", "imu+wheel"])
def test_live_replay_gives_the_offline_estimates(env, tmp_path, params, sensors):
    """The node, fed a bag by orca_play, publishes what the offline replay estimates. With the
    IMU and wheel speeds, which the node hands to the pipeline just before each frame, in the
    order they came, rather than as each arrives. An attempt in which DDS held a topic up behind
    the others (HELD_UP: a datagram lost on a starved machine; seen once in some 60 suite runs)
    is repeated once, and every assertion holds on an attempt DDS delivered in order."""
    e, _ = env
    run = make_scenario("nominal", 13, duration_s=4.0).run(13)
    bag = write_run(run, tmp_path / "live.mcap")
    on = {"sensors.imu_enabled": sensors, "sensors.wheel_enabled": sensors}
    offline = replay(bag, params.replace(**on), keep_tracks=True)
    off = {round(t, 6): x for t, x in zip(offline.tracks["ekf"].t, offline.tracks["ekf"].x)}
    for attempt in range(2):
        out = tmp_path / f"attempt{attempt}"
        out.mkdir()
        states, log = _live_attempt(e, out, bag, on, offline.frames)
        if not any(h in log for h in HELD_UP):
            break
    assert not any(h in log for h in HELD_UP), "DDS held a topic up behind the others twice"
    assert len(states) == offline.frames
    diffs = []
    for m in states:
        t = round(to_sec(m.header.stamp), 6)
        diffs.append(np.abs(state_from_odometry(m) - off[t])[[0, 1, 2, 3, 5]])
    diffs = np.array(diffs)
    assert np.max(diffs[:, [0, 2]]) < 1e-4  # position [m]
    assert np.max(diffs[:, [1, 3]]) < 1e-3  # vx, vy [m/s]
    assert np.max(diffs[:, 4]) < 1e-2  # yaw rate [rad/s]


def _live_attempt(e, out, bag, on: dict, frames: int) -> tuple[list[Odometry], str]:
    """A fresh node fed the bag once: the states it published, and its log."""
    node_proc = Process(["estimator_node", "--ros-args", "--params-file",
                         str(ROOT / "config/dnano.yaml"), "-p", "use_sim_time:=true",
                         "-p", "qos_reliability:=reliable",
                         # every frame, as the offline replay: nothing shed on a busy
                         # machine, and queues that hold the whole bag should the node stall
                         "-p", "max_input_lag_s:=0.0", "-p", "input_queue_depth:=1000",
                         *(a for k, v in on.items() for a in ("-p", f"{k}:={str(v).lower()}"))],
                        e, out / "node.log")
    probe = rclpy.create_node("live_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(probe)
    states: list[Odometry] = []
    probe.create_subscription(Odometry, "/state", states.append, RELIABLE)
    sensors = on["sensors.imu_enabled"]
    try:
        assert spin_until(ex, lambda: probe.count_publishers("/state") > 0, 15.0)
        spin_for(ex, 0.5)
        player = Process(["orca_play", str(bag), "--rate", "2.0", "--wait-subscribers", "10",
                          "--topics", "/camera/pose", "/command",
                          *(("/imu/data_raw", "/wheel_speeds") if sensors else ())], e,
                         out / "play.log")
        assert spin_until(ex, lambda: player.proc.poll() is not None, 30.0)
        assert player.proc.returncode == 0, player.output()
        spin_until(ex, lambda: len(states) >= frames, 3.0)
        assert node_proc.stop()[1] == 0, node_proc.output()
        return states, node_proc.output()
    finally:
        ex.shutdown()
        probe.destroy_node()
        if node_proc.proc.poll() is None:
            node_proc.stop()

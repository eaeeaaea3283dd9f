"""bridge_node against firmware_sim over a real pseudo-terminal, both real processes; this
test process plays the controller over DDS on loopback. Faults are injected by the firmware."""

from __future__ import annotations

import collections
import json
import math
import re
import signal
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import Process, rclpy_session, spin_for, spin_until  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from msg_adapters.command import joint_state_command  # noqa: E402
from msg_adapters.diagnostics import values_of  # noqa: E402
from msg_adapters.time import from_sec, to_sec  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with rclpy_session(tmp_path_factory.mktemp("ros"), 13) as session:
        yield session


class Rig:
    """firmware_sim + bridge_node + this process's probe node."""

    def __init__(self, env, tmp, fw_args=(), bridge_args=()) -> None:
        e, _ = env
        self.link = tmp / "pty" / "ttyORCA"
        self.log = tmp / "fw.jsonl"
        self.fw = Process(["firmware_sim", "--link", str(self.link), "--log", str(self.log),
                           *fw_args], e, tmp / "fw.out")
        end = time.monotonic() + 10
        while not self.link.exists() and time.monotonic() < end:
            time.sleep(0.02)
        self.bridge = Process(["bridge_node", "--ros-args", "-p", f"port:={self.link}",
                               *bridge_args], e, tmp / "bridge.out")
        self.node = rclpy.create_node("bridge_probe")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.cmd_pub = self.node.create_publisher(JointState, "command", 10)
        self.imu: list[tuple[float, Imu]] = []
        self.diags: list[dict] = []
        self.node.create_subscription(Imu, "imu/data_raw",
                                      lambda m: self.imu.append((time.time(), m)), 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 10)
        assert spin_until(self.ex, lambda: len(self.imu) > 10 and self.diags, 15.0), (
            self.bridge.output() + self.fw.output())

    def _diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "bridge":
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                self.diags.append({"level": level, "message": st.message, **values_of(st)})

    def send(self, duty: float, steering: float) -> None:
        self.cmd_pub.publish(joint_state_command(from_sec(time.time()), duty, steering))

    def fw_log(self) -> list[dict]:
        return [json.loads(line) for line in self.log.read_text().splitlines() if line]

    def last_diag(self, timeout: float = 3.0) -> dict:
        n = len(self.diags)
        assert spin_until(self.ex, lambda: len(self.diags) > n, timeout)
        return self.diags[-1]

    def close(self) -> None:
        for p in (self.bridge, self.fw):
            if p.proc.poll() is None:
                p.stop(signal.SIGINT, timeout=3.0)
        self.ex.shutdown()
        self.node.destroy_node()


def _logged_imu(log):
    return {(round(r["gyro"][2], 3), round(r["accel"][0], 2), round(r["accel"][1], 2)): r
            for r in log if r["kind"] == "imu"}


def test_end_to_end_commands_imu_clamping_and_the_watchdog(env, tmp_path):
    rig = Rig(env, tmp_path)
    try:
        t_last = 0.0
        for k in range(100):  # 1 s at 100 Hz, the last one out of range
            duty, steer = (0.2 + 0.002 * k, 0.1) if k < 99 else (1.5, -0.9)
            rig.send(duty, steer)
            t_last = time.monotonic()
            spin_for(rig.ex, 0.01)
        # refused, counted, and no fresher than the last good one for the watchdog
        rig.cmd_pub.publish(joint_state_command(from_sec(time.time()), math.nan, 0.1))
        rig.cmd_pub.publish(b"\x00\x01\x00\x00not a JointState")  # malformed bytes
        spin_for(rig.ex, 0.6)  # the controller falls silent
        log = rig.fw_log()
        cmds = [r for r in log if r["kind"] == "command"]
        armed = [r for r in cmds if r["armed"]]
        assert len(armed) > 30
        assert any(abs(r["duty"] - (0.2 + 0.002 * 50)) < 0.01 for r in armed)
        assert armed[-1]["duty"] == pytest.approx(1.0) and armed[-1]["steering"] == pytest.approx(
            -0.35)  # clamped
        seqs = [r["seq"] for r in cmds]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        neutral = [r for r in cmds if not r["armed"] and r["t"] > t_last]
        assert neutral, "no neutral command after the controller went silent"
        assert neutral[0]["t"] - t_last <= 0.15  # measured: watchdog within 150 ms
        assert neutral[0]["duty"] == 0.0 and neutral[0]["steering"] == 0.0
        d = rig.last_diag()
        assert int(d["commands_clamped"]) == 1 and d["watchdog_active"] == "True"
        assert int(d["commands_rejected"]) == 2
        assert d["level"] == 1 and "watchdog" in d["message"]
        # IMU: values as the firmware sent them, REP-145, stamped at sampling time. The stamp
        # is checked against the firmware's own log of when it sampled (its monotonic clock,
        # moved to wall time), not against when this probe received it: beside a busy process
        # the bridge can be starved for seconds (seen once: a sample 5.5 s old on arrival),
        # and then a correct stamp is old. What the bridge controls is the clock mapping.
        log = rig.fw_log()
        logged = _logged_imu(log)
        unique = {k for k, n in collections.Counter(
            (round(r["gyro"][2], 3), round(r["accel"][0], 2), round(r["accel"][1], 2))
            for r in log if r["kind"] == "imu").items() if n == 1}
        wall_minus_monotonic = time.time() - time.monotonic()
        matched, sync_err = 0, []
        for i, (t_recv, m) in enumerate(rig.imu[20:]):
            key = (round(m.angular_velocity.z, 3), round(m.linear_acceleration.x, 2),
                   round(m.linear_acceleration.y, 2))
            stamp = to_sec(m.header.stamp)
            matched += key in logged
            if key in unique and i >= 80:  # after the clock line's first refits (every 50)
                sync_err.append(stamp - (logged[key]["t"] + wall_minus_monotonic))
            assert m.header.frame_id == "imu_link" and m.orientation_covariance[0] == -1.0
            assert 9.0 < m.linear_acceleration.z < 10.6  # z up: +g at rest
            assert t_recv - stamp > -0.002  # sampled before it was read, never after
        assert matched > 0.95 * len(rig.imu[20:])
        # the lower envelope of the read delays: the stamp is the sampling time plus the least
        # delay (a fraction of a millisecond here). Percentiles, since a value can still match
        # a neighbour's (the wire's float32 against the log's float64, rounded)
        err = np.abs(np.array(sync_err))
        assert len(err) > 50
        assert np.median(err) < 0.002 and np.percentile(err, 95) < 0.01, np.percentile(
            err, [50, 95, 100])
        stamps = np.array([to_sec(m.header.stamp) for _, m in rig.imu[50:]])
        assert np.median(np.diff(stamps)) == pytest.approx(0.005, abs=0.0005)  # 200 Hz
    finally:
        rig.close()


def test_bit_flips_garbage_and_partial_frames_never_pass_as_data(env, tmp_path):
    rig = Rig(env, tmp_path, fw_args=["--bit-flip-rate", "0.002", "--garbage-every", "0.05",
                                      "--partial-every", "0.07", "--seed", "4"])
    try:
        spin_for(rig.ex, 3.0)
        log = rig.fw_log()
        logged = _logged_imu(log)
        seqs = []
        for _, m in rig.imu:
            key = (round(m.angular_velocity.z, 3), round(m.linear_acceleration.x, 2),
                   round(m.linear_acceleration.y, 2))
            assert key in logged  # every accepted sample is one the firmware really sent
            seqs.append(logged[key]["seq"])
        # good frames keep flowing: of what the firmware sent while the bridge was reading
        # (not before the link and this probe were up), most arrive
        sent = sum(1 for r in log if r["kind"] == "imu" and min(seqs) <= r["seq"] <= max(seqs))
        assert len(rig.imu) > 0.8 * sent
        d = rig.last_diag()
        assert int(d["crc_errors"]) > 0 and int(d["framing_errors"]) > 0
    finally:
        rig.close()


def test_unplug_replug_and_firmware_reset(env, tmp_path):
    rig = Rig(env, tmp_path, fw_args=["--unplug-at", "1.5", "--unplug-for", "1.0",
                                      "--reset-at", "4.0"])
    try:
        spin_for(rig.ex, 6.0)
        log = rig.fw_log()
        replug = _wall(next(r["t"] for r in log if r["kind"] == "replug"))
        # What the bridge controls: it reopens the port within 0.5 s of its return (backoff
        # capped at 0.4 s), by its own log's clock. How soon this process then sees IMU
        # messages depends on the machine's load as well: it must see them, within 3 s.
        ups = [float(m) for m in re.findall(r"\[INFO\] \[([0-9.]+)\] \[bridge_node\]: link up",
                                            rig.bridge.output())]
        after = [t for t in ups if t > replug - 0.05]
        assert after and after[0] - replug < 0.5, (ups, replug)
        resumed = [t for t, _ in rig.imu if t > replug]
        assert resumed and resumed[0] - replug < 3.0
        d = rig.last_diag()
        assert int(d["disconnects"]) >= 1 and int(d["reconnects"]) >= 2
        assert int(d["firmware_resets"]) >= 1
        t_reset = next(r["t"] for r in log if r["kind"] == "reset")
        after = [m for t, m in rig.imu if t > _wall(t_reset) + 0.3]
        st = np.array([to_sec(m.header.stamp) for m in after])
        # No gap of the bridge's own. The firmware simulator beside a busy process can itself
        # be starved (seen: 79 ms between two samples, and the same gap in the stamps), so a
        # gap is measured against its log of when it sampled, from a little before the window.
        sampled = [r["t"] for r in log if r["kind"] == "imu" and r["t"] > t_reset + 0.2]
        fw_gap = float(np.max(np.diff(sampled)))
        assert len(st) > 50 and np.all(np.diff(st) > 0)
        assert np.max(np.diff(st)) < max(0.05, fw_gap + 0.01), (np.max(np.diff(st)), fw_gap)
        assert rig.bridge.proc.poll() is None  # the node stayed up throughout
    finally:
        rig.close()


def _wall(t_monotonic: float) -> float:
    """The firmware logs CLOCK_MONOTONIC (system wide); the probe logs wall time."""
    return t_monotonic + (time.time() - time.monotonic())


def test_blocked_writes_do_not_stall_the_bridge(env, tmp_path):
    rig = Rig(env, tmp_path, fw_args=["--stall-at", "1.0", "--stall-for", "3.5"],
              bridge_args=["-p", "command_rate_hz:=2000.0"])
    try:
        spin_for(rig.ex, 4.5)  # the pty holds about 20 kB: it fills within the stall
        d = rig.last_diag()
        assert int(d["writes_blocked"]) > 0
        n = len(rig.imu)
        spin_for(rig.ex, 0.5)
        assert len(rig.imu) > n + 50  # samples kept flowing
    finally:
        rig.close()


def test_wrong_protocol_version_gets_a_clear_error(env, tmp_path):
    e, _ = env
    link = tmp_path / "pty" / "ttyV2"
    fw = Process(["firmware_sim", "--link", str(link), "--version", "2"], e,
                 tmp_path / "fw2.out")
    end = time.monotonic() + 10
    while not link.exists() and time.monotonic() < end:
        time.sleep(0.02)
    bridge = Process(["bridge_node", "--ros-args", "-p", f"port:={link}"], e,
                     tmp_path / "br2.out")
    node = rclpy.create_node("v2_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    try:
        assert spin_until(ex, lambda: any(
            "version mismatch" in s.message for d in diags for s in d.status), 10.0)
        msg = next(s.message for d in diags for s in d.status if "version" in s.message)
        assert "v2" in msg and "v1" in msg
    finally:
        for p in (bridge, fw):
            p.stop()
        ex.shutdown()
        node.destroy_node()


def test_a_dead_bridge_trips_the_firmware_failsafe(env, tmp_path):
    rig = Rig(env, tmp_path, fw_args=["--failsafe-timeout", "0.25"])
    try:
        for _ in range(60):
            rig.send(0.4, 0.0)
            spin_for(rig.ex, 0.01)
        rig.bridge.proc.kill()  # no clean shutdown, no last neutral command
        t_kill = time.monotonic()
        time.sleep(0.8)
        log = rig.fw_log()
        fs = [r for r in log if r["kind"] == "failsafe" and r["active"] and r["t"] > t_kill]
        assert fs and fs[0]["t"] - t_kill < 0.25 + 0.1
    finally:
        rig.close()

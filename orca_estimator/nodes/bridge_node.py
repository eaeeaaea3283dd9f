"""`bridge_node`: the link to the car's radio transmitter and its sensor PCB.

    ros2 run orca_estimator bridge_node --ros-args -p port:=/dev/ttyUSB0
    ros2 run orca_estimator bridge_node --ros-args -p transport:=can -p can_interface:=socketcan \
        -p can_channel:=can0

subscribes  command         sensor_msgs/JointState ["throttle", "steering"]
publishes   command_sent    sensor_msgs/JointState: each command as it went out (neutral when the
                            watchdog holds), stamped with its send time: the input the car
                            actually gets, for the estimator
            imu/data_raw    sensor_msgs/Imu (REP-145, frame imu_link, stamped at sampling)
            wheel_speeds    sensor_msgs/JointState (velocity [rad/s] of the rear wheels)
            /diagnostics    diagnostic_msgs/DiagnosticArray, 1 Hz

Commands go out at a fixed rate with sequence numbers. When the last command is older than
`command_timeout_s`, neutral and unarmed commands go out instead (the watchdog), until fresh
ones come. When the port disappears the node stays up and retries with backoff.
"""

from __future__ import annotations

import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState

from msg_adapters import cdr, serialized
from msg_adapters.joints import STEERING, THROTTLE
from orca_estimator.bridge.clock_sync import ClockSync
from orca_estimator.bridge.links import CanLink, LinkError, SerialLink
from orca_estimator.bridge.protocol import VERSION, Command, FirmwareStatus, ImuSample, WheelSample
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import clock_ns, run

PARAMS = {
    "transport": ("serial", "serial or can"),
    "port": ("/dev/ttyUSB0", "serial: a device path, a pty, or any pyserial URL (socket://...)"),
    "baudrate": (460800, "serial baud rate (500 Hz IMU needs >= 460800)"),
    "can_interface": ("socketcan", "python-can interface (socketcan, virtual, slcan, ...)"),
    "can_channel": ("can0", "python-can channel"),
    "command_rate_hz": (50.0, "rate of commands to the transmitter [Hz]"),
    "command_timeout_s": (0.1, "older command: the watchdog sends neutral, unarmed [s]"),
    "duty_min": (-0.1, "command clamp"),
    "duty_max": (1.0, "command clamp"),
    "steering_max_rad": (0.35, "command clamp [rad]"),
    "imu_frame_id": ("imu_link", "frame of imu/data_raw"),
    "wheel_joint_names": (["rear_left_wheel_joint", "rear_right_wheel_joint"], "wheel_speeds"),
    "gyro_variance": (2.5e-5, "angular_velocity_covariance diagonal [(rad/s)^2]"),
    "accel_variance": (2.5e-3, "linear_acceleration_covariance diagonal [(m/s^2)^2]"),
    "reconnect_min_s": (0.05, "first retry after a lost port [s]"),
    "reconnect_max_s": (0.4, "longest wait between retries [s] (resume within 0.5 s)"),
}


class BridgeNode(OrcaNode):
    def __init__(self) -> None:
        super().__init__("bridge_node")
        for k, (default, doc) in PARAMS.items():
            self.declare_parameter(k, default, ParameterDescriptor(description=doc,
                                                                   read_only=True))
        p = {k: self.get_parameter(k).value for k in PARAMS}
        self.p = p
        self.now_ns = clock_ns(self)
        if p["transport"] == "serial":
            self.link = SerialLink(p["port"], int(p["baudrate"]))
        elif p["transport"] == "can":
            self.link = CanLink(p["can_interface"], p["can_channel"])
        else:
            raise SystemExit(f"bridge_node: transport must be serial or can, not {p['transport']}")
        self.lock = threading.Lock()
        self.imu_pub = self.create_publisher(Imu, "imu/data_raw", QoSProfile(
            depth=50, reliability=ReliabilityPolicy.RELIABLE))
        self.wheel_pub = self.create_publisher(JointState, "wheel_speeds", 20)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.sent_pub = self.create_publisher(JointState, "command_sent", 10)
        # raw subscription, CDR bytes out (msg_adapters): no Python message per sample
        self.create_subscription(JointState, "command", self.on_command, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
        self._wheel_names = list(p["wheel_joint_names"])
        self.cmd: tuple[float, float] | None = None
        self.t_cmd = -math.inf
        self.seq = 0
        self.watchdog = False
        self.counts = dict(commands_in=0, commands_clamped=0, commands_rejected=0,
                           commands_sent=0, neutral_sent=0, watchdog_trips=0, imu=0, wheel=0,
                           lost_imu=0, firmware_resets=0, reconnects=0, disconnects=0)
        self.firmware: FirmwareStatus | None = None
        self.last_error = ""
        self.sync = {"imu": ClockSync(), "wheel": ClockSync()}
        self._last_imu_seq: int | None = None
        self._retry_at = 0.0
        self._backoff = p["reconnect_min_s"]
        self._period_counts = dict(imu=0, wheel=0, commands_sent=0)
        self._stop = threading.Event()
        self.create_timer(1.0 / p["command_rate_hz"], self.send_command)
        self.create_timer(1.0, self.publish_diagnostics)
        self.try_connect()
        self.reader = threading.Thread(target=self.read_loop, daemon=True)
        self.reader.start()

    # -- link ----------------------------------------------------------------------------------
    def try_connect(self) -> None:
        now = time.monotonic()
        if self.link.connected or now < self._retry_at:
            return
        try:
            self.link.open()
        except LinkError as exc:
            self.last_error = str(exc)
            self._retry_at = now + self._backoff
            self._backoff = min(self.p["reconnect_max_s"], 2 * self._backoff)
            self.get_logger().warning(f"link down, retrying: {exc}", throttle_duration_sec=2.0)
            return
        self._backoff = self.p["reconnect_min_s"]
        self.counts["reconnects"] += 1
        self.get_logger().info(f"link up: {self.p['transport']} "
                               f"{self.p['port'] if self.p['transport'] == 'serial' else ''}")

    def lost(self, exc: Exception) -> None:
        self.link.close()
        self.counts["disconnects"] += 1
        self.last_error = str(exc)
        self._retry_at = time.monotonic() + self._backoff
        self.get_logger().warning(f"link lost: {exc}")

    def read_loop(self) -> None:
        while not self._stop.is_set():
            if not self.link.connected:
                time.sleep(0.01)
                continue
            try:
                msgs = self.link.receive()
            except LinkError as exc:
                with self.lock:
                    self.lost(exc)
                continue
            host_now = self.now_ns() * 1e-9
            for m in msgs:
                if isinstance(m, ImuSample):
                    self.on_imu(m, host_now)
                elif isinstance(m, WheelSample):
                    self.on_wheel(m, host_now)
                elif isinstance(m, FirmwareStatus):
                    with self.lock:
                        if self.firmware is not None and m.resets != self.firmware.resets:
                            self.counts["firmware_resets"] += 1
                            self.get_logger().warning("firmware reset: sequence numbers and "
                                                      "clock restart")
                        self.firmware = m

    def on_imu(self, s: ImuSample, host_now: float) -> None:
        with self.lock:
            if self._last_imu_seq is not None:
                gap = (s.seq - self._last_imu_seq - 1) & 0xFFFF
                if gap < 1000:
                    self.counts["lost_imu"] += gap
            self._last_imu_seq = s.seq
            self.counts["imu"] += 1
            self._period_counts["imu"] += 1
            stamp = self.sync["imu"].add(s.t_us, host_now)
        # REP-145: no orientation estimate (orientation_covariance[0] = -1)
        self.imu_pub.publish(cdr.encode_imu(
            serialized.ns_from_sec(stamp), self.p["imu_frame_id"], s.gyro, s.accel,
            self.p["gyro_variance"], self.p["accel_variance"]))

    def on_wheel(self, s: WheelSample, host_now: float) -> None:
        with self.lock:
            self.counts["wheel"] += 1
            self._period_counts["wheel"] += 1
            stamp = self.sync["wheel"].add(s.t_us, host_now)
        self.wheel_pub.publish(cdr.encode_joint_state(
            serialized.ns_from_sec(stamp), "", self._wheel_names, (),
            (s.rear_left, s.rear_right)))

    # -- commands ------------------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        try:
            _, duty, steer = serialized.command(data, 0.0)
        except serialized.CdrError:  # a malformed message: rejected, as a NaN command is
            duty = steer = math.nan
        with self.lock:
            self.counts["commands_in"] += 1
            if not (math.isfinite(duty) and math.isfinite(steer)):
                self.counts["commands_rejected"] += 1
                return
            d = min(max(duty, self.p["duty_min"]), self.p["duty_max"])
            s = min(max(steer, -self.p["steering_max_rad"]), self.p["steering_max_rad"])
            if (d, s) != (duty, steer):
                self.counts["commands_clamped"] += 1
            self.cmd = (d, s)
            self.t_cmd = time.monotonic()  # age by arrival: the watchdog guards this link

    def send_command(self) -> None:
        self.try_connect()
        with self.lock:
            fresh = time.monotonic() - self.t_cmd <= self.p["command_timeout_s"]
            if not fresh and not self.watchdog:
                self.counts["watchdog_trips"] += 1
                self.get_logger().warning("no fresh command: sending neutral, unarmed")
            elif fresh and self.watchdog:
                self.get_logger().info("commands back: armed")
            self.watchdog = not fresh
            duty, steer = self.cmd if fresh and self.cmd else (0.0, 0.0)
            command = Command(self.seq, duty, steer, armed=fresh)
            self.seq = (self.seq + 1) & 0xFFFF
            try:
                sent = self.link.send(command)
                if sent:
                    self.counts["commands_sent" if fresh else "neutral_sent"] += 1
                    self._period_counts["commands_sent"] += 1
            except LinkError as exc:
                self.lost(exc)
                sent = False
        if sent:
            self.sent_pub.publish(cdr.encode_joint_state(
                self.now_ns(), "", (THROTTLE, STEERING), (duty, steer)))

    # -- diagnostics ---------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        with self.lock:
            dec = getattr(self.link, "decoder", None)
            st = DiagnosticStatus(name="orca_estimator: bridge", hardware_id="bridge")
            version_errors = dec.stats.version_errors if dec else 0
            if not self.link.connected:
                st.level, st.message = DiagnosticStatus.ERROR, f"link down: {self.last_error}"
            elif version_errors and (self.counts["imu"] == 0):
                st.level = DiagnosticStatus.ERROR
                st.message = (f"protocol version mismatch: firmware speaks v"
                              f"{dec.stats.last_version_seen}, bridge v{VERSION}")
            elif self.watchdog:
                st.level, st.message = DiagnosticStatus.WARN, "watchdog: no fresh command, neutral"
            elif self.firmware is not None and self.firmware.failsafe:
                st.level, st.message = DiagnosticStatus.WARN, "firmware failsafe active"
            else:
                st.level, st.message = DiagnosticStatus.OK, "link up"
            values = dict(self.counts)
            values.update({f"{k}_rate_hz": v for k, v in self._period_counts.items()})
            self._period_counts = dict.fromkeys(self._period_counts, 0)
            values["connected"] = self.link.connected
            values["watchdog_active"] = self.watchdog
            values["writes_blocked"] = self.link.writes_blocked
            if dec is not None:
                values.update(frames_ok=dec.stats.frames, crc_errors=dec.stats.crc_errors,
                              framing_errors=dec.stats.framing_errors,
                              version_errors=version_errors, unknown_type=dec.stats.unknown_type)
            if self.firmware is not None:
                values.update(firmware_failsafe=self.firmware.failsafe,
                              firmware_resets=self.firmware.resets,
                              firmware_commands_received=self.firmware.commands_received)
            values["imu_clock_drift_ppm"] = self.sync["imu"].drift_ppm
            values["last_error"] = self.last_error
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def close(self) -> None:
        self._stop.set()
        self.reader.join(timeout=1.0)
        # leave the car neutral: a last unarmed command
        try:
            self.link.send(Command(self.seq, 0.0, 0.0, armed=False))
        except LinkError:
            pass
        self.link.close()


def main(args: list[str] | None = None) -> int:
    return run(BridgeNode, args, BridgeNode.close, "bridge_node")


if __name__ == "__main__":
    raise SystemExit(main())

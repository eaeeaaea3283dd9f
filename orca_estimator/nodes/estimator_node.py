"""`estimator_node`: the thesis EKF for one or several cars, over ROS 2.

    ros2 run orca_estimator estimator_node --ros-args --params-file config/dnano.yaml

Per car (topic names relative, so `-r __ns:=/car1` namespaces them; with `cars: [a, b]`, each
car's topics sit under a/ and b/):
  subscribes  camera/pose  geometry_msgs/PoseStamped (or PoseWithCovarianceStamped)
              command      sensor_msgs/JointState ["throttle", "steering"] (or Float64MultiArray)
              imu/data_raw sensor_msgs/Imu (with sensors.imu_enabled)
              wheel_speeds sensor_msgs/JointState velocities (with sensors.wheel_enabled)
  publishes   state        nav_msgs/Odometry
              tyres        sensor_msgs/JointState (slip angles, Ffy, Fry, Frx, slip ratios)
              horizon/path         nav_msgs/Path (horizon_steps > 0)
              horizon/slip_angles  std_msgs/Float64MultiArray (msg_adapters/horizon.py)
  service     reset        std_srvs/Trigger: re-initialise this car from its next frame
and ~/reset (every car of the node) and /diagnostics (diagnostic_msgs/DiagnosticArray) at
about 1 Hz. The node only wires ROS to orca_estimator.pipeline.CarEstimator; msg_adapters does
every conversion. Without a params file, every parameter has config/dnano.yaml's value.
"""

from __future__ import annotations

import dataclasses
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from msg_adapters import command as command_adapter
from msg_adapters import diagnostics, serialized
from msg_adapters.pose import POSE_TYPES
from orca_estimator.core.params import ParameterError, field_specs, from_flat
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.estimator_params import NODE_PARAMS
from orca_estimator.nodes.runner import clock_ns, run, warn_ignored_parameters
from orca_estimator.pipeline import CarEstimator, Event, PipelineConfig
from orca_estimator.realtime import LagGate

FRAME_CHECK_EVERY = 100  # poses: one in this many has its frame_id read (a string decode)
# Commands, IMU and wheel samples queued for the pipeline at most: past this many, they are
# handed over without waiting for the next frame (the camera lost, or a slow one).
PENDING_MAX = 16
PIPELINE_FIELDS = {f.name: f for f in dataclasses.fields(PipelineConfig)}
PIPELINE_KEYS = tuple(PIPELINE_FIELDS)
# switching a sensor adds or drops subscriptions and filter states: only at start
START_ONLY = ("sensors.imu_enabled", "sensors.wheel_enabled")


def _descriptor(description: str, rng, read_only: bool, integer: bool = False):
    d = ParameterDescriptor(description=description, read_only=read_only)
    if rng is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
        else:
            d.floating_point_range = [
                FloatingPointRange(from_value=float(rng[0]), to_value=float(rng[1]), step=0.0)
            ]
    return d


class Car:
    """One car's subscriptions, publishers, service and CarEstimator. Every subscription is raw
    and every output is published as CDR bytes (msg_adapters.serialized, the codec of replay
    and the recorder): no Python message object on the per-frame path. Bytes that do not
    decode are counted (`malformed_messages`) and logged, never fused.

    Commands, IMU and wheel samples are decoded and checked for lateness as they arrive, and
    handed to the pipeline, in the order they came, just before the next frame (or once
    PENDING_MAX wait, and before diagnostics and parameter changes). The pipeline makes the
    same calls in the same order, so the estimates are the same; but its code runs once per
    frame instead of once per message. On this VM that is what a message costs: after the
    10 ms between frames the caches hold none of it, and a frame's pipeline work took 310 us
    against 50 us run back to back (docs/node.md, "What a message costs")."""

    def __init__(self, node: EstimatorNode, name: str, estimator: CarEstimator) -> None:
        self.node, self.name, self.estimator = node, name, estimator
        prefix = f"{name}/" if name else ""
        depth = node.input_queue_depth
        qos_in = QoSProfile(depth=depth, reliability=node.input_reliability)
        lag, jump = node.max_input_lag_s, estimator.config.time_jump_back_s
        self.pose_gate, self.imu_gate, self.wheel_gate = (LagGate(lag, jump) for _ in range(3))
        pose_cls = POSE_TYPES[node.pose_type]
        self.pose_sub = node.create_subscription(pose_cls, f"{prefix}camera/pose", self.on_pose,
                                                 qos_in, raw=True)
        cmd_cls = command_adapter.COMMAND_TYPES[node.command_type]
        self.to_command = (serialized.command if cmd_cls is JointState
                           else serialized.command_array)
        self.cmd_sub = node.create_subscription(
            cmd_cls, f"{prefix}command", self.on_command,
            QoSProfile(depth=5 * depth, reliability=node.input_reliability), raw=True)
        sensors = estimator.params.sensors
        if sensors.imu_enabled:
            self.imu_sub = node.create_subscription(
                Imu, f"{prefix}imu/data_raw", self.on_imu,
                QoSProfile(depth=2 * depth, reliability=node.input_reliability), raw=True)
        if sensors.wheel_enabled:
            self.wheel_sub = node.create_subscription(JointState, f"{prefix}wheel_speeds",
                                                      self.on_wheel, qos_in, raw=True)
        self.state_pub = node.create_publisher(Odometry, f"{prefix}state", 10)
        self.tyres_pub = node.create_publisher(JointState, f"{prefix}tyres", 10)
        self.horizon_steps = node.horizon_steps
        if self.horizon_steps:
            self.path_pub = node.create_publisher(Path, f"{prefix}horizon/path", 10)
            self.slip_pub = node.create_publisher(Float64MultiArray,
                                                  f"{prefix}horizon/slip_angles", 10)
        self.reset_srv = node.create_service(Trigger, f"{prefix}reset", self.on_reset)
        self.poses_in_period = 0
        self.commands_in_period = 0
        self.malformed = 0
        self.unstamped = 0  # pose, IMU and wheel messages stamped 0, stamped on arrival
        self._unstamped_topics: set[str] = set()
        self.poses_seen = 0
        self._frames_warned: set[str] = set()
        self.last_pose_wall: float | None = None
        self._pending: list[tuple] = []  # (pipeline method, args), in arrival order

    def _malformed(self, topic: str, exc: Exception) -> None:
        self.malformed += 1
        self.node.get_logger().warn(f"{self.label}: malformed {topic} message refused ({exc})",
                                    throttle_duration_sec=1.0)

    def _check_frame(self, data: bytes) -> None:
        """The state is published in frame_id: poses in another frame are estimated as they
        come (the node transforms nothing), and said once, so that a tf consumer is not left
        with a state in a frame nobody publishes."""
        frame = serialized.frame_id(data)
        if frame and frame != self.node.frame_id and frame not in self._frames_warned:
            self._frames_warned.add(frame)
            self.node.get_logger().warning(
                f"{self.label}: camera poses are in frame '{frame}', but state is published in "
                f"frame_id '{self.node.frame_id}': set frame_id to '{frame}'")

    def _unstamped(self, topic: str, advice: str = "") -> None:
        """A message stamped 0 (its publisher never set header.stamp), stamped on arrival:
        counted, and warned of once per topic."""
        self.unstamped += 1
        if topic not in self._unstamped_topics:
            self._unstamped_topics.add(topic)
            self.node.get_logger().warning(
                f"{self.label}: {topic} messages carry no stamp (0): stamped on arrival{advice}")

    def on_command(self, data: bytes) -> None:
        self.commands_in_period += 1
        try:
            t, duty, steering = self.to_command(data, self.node.now_sec())
        except serialized.CdrError as exc:
            self._malformed("command", exc)
            return
        self._queue(self._command, (t, duty, steering))

    def _command(self, t: float, duty: float, steering: float) -> None:
        if not self.estimator.on_command(t, duty, steering):
            self.node.get_logger().warn(f"{self.label}: command with NaN/Inf refused",
                                        throttle_duration_sec=1.0)

    def _queue(self, method, args: tuple) -> None:
        self._pending.append((method, args))
        if len(self._pending) >= PENDING_MAX:
            self.flush()

    def flush(self) -> None:
        """Hand the queued commands and samples to the pipeline, oldest first."""
        pending, self._pending = self._pending, []
        for method, args in pending:
            method(*args)

    def on_imu(self, data: bytes) -> None:
        now = self.node.now_sec()
        try:
            sample = serialized.imu(data)
        except serialized.CdrError as exc:
            self._malformed("imu/data_raw", exc)
            return
        if sample[0] == 0.0:
            sample = (now, *sample[1:])
            self._unstamped("imu/data_raw")
        if self.imu_gate.fresh(now, sample[0]):
            self._queue(self.estimator.on_imu, sample)

    def on_wheel(self, data: bytes) -> None:
        now = self.node.now_sec()
        try:
            t, omega = serialized.wheel(data, self.node.wheel_joint_names)
        except serialized.CdrError as exc:
            self._malformed("wheel_speeds", exc)
            return
        if t == 0.0:
            t = now
            self._unstamped("wheel_speeds")
        if self.wheel_gate.fresh(now, t):
            self._queue(self.estimator.on_wheel, (t, omega))

    def on_pose(self, data: bytes) -> None:
        self.poses_in_period += 1
        self.last_pose_wall = time.monotonic()
        try:
            stamp_in, z = serialized.pose_ns(data)
        except serialized.CdrError as exc:
            self._malformed("camera/pose", exc)
            return
        if self.poses_seen % FRAME_CHECK_EVERY == 0:
            self._check_frame(data)
        self.poses_seen += 1
        if stamp_in == 0:  # its publisher never set the stamp: on arrival, as commands are
            stamp_in = self.node.now_ns()
            self._unstamped("camera/pose", "; set camera_latency_s to the camera's latency, "
                            "or stamp them at capture")
        t = stamp_in * 1e-9
        now = self.node.now_sec()
        if self._pending:
            self.flush()
        if not self.pose_gate.fresh(now, t):
            self.estimator.on_shed_frame(t, z)
            return
        result = self.estimator.on_pose(t, z, now=now)
        if result.log:
            self._log(result.log_level, f"{self.label}: {result.log}")
        if result.estimate is None:
            return
        frame = self.node.frame_id
        child = self.node.child_frame_id
        stamp_ns = stamp_in if result.stamp == t else int(round(result.stamp * 1e9))
        self.state_pub.publish(serialized.odometry_cdr(result.estimate, stamp_ns, frame, child))
        self.tyres_pub.publish(serialized.tyres_cdr(result.estimate, stamp_ns, child))
        if self.horizon_steps:
            h = self.estimator.horizon(self.horizon_steps)
            if h is not None:
                self.path_pub.publish(serialized.horizon_path_cdr(h, frame))
                self.slip_pub.publish(serialized.horizon_slip_angles_cdr(h))
        if result.event is Event.INITIALISED:
            self.node.get_logger().info(f"{self.label}: initialised at t = {t:.3f} s")

    def _log(self, level: str, line: str) -> None:
        logger = self.node.get_logger()
        if level == "error":
            logger.error(line)
        elif level == "info":
            logger.info(line)
        else:
            logger.warning(line)

    def on_reset(self, request, response):
        self.estimator.request_reset()
        response.success = True
        response.message = f"{self.label}: re-initialises from the next frame"
        return response

    @property
    def label(self) -> str:
        return self.name or "car"

    def diagnostic(self, period: float):
        self.flush()
        est, c = self.estimator, self.estimator.counters
        wall_age = (float("inf") if self.last_pose_wall is None
                    else time.monotonic() - self.last_pose_wall)
        cfg = est.config
        shed = (self.pose_gate.stats.shed_in_period + self.imu_gate.stats.shed_in_period
                + self.wheel_gate.stats.shed_in_period)
        if not est.healthy:
            level, message = "ERROR", "filter diverged: reset"
        elif shed:
            level, message = "WARN", f"behind: shed {shed} stale input messages"
        elif wall_age > cfg.camera_timeout_s:
            level, message = "WARN", f"no camera frame for {wall_age:.1f} s"
        elif est.camera_behind_s > cfg.history_s:
            level, message = "WARN", (f"camera {est.camera_behind_s:.2f} s behind the IMU: "
                                      "its samples wait for the frames")
        elif est.command_stale:
            level, message = "WARN", "no fresh command: estimating with neutral input"
        else:
            level, message = "OK", "estimating"
        last = est.last_estimate
        values = {
            "pose_rate_hz": self.poses_in_period / period,
            "command_rate_hz": self.commands_in_period / period,
            "last_nis": est.last_nis,
            "innovation_x_m": float(last.innovation[0]) if last else float("nan"),
            "innovation_y_m": float(last.innovation[1]) if last else float("nan"),
            "innovation_yaw_rad": float(last.innovation[2]) if last else float("nan"),
            "command_stale": est.command_stale,
            "filter_healthy": est.healthy,
            "camera_age_s": wall_age,
            "camera_behind_s": est.camera_behind_s,  # newest waiting sample - newest frame
            "shed_frames": self.pose_gate.stats.shed,
            "shed_imu": self.imu_gate.stats.shed,
            "shed_wheel": self.wheel_gate.stats.shed,
            "malformed_messages": self.malformed,
            "unstamped_messages": self.unstamped,
            "input_lag_s": max(g.stats.worst_excess_s
                               for g in (self.pose_gate, self.imu_gate, self.wheel_gate)),
        }
        for g in (self.pose_gate, self.imu_gate, self.wheel_gate):
            g.stats.reset_period()
        if last is not None and last.imu_bias is not None:
            values.update(gyro_bias_z_rad_s=last.imu_bias[0], accel_bias_x_mps2=last.imu_bias[1],
                          accel_bias_y_mps2=last.imu_bias[2])
        if last is not None and est.params.filter.imm_enabled:
            values["model_probability"] = last.model_probability  # the dynamic mode's share
        if est.camera_noise is not None:  # how far R is raised above the file's, per axis
            sx, sy, syaw = est.camera_noise_scale
            values.update(camera_noise_scale_x=sx, camera_noise_scale_y=sy,
                          camera_noise_scale_yaw=syaw)
        self.poses_in_period = self.commands_in_period = 0
        return diagnostics.status(f"orca_estimator: {self.label}", self.label, level, message,
                                  c, values)


class EstimatorNode(OrcaNode):
    def __init__(self) -> None:
        super().__init__("estimator_node")
        self._now_ns = clock_ns(self)
        for key, (default, doc, rng, ro) in NODE_PARAMS.items():
            integer = isinstance(default, int) and not isinstance(default, bool)
            self.declare_parameter(key, default, _descriptor(doc, rng, ro, integer))
        self._specs = field_specs()
        for key, f in {**PIPELINE_FIELDS, **self._specs}.items():
            integer = isinstance(f.default, int) and not isinstance(f.default, bool)
            rng = (None if isinstance(f.default, (bool, str))
                   else (f.metadata["min"], f.metadata["max"]))
            self.declare_parameter(key, f.default, _descriptor(f.metadata["doc"], rng, False,
                                                               integer))
        warn_ignored_parameters(self)
        try:
            params = from_flat({k: self.get_parameter(k).value for k in self._specs})
        except ParameterError as exc:
            raise SystemExit(f"estimator_node: bad parameters: {exc}") from None
        self.frame_id = self.get_parameter("frame_id").value
        self.child_frame_id = self.get_parameter("child_frame_id").value
        self.pose_type = self.get_parameter("pose_type").value
        self.command_type = self.get_parameter("command_type").value
        if self.pose_type not in POSE_TYPES:
            raise SystemExit(f"estimator_node: pose_type must be one of {list(POSE_TYPES)}")
        if self.command_type not in command_adapter.COMMAND_TYPES:
            raise SystemExit("estimator_node: command_type must be one of "
                             f"{list(command_adapter.COMMAND_TYPES)}")
        rel = self.get_parameter("qos_reliability").value
        if rel not in ("best_effort", "reliable"):
            raise SystemExit("estimator_node: qos_reliability must be best_effort or reliable")
        self.input_reliability = (ReliabilityPolicy.BEST_EFFORT if rel == "best_effort"
                                  else ReliabilityPolicy.RELIABLE)
        cars = list(self.get_parameter("cars").value) or [""]
        if len(set(cars)) != len(cars):
            raise SystemExit(f"estimator_node: car names must be unique, got {cars}")
        self.horizon_steps = int(self.get_parameter("horizon_steps").value)
        self.max_input_lag_s = float(self.get_parameter("max_input_lag_s").value)
        self.input_queue_depth = int(self.get_parameter("input_queue_depth").value)
        self.wheel_joint_names = tuple(n for n in self.get_parameter("wheel_joint_names").value
                                       if n)
        try:
            config = self._pipeline_config()
        except ValueError as exc:
            raise SystemExit(f"estimator_node: bad parameters: {exc}") from None
        self.cars = [Car(self, name, CarEstimator(params, config)) for name in cars]
        self.create_service(Trigger, "~/reset", self.on_reset_all)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        period = self.get_parameter("diagnostics_period_s").value
        self._diag_period = period
        self.create_timer(period, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(
            f"estimating {len(cars)} car(s): {', '.join(c.label for c in self.cars)}")
        self.get_logger().info(self.cars[0].estimator.integration.line(params.filter.ts_s))

    def _pipeline_config(self, overrides: dict | None = None) -> PipelineConfig:
        vals = {k: self.get_parameter(k).value for k in PIPELINE_KEYS}
        vals.update(overrides or {})
        return dataclasses.replace(PipelineConfig(), **vals)

    def now_sec(self) -> float:
        return self._now_ns() * 1e-9

    def now_ns(self) -> int:
        return self._now_ns()

    def on_reset_all(self, request, response):
        for car in self.cars:
            car.estimator.request_reset()
        response.success = True
        response.message = f"{len(self.cars)} car(s) re-initialise from their next frame"
        return response

    def publish_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [car.diagnostic(self._diag_period) for car in self.cars]
        self.diag_pub.publish(msg)

    def on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        """Validate run-time changes as a whole; apply them only if every one is sound."""
        flat = {k: self.get_parameter(k).value for k in self._specs}
        pipeline: dict = {}
        for p in changes:
            if p.name in START_ONLY and p.value != self.get_parameter(p.name).value:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} is read at start: restart the node")
            if p.name in self._specs:
                flat[p.name] = p.value
            elif p.name in PIPELINE_KEYS:
                pipeline[p.name] = p.value
        try:
            params = from_flat(flat)
            config = self._pipeline_config(pipeline)
        except (ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for car in self.cars:
            car.flush()  # what came before the change is fused as it was
            car.estimator.update_params(params, config)
        for p in changes:
            if p.name in ("frame_id", "child_frame_id"):
                setattr(self, p.name, p.value)
        return SetParametersResult(successful=True)


def main(args: list[str] | None = None) -> int:
    def close(node: EstimatorNode) -> None:
        node.get_logger().info("shutting down")

    return run(EstimatorNode, args, close, "estimator_node")


if __name__ == "__main__":
    raise SystemExit(main())

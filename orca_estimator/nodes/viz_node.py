"""`viz_node`: the estimate drawn for a 3D view, beside the estimator.

    ros2 run orca_estimator viz_node [--ros-args -r __ns:=/car1 -p rate_hz:=10.0]

  subscribes  state, tyres         (the estimator's), command (for the steering angle),
              horizon/path         (the estimator's prediction)
  publishes   viz/markers  visualization_msgs/MarkerArray at rate_hz: the car's footprint, its
                           velocity vector, front and rear lateral tyre force arrows labelled
                           with the slip angles, the horizon (msg_adapters/markers.py)
              viz/track    visualization_msgs/MarkerArray, transient local: the ORCA track's
                           edges, once

A process of its own, so the estimator's per-frame cost does not grow with a view nobody may
be watching; it draws the newest estimate at its own rate. docs/foxglove_layout.json shows
these beside the MPC's plan and time plots of the slip angles and tyre forces.
"""

from __future__ import annotations

import math

from nav_msgs.msg import Odometry, Path
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from msg_adapters import TYRE_NAMES, cdr, markers, serialized
from orca_estimator.core.params import ParameterError, default_params_path, load_params
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import run
from orca_estimator.track import Track


class VizNode(OrcaNode):
    def __init__(self) -> None:
        super().__init__("viz_node")
        self.declare_parameter("frame_id", "track")
        self.declare_parameter("rate_hz", 10.0)
        self.declare_parameter("model_params_file", "")
        path = self.get_parameter("model_params_file").value or default_params_path()
        try:
            v = load_params(path).vehicle
        except (ParameterError, OSError) as exc:
            raise SystemExit(f"viz_node: bad parameters: {exc}") from None
        self.lf, self.lr = v.lf_m, v.lr_m
        self.frame = self.get_parameter("frame_id").value
        rate = float(self.get_parameter("rate_hz").value)
        if not (math.isfinite(rate) and 0.1 <= rate <= 100.0):
            raise SystemExit("viz_node: rate_hz must be in [0.1, 100]")
        self.state = None
        self.tyres: dict[str, float] = {}
        self.steering = 0.0
        self.horizon: list[tuple[float, float]] = []
        self.create_subscription(Odometry, "state", self.on_state, 10, raw=True)
        self.create_subscription(JointState, "tyres", self.on_tyres, 10, raw=True)
        self.create_subscription(JointState, "command", self.on_command, 10, raw=True)
        self.create_subscription(Path, "horizon/path", self.on_path, 5)
        self.pub = self.create_publisher(MarkerArray, "viz/markers", 5)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.track_pub = self.create_publisher(MarkerArray, "viz/track", latched)
        t = Track.orca()
        self.track_pub.publish(markers.track_markers(self.get_clock().now().to_msg(),
                                                     self.frame, [t.inner, t.outer]))
        self.create_timer(1.0 / rate, self.draw)

    def on_state(self, data: bytes) -> None:
        try:
            _, x = serialized.state(data)
        except cdr.CdrError:
            return
        if all(math.isfinite(v) for v in x):
            self.state = (cdr.stamp_ns(data), x)

    def on_tyres(self, data: bytes) -> None:
        try:
            self.tyres = dict(zip(TYRE_NAMES, serialized.tyres(data)[1]))
        except cdr.CdrError:
            pass

    def on_command(self, data: bytes) -> None:
        try:
            _, _, steering = serialized.command(data, 0.0)
        except cdr.CdrError:
            return
        if math.isfinite(steering):
            self.steering = steering

    def on_path(self, msg: Path) -> None:
        self.horizon = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]

    def draw(self) -> None:
        if self.state is None:
            return
        ns, x = self.state
        stamp = self.get_clock().now().to_msg()
        stamp.sec, stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.pub.publish(markers.car_markers(stamp, self.frame, x, self.tyres, self.steering,
                                             self.lf, self.lr, horizon=self.horizon))


def main(args: list[str] | None = None) -> int:
    return run(VizNode, args, None, "viz_node")


if __name__ == "__main__":
    raise SystemExit(main())

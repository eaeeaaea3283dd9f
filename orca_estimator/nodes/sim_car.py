"""`sim_car`: the simulated car for the rig. It runs the ORCA plant (plant.py) in real time
inside the firmware simulator, so its inputs come through the bridge's link
(controller -> bridge -> pty -> firmware -> plant), and it plays the camera system.

publishes  camera/pose   geometry_msgs/PoseStamped at `camera_rate_hz`, thesis noise, with
                         `camera_latency_s` and random drops (`camera_drop_prob`)
           truth/state   nav_msgs/Odometry, the true state at each frame (for scoring)
           truth/tyres   sensor_msgs/JointState, the true slip angles and forces
and serves the pty at `link` (IMU and wheel frames go back to the bridge from there).
"""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from msg_adapters import TYRE_NAMES
from msg_adapters.pose import quaternion_from_yaw
from msg_adapters.time import from_sec
from orca_estimator.nodes.runner import run
from orca_estimator.sim.firmware_sim import Firmware, PtyPort, parser
from orca_estimator.track import Track


class SimCar(Node):
    def __init__(self) -> None:
        super().__init__("sim_car")
        self.declare_parameter("link", "/tmp/orca/ttyORCA")
        self.declare_parameter("camera_rate_hz", 100.0)
        self.declare_parameter("camera_latency_s", 0.005)
        self.declare_parameter("camera_drop_prob", 0.01)
        self.declare_parameter("start_s", 0.0)  # arc length of the start on the track [m]
        self.declare_parameter("seed", 0)
        self.declare_parameter("firmware_args", "")  # extra firmware_sim options
        from pathlib import Path

        g = self.get_parameter
        link = Path(g("link").value)
        link.parent.mkdir(parents=True, exist_ok=True)
        args = parser().parse_args(["--link", str(link), *g("firmware_args").value.split()])
        x0, y0, h0 = Track.orca().point_at(g("start_s").value)
        self.port = PtyPort(link)
        self.fw = Firmware(args, self.port, None, x0=[x0, 0.0, y0, 0.0, h0, 0.0])
        self.fw.capture_period_s = 1.0 / g("camera_rate_hz").value
        self.stop: list[int] = []
        self.thread = threading.Thread(target=self.fw.run, args=(self.stop,), daemon=True)
        self.thread.start()
        self.rng = np.random.default_rng(g("seed").value)
        self.std = np.sqrt([2.05e-8, 5.3e-8, 4.1e-5])
        self.drop = g("camera_drop_prob").value
        self.latency = g("camera_latency_s").value
        self.pose_pub = self.create_publisher(PoseStamped, "camera/pose", 10)
        self.truth_pub = self.create_publisher(Odometry, "truth/state", 10)
        self.truth_tyres_pub = self.create_publisher(JointState, "truth/tyres", 10)
        self.pending: collections.deque = collections.deque()
        self.frames = self.dropped = 0
        self.create_timer(0.002, self.deliver)
        self.get_logger().info(f"sim car on {link}")

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def capture(self, t_x: float, x, u, offset: float) -> None:
        """A frame of the plant state at monotonic time t_x (stamped on the ROS clock)."""
        t = t_x + offset
        stamp = from_sec(t)
        truth = Odometry()
        truth.header.stamp, truth.header.frame_id = stamp, "track"
        truth.child_frame_id = "base_link"
        truth.pose.pose.position.x, truth.pose.pose.position.y = x[0], x[2]
        truth.pose.pose.orientation = quaternion_from_yaw(x[4])
        truth.twist.twist.linear.x, truth.twist.twist.linear.y = x[1], x[3]
        truth.twist.twist.angular.z = x[5]
        f = self.fw.plant.forces(x, u)
        ty = JointState()
        ty.header.stamp, ty.header.frame_id = stamp, "base_link"
        ty.name = list(TYRE_NAMES)
        ty.position = [f.slip_angle_front, f.slip_angle_rear, f.Ffy, f.Fry, f.Frx]
        self.truth_pub.publish(truth)
        self.truth_tyres_pub.publish(ty)
        if self.rng.random() < self.drop:
            self.dropped += 1
            return
        z = np.array([x[0], x[2], x[4]]) + self.rng.standard_normal(3) * self.std
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, "track"
        msg.pose.position.x, msg.pose.position.y = float(z[0]), float(z[1])
        msg.pose.orientation = quaternion_from_yaw(math.remainder(float(z[2]), 2 * math.pi))
        self.pending.append((t + self.latency, msg))

    def deliver(self) -> None:
        t = self.now()
        offset = t - time.monotonic()  # ROS time minus monotonic time
        while self.fw.captures:
            self.capture(*self.fw.captures.popleft(), offset)
        while self.pending and self.pending[0][0] <= t:
            self.pose_pub.publish(self.pending.popleft()[1])
            self.frames += 1

    def close(self) -> None:
        self.stop.append(1)
        self.thread.join(timeout=2.0)
        self.port.unplug()


def main(args: list[str] | None = None) -> int:
    def close(node: SimCar) -> None:
        node.close()
        print(f"sim_car: published {node.frames} camera frames ({node.dropped} dropped on "
              f"purpose); firmware received {node.fw.commands_received} commands", flush=True)

    return run(SimCar, args, close, "sim_car")


if __name__ == "__main__":
    raise SystemExit(main())

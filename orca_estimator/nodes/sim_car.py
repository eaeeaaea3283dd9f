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

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from msg_adapters import TYRE_NAMES, cdr, serialized
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import clock_ns, run
from orca_estimator.sim.firmware_sim import Firmware, PtyPort, parser
from orca_estimator.track import Track


class SimCar(OrcaNode):
    """The messages are built as CDR bytes and published from a thread of their own that
    sleeps until each frame is due: no timer wakes the executor, which only serves the
    node's parameters (the rig's CPU, docs/benchmarks.md)."""

    def __init__(self) -> None:
        super().__init__("sim_car")
        self.declare_parameter("link", "/tmp/orca/ttyORCA")
        self.declare_parameter("camera_rate_hz", 100.0)
        self.declare_parameter("camera_latency_s", 0.005)
        self.declare_parameter("camera_drop_prob", 0.01)
        self.declare_parameter("start_s", 0.0)  # arc length of the start on the track [m]
        self.declare_parameter("seed", 0)
        self.declare_parameter("firmware_args", "")  # extra firmware_sim options
        g = self.get_parameter
        link = Path(g("link").value)
        link.parent.mkdir(parents=True, exist_ok=True)
        args = parser().parse_args(["--link", str(link), *g("firmware_args").value.split()])
        x0, y0, h0 = Track.orca().point_at(g("start_s").value)
        self.port = PtyPort(link)
        self.fw = Firmware(args, self.port, None, x0=[x0, 0.0, y0, 0.0, h0, 0.0])
        self.fw.capture_period_s = 1.0 / g("camera_rate_hz").value
        self.rng = np.random.default_rng(g("seed").value)
        self.std = np.sqrt([2.05e-8, 5.3e-8, 4.1e-5])
        self.drop = g("camera_drop_prob").value
        self.latency = g("camera_latency_s").value
        self.pose_pub = self.create_publisher(PoseStamped, "camera/pose", 10)
        self.truth_pub = self.create_publisher(Odometry, "truth/state", 10)
        self.truth_tyres_pub = self.create_publisher(JointState, "truth/tyres", 10)
        self.frames = self.dropped = 0
        self.now_ns = clock_ns(self)
        self.stop: list[int] = []
        self.thread = threading.Thread(target=self.fw.run, args=(self.stop,), daemon=True)
        self.camera = threading.Thread(target=self.camera_loop, daemon=True)
        self.thread.start()
        self.camera.start()
        self.get_logger().info(f"sim car on {link}")

    def camera_loop(self) -> None:
        """Each frame the firmware captured: the truth at once, the pose camera_latency_s
        after its capture (stamped at the capture, on the ROS clock)."""
        while not self.stop:
            try:
                t_x, x, u = self.fw.captures.get(timeout=0.1)
            except queue.Empty:
                continue
            offset = self.now_ns() * 1e-9 - time.monotonic()
            pose = self.capture(t_x + offset, x, u)
            if pose is None:
                continue
            wait = t_x + self.latency - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            self.pose_pub.publish(pose)
            self.frames += 1

    def capture(self, t: float, x, u) -> bytes | None:
        """Publish the truth of a frame of the plant state at ROS time t; its camera pose as
        CDR bytes, or None where the frame is dropped on purpose."""
        stamp = serialized.ns_from_sec(t)
        f = self.fw.plant.forces(x, u)
        self.truth_pub.publish(serialized.true_state_cdr(x, stamp, "track", "base_link"))
        self.truth_tyres_pub.publish(cdr.encode_joint_state(
            stamp, "base_link", TYRE_NAMES,
            (f.slip_angle_front, f.slip_angle_rear, f.Ffy, f.Fry, f.Frx)))
        if self.rng.random() < self.drop:
            self.dropped += 1
            return None
        z = np.array([x[0], x[2], x[4]]) + self.rng.standard_normal(3) * self.std
        return serialized.pose_cdr(stamp, "track", float(z[0]), float(z[1]),
                                   math.remainder(float(z[2]), 2 * math.pi))

    def close(self) -> None:
        self.stop.append(1)
        self.thread.join(timeout=2.0)
        self.camera.join(timeout=1.0)
        self.port.unplug()


def main(args: list[str] | None = None) -> int:
    def close(node: SimCar) -> None:
        node.close()
        print(f"sim_car: published {node.frames} camera frames ({node.dropped} dropped on "
              f"purpose); firmware received {node.fw.commands_received} commands", flush=True)

    return run(SimCar, args, close, "sim_car")


if __name__ == "__main__":
    raise SystemExit(main())

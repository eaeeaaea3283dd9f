"""`controller`: a stand-in for the lab's MPC. It subscribes the estimator's `state` and `tyres`,
follows the ORCA track with a speed profile (orca_estimator.eval.closed_loop.controller_config: a
Stanley path follower, speed PI, yaw-rate feedback and a rear-slip throttle limiter) and
publishes `command` (sensor_msgs/JointState [throttle, steering]) on every state. It prints a
line per completed lap: "controller: lap N T s".
"""

from __future__ import annotations

import dataclasses

from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from msg_adapters.command import joint_state_command
from msg_adapters.outputs import state_from_odometry, tyres_from_msg
from msg_adapters.time import to_sec
from orca_estimator.control.track_driver import TrackDriver
from orca_estimator.eval.closed_loop import CONTROLLER, controller_config
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import run
from orca_estimator.track import Track


class Controller(OrcaNode):
    def __init__(self) -> None:
        super().__init__("controller")
        self.declare_parameter("a_lat_mps2", 5.0)
        self.declare_parameter("k_yaw_rate", CONTROLLER["k_yaw_rate"])
        self.declare_parameter("slip_limit_deg", CONTROLLER["slip_limit_deg"])
        self.track = Track.orca()
        cfg = dataclasses.replace(controller_config(self.get_parameter("a_lat_mps2").value),
                                  k_yaw_rate=self.get_parameter("k_yaw_rate").value,
                                  slip_limit_deg=self.get_parameter("slip_limit_deg").value)
        self.driver = TrackDriver(self.track, cfg)
        self.pub = self.create_publisher(JointState, "command", 10)
        self.create_subscription(Odometry, "state", self.on_state, 10)
        self.create_subscription(JointState, "tyres", self.on_tyres, 10)
        self.slip_rear: float | None = None
        self.states = 0
        self.laps = 0
        self.t_lap: float | None = None
        self.lap_times: list[float] = []

    def on_tyres(self, msg: JointState) -> None:
        self.slip_rear = tyres_from_msg(msg).get("slip_angle_rear")

    def on_state(self, msg: Odometry) -> None:
        self.states += 1
        t = to_sec(msg.header.stamp)
        duty, steer = self.driver.command(t, state_from_odometry(msg), self.slip_rear)
        self.pub.publish(joint_state_command(msg.header.stamp, duty, steer))
        if self.t_lap is None:
            self.t_lap = t
        laps = int(self.driver.s // self.track.length)
        if laps > self.laps:
            self.laps = laps
            self.lap_times.append(t - self.t_lap)
            self.t_lap = t
            print(f"controller: lap {laps} {self.lap_times[-1]:.3f} s", flush=True)


def main(args: list[str] | None = None) -> int:
    def close(node: Controller) -> None:
        print(f"controller: received {node.states} states, sent {node.states} commands, "
              f"{node.laps} laps", flush=True)

    return run(Controller, args, close, "controller")


if __name__ == "__main__":
    raise SystemExit(main())

"""The estimator's `state` (nav_msgs/Odometry) and `tyres` (sensor_msgs/JointState) messages ->
numbers, for their subscribers (the controller, tests). The node publishes them serialized
(serialized.odometry_cdr, tyres_cdr)."""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState


def tyres_from_msg(msg: JointState) -> dict[str, float]:
    """Slip angles, forces and slip ratios by name, from a `tyres` message."""
    return dict(zip(msg.name, msg.position))


def state_from_odometry(msg: Odometry) -> np.ndarray:
    """[Px, vx, Py, vy, psi, psi_dot] from a `state` message (psi wrapped)."""
    from msg_adapters.pose import yaw_from_quaternion

    p, tw = msg.pose.pose, msg.twist.twist
    return np.array([p.position.x, tw.linear.x, p.position.y, tw.linear.y,
                     yaw_from_quaternion(p.orientation), tw.angular.z])

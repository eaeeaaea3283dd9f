"""Estimator outputs -> nav_msgs/Odometry (`state`) and sensor_msgs/JointState (`tyres`)."""

from __future__ import annotations

import math

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from msg_adapters import ESTIMATE_TYRE_NAMES
from msg_adapters.geometry import ros_covariances
from orca_estimator.core.estimate import Estimate


def odometry(est: Estimate, stamp, frame_id: str, child_frame_id: str,
             msg: Odometry | None = None) -> Odometry:
    """Pose in the track frame; twist (vx, vy, yaw rate) in the car frame (child_frame_id),
    as REP-105 odometry does. Covariances from the filter. Pass `msg` to refill a message
    instead of building one (the node does, per car: it halves the cost per frame)."""
    x = est.x.tolist()
    msg = msg or Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    pose = msg.pose.pose
    pose.position.x = x[0]
    pose.position.y = x[2]
    half = 0.5 * est.yaw
    pose.orientation.z = math.sin(half)
    pose.orientation.w = math.cos(half)
    msg.pose.covariance, msg.twist.covariance = ros_covariances(est.P)
    twist = msg.twist.twist
    twist.linear.x = x[1]
    twist.linear.y = x[3]
    twist.angular.z = x[5]
    return msg


def tyres_message() -> JointState:
    msg = JointState()
    msg.name = list(ESTIMATE_TYRE_NAMES)
    return msg


def tyres(est: Estimate, stamp, frame_id: str, msg: JointState | None = None) -> JointState:
    t = est.tyres
    msg = msg or tyres_message()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.position = [float(t.slip_angle_front), float(t.slip_angle_rear), float(t.Ffy),
                    float(t.Fry), float(t.Frx), float(est.slip_ratio_rear),
                    float(est.slip_ratio_rear_wheel)]
    return msg


def tyres_from_msg(msg: JointState) -> dict[str, float]:
    """The inverse, for subscribers (the controller, tests)."""
    return dict(zip(msg.name, msg.position))


def state_from_odometry(msg: Odometry) -> np.ndarray:
    """[Px, vx, Py, vy, psi, psi_dot] from a `state` message (psi wrapped)."""
    from msg_adapters.pose import yaw_from_quaternion

    p, tw = msg.pose.pose, msg.twist.twist
    return np.array([p.position.x, tw.linear.x, p.position.y, tw.linear.y,
                     yaw_from_quaternion(p.orientation), tw.angular.z])

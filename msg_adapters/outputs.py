"""Estimator outputs -> nav_msgs/Odometry (`state`) and sensor_msgs/JointState (`tyres`)."""

from __future__ import annotations

import math

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from orca_estimator.estimate import Estimate

from . import TYRE_NAMES

UNKNOWN_VARIANCE = 1e6  # z, roll and pitch: not estimated (planar car)

# Flat positions in ROS's row-major 6x6 (x, y, z, rot x, rot y, rot z) covariance, and the
# filter-state entries that fill them: pose from (Px, Py, psi), twist from (vx, vy, psi_dot).
_ROS6 = np.array([6 * i + j for i in (0, 1, 5) for j in (0, 1, 5)])
_POSE_P = np.array([6 * i + j for i in (0, 2, 4) for j in (0, 2, 4)])
_TWIST_P = np.array([6 * i + j for i in (1, 3, 5) for j in (1, 3, 5)])
_COV_BASE = np.zeros(36)
_COV_BASE[[14, 21, 28]] = UNKNOWN_VARIANCE


def _cov6(P: np.ndarray, idx: np.ndarray) -> np.ndarray:
    c = _COV_BASE.copy()
    c[_ROS6] = P.ravel()[idx]
    return c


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
    msg.pose.covariance = _cov6(est.P, _POSE_P)
    twist = msg.twist.twist
    twist.linear.x = x[1]
    twist.linear.y = x[3]
    twist.angular.z = x[5]
    msg.twist.covariance = _cov6(est.P, _TWIST_P)
    return msg


def tyres_message() -> JointState:
    msg = JointState()
    msg.name = list(TYRE_NAMES)
    return msg


def tyres(est: Estimate, stamp, frame_id: str, msg: JointState | None = None) -> JointState:
    t = est.tyres
    msg = msg or tyres_message()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.position = [float(t.slip_angle_front), float(t.slip_angle_rear), float(t.Ffy),
                    float(t.Fry), float(t.Frx)]
    return msg


def tyres_from_msg(msg: JointState) -> dict[str, float]:
    """The inverse, for subscribers (the controller, tests)."""
    return dict(zip(msg.name, msg.position))


def state_from_odometry(msg: Odometry) -> np.ndarray:
    """[Px, vx, Py, vy, psi, psi_dot] from a `state` message (psi wrapped)."""
    from .pose import yaw_from_quaternion

    p, tw = msg.pose.pose, msg.twist.twist
    return np.array([p.position.x, tw.linear.x, p.position.y, tw.linear.y,
                     yaw_from_quaternion(p.orientation), tw.angular.z])

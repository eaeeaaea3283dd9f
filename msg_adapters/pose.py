"""Camera poses: geometry_msgs/PoseStamped or PoseWithCovarianceStamped -> (t, [x, y, yaw])."""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped, Quaternion

from .time import to_sec

POSE_TYPES = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped}


def yaw_from_quaternion(q: Quaternion) -> float:
    """Rotation about z (REP-103) of a quaternion of any norm; NaN for a zero or non-finite
    one. atan2(2(wz + xy), w^2 + x^2 - y^2 - z^2) is unit-quaternion yaw scaled by the norm."""
    n = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    if not (math.isfinite(n) and n > 1e-12):
        return math.nan
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), n - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion_from_yaw(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def _from_pose(p: Pose) -> np.ndarray:
    return np.array([p.position.x, p.position.y, yaw_from_quaternion(p.orientation)])


def pose_measurement(msg: PoseStamped | PoseWithCovarianceStamped) -> tuple[float, np.ndarray]:
    """(stamp [s], z = [x, y, yaw]); z holds NaN where the message is not usable (NaN or
    Inf values, a zero quaternion), which the estimator rejects and counts."""
    pose = msg.pose.pose if isinstance(msg, PoseWithCovarianceStamped) else msg.pose
    return to_sec(msg.header.stamp), _from_pose(pose)

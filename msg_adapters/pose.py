"""Camera poses: geometry_msgs/PoseStamped or PoseWithCovarianceStamped -> (t, [x, y, yaw])."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped, Quaternion

from msg_adapters.geometry import xyzw_from_yaw, yaw_from_xyzw
from msg_adapters.time import to_sec

POSE_TYPES = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped}


def yaw_from_quaternion(q: Quaternion) -> float:
    """Rotation about z of a quaternion of any norm; NaN for a zero or non-finite one."""
    return yaw_from_xyzw(q.x, q.y, q.z, q.w)


def quaternion_from_yaw(yaw: float) -> Quaternion:
    x, y, z, w = xyzw_from_yaw(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


def _from_pose(p: Pose) -> np.ndarray:
    return np.array([p.position.x, p.position.y, yaw_from_quaternion(p.orientation)])


def pose_measurement(msg: PoseStamped | PoseWithCovarianceStamped) -> tuple[float, np.ndarray]:
    """(stamp [s], z = [x, y, yaw]); z holds NaN where the message is not usable (NaN or
    Inf values, a zero quaternion), which the estimator rejects and counts."""
    pose = msg.pose.pose if isinstance(msg, PoseWithCovarianceStamped) else msg.pose
    return to_sec(msg.header.stamp), _from_pose(pose)

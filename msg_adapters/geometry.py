"""Planar pose and covariance conventions shared by the ROS messages and the CDR fast path.
No ROS import: the offline tools use it too."""

from __future__ import annotations

import math

import numpy as np

UNKNOWN_VARIANCE = 1e6  # z, roll and pitch: not estimated (planar car)

# Flat positions in ROS's row-major 6x6 (x, y, z, rot x, rot y, rot z) covariance, and the
# filter-state entries that fill them: pose from (Px, Py, psi), twist from (vx, vy, psi_dot).
_ROS6 = np.array([6 * i + j for i in (0, 1, 5) for j in (0, 1, 5)])
_POSE_P = np.array([6 * i + j for i in (0, 2, 4) for j in (0, 2, 4)])
_TWIST_P = np.array([6 * i + j for i in (1, 3, 5) for j in (1, 3, 5)])
_COV_BASE = np.zeros(36)
_COV_BASE[[14, 21, 28]] = UNKNOWN_VARIANCE


def yaw_from_xyzw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Rotation about z (REP-103) of a quaternion of any norm; NaN for a zero or non-finite
    one. atan2(2(wz + xy), w^2 + x^2 - y^2 - z^2) is unit-quaternion yaw scaled by the norm."""
    n = qx * qx + qy * qy + qz * qz + qw * qw
    if not (math.isfinite(n) and n > 1e-12):
        return math.nan
    return math.atan2(2.0 * (qw * qz + qx * qy), n - 2.0 * (qy * qy + qz * qz))


def xyzw_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


# nav_msgs/Odometry's 85 doubles after its header: pose (7), its covariance (36), twist (6),
# its covariance (36); the covariances' diagonal z, roll, pitch entries are unknown
_ODOM_BASE = np.zeros(85)
_ODOM_BASE[7:43] = _COV_BASE
_ODOM_BASE[49:85] = _COV_BASE
_ODOM_POSE_COV, _ODOM_TWIST_COV = _ROS6 + 7, _ROS6 + 49


def odometry_values(x: np.ndarray, yaw: float, P: np.ndarray) -> np.ndarray:
    """The 85 doubles of the `state` Odometry for the state x ([Px, vx, Py, vy, psi, psi_dot]),
    its wrapped yaw and covariance P: what ros_covariances and the pose and twist give."""
    v = _ODOM_BASE.copy()
    v[0], v[1] = x[0], x[2]
    v[5], v[6] = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    flat = P.ravel()
    v[_ODOM_POSE_COV] = flat[_POSE_P]
    v[43], v[44], v[48] = x[1], x[3], x[5]
    v[_ODOM_TWIST_COV] = flat[_TWIST_P]
    return v


def odometry_values_rows(x: np.ndarray, yaw: list[float], P: np.ndarray) -> np.ndarray:
    """odometry_values for n states at once: x [n, 6], their wrapped yaws, P [n, 36] (each
    row-major); the same numbers, [n, 85]."""
    v = np.tile(_ODOM_BASE, (len(x), 1))
    v[:, 0], v[:, 1] = x[:, 0], x[:, 2]
    v[:, 5] = [math.sin(0.5 * a) for a in yaw]  # math's, as odometry_values: numpy's may
    v[:, 6] = [math.cos(0.5 * a) for a in yaw]  # differ in the last bit
    v[:, _ODOM_POSE_COV] = P[:, _POSE_P]
    v[:, 43], v[:, 44], v[:, 48] = x[:, 1], x[:, 3], x[:, 5]
    v[:, _ODOM_TWIST_COV] = P[:, _TWIST_P]
    return v


def ros_covariances(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filter's 6x6 P over [Px, vx, Py, vy, psi, psi_dot] as ROS's pose and twist
    covariances (36 values each, row-major x, y, z, rot x, rot y, rot z)."""
    flat = P.ravel()
    pose, twist = _COV_BASE.copy(), _COV_BASE.copy()
    pose[_ROS6] = flat[_POSE_P]
    twist[_ROS6] = flat[_TWIST_P]
    return pose, twist

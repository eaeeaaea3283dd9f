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


def ros_covariances(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filter's 6x6 P over [Px, vx, Py, vy, psi, psi_dot] as ROS's pose and twist
    covariances (36 values each, row-major x, y, z, rot x, rot y, rot z)."""
    flat = P.ravel()
    pose, twist = _COV_BASE.copy(), _COV_BASE.copy()
    pose[_ROS6] = flat[_POSE_P]
    twist[_ROS6] = flat[_TWIST_P]
    return pose, twist

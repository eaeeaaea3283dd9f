"""Serialized (CDR) messages of a bag -> the core's inputs, and the estimator's outputs ->
CDR, without rclpy: what the offline replay and identification read and write. Each decoder
gives exactly what the live adapters give the node for the same message (tested)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from msg_adapters import ESTIMATE_TYRE_NAMES, TYRE_NAMES, cdr
from msg_adapters.geometry import ros_covariances, xyzw_from_yaw, yaw_from_xyzw
from msg_adapters.joints import command_values, wheel_speed
from orca_estimator.core.estimate import Estimate

CdrError = cdr.CdrError

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
COMMAND_TYPES = ("sensor_msgs/msg/JointState",)


def pose(data: bytes) -> tuple[float, np.ndarray]:
    """(stamp [s], z = [x, y, yaw]) of a PoseStamped or PoseWithCovarianceStamped (the pose
    comes first in both); NaN where unusable, as pose.pose_measurement."""
    stamp, p = cdr.decode_pose_stamped(data)
    return stamp * 1e-9, np.array((p[0], p[1], yaw_from_xyzw(p[3], p[4], p[5], p[6])))


def command(data: bytes, receive_time_s: float) -> tuple[float, float, float]:
    """(t, D, delta) of a command JointState; a zero stamp takes the receive time, as the node's
    command_from_joint_state takes its clock."""
    stamp, names, position = cdr.decode_joint_state(data)
    return ((stamp * 1e-9 if stamp else receive_time_s), *command_values(names, position))


def imu(data: bytes) -> tuple[float, float, float, float]:
    """(t [s], gyro z [rad/s], specific force x, y [m/s^2]) of a sensor_msgs/Imu."""
    stamp, gyro, accel = cdr.decode_imu(data)
    return stamp * 1e-9, gyro[2], accel[0], accel[1]


def wheel(data: bytes, wanted: Sequence[str] = ()) -> tuple[float, float]:
    """(t [s], rear wheel speed [rad/s]) of a wheel_speeds JointState (joints.wheel_speed)."""
    stamp, names, velocity = cdr.decode_joint_state_velocity(data)
    return stamp * 1e-9, wheel_speed(names, velocity, wanted)


def state(data: bytes) -> tuple[float, np.ndarray]:
    """(stamp [s], [Px, vx, Py, vy, psi, psi_dot]) of a state (nav_msgs/Odometry)."""
    stamp, p, tw = cdr.decode_odometry(data)
    yaw = yaw_from_xyzw(p[3], p[4], p[5], p[6])
    return stamp * 1e-9, np.array((p[0], tw[0], p[1], tw[1], yaw, tw[5]))


def tyres(data: bytes) -> tuple[float, tuple[float, ...]]:
    """(stamp [s], values in TYRE_NAMES order, NaN where missing) of a tyres JointState."""
    stamp, names, position = cdr.decode_joint_state(data)
    vals = dict(zip(names, position))
    return stamp * 1e-9, tuple(vals.get(k, math.nan) for k in TYRE_NAMES)


def odometry_cdr(est: Estimate, stamp_ns: int, frame_id: str, child_frame_id: str) -> bytes:
    """The node's `state` message for an estimate, serialized: the pose in the track frame, the
    twist (vx, vy, yaw rate) in the car frame (child_frame_id) as REP-105 odometry has it, and
    the filter's covariances."""
    x = est.x.tolist()
    pose_cov, twist_cov = ros_covariances(est.P)
    return cdr.encode_odometry(stamp_ns, frame_id, child_frame_id,
                               (x[0], x[2], 0.0, *xyzw_from_yaw(est.yaw)), pose_cov,
                               (x[1], x[3], 0.0, 0.0, 0.0, x[5]), twist_cov)


def tyres_cdr(est: Estimate, stamp_ns: int, frame_id: str) -> bytes:
    """The node's `tyres` message for an estimate, serialized (ESTIMATE_TYRE_NAMES)."""
    t = est.tyres
    return cdr.encode_joint_state(stamp_ns, frame_id, ESTIMATE_TYRE_NAMES,
                                  (t.slip_angle_front, t.slip_angle_rear, t.Ffy, t.Fry, t.Frx,
                                   est.slip_ratio_rear, est.slip_ratio_rear_wheel))

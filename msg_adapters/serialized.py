"""Serialized (CDR) messages of a bag -> the core's inputs, and the estimator's outputs ->
CDR, without rclpy: what the offline replay and identification read and write. Each decoder
gives exactly what the live adapters give the node for the same message (tested)."""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence

import numpy as np

from msg_adapters import ESTIMATE_TYRE_NAMES, SLIP_FIELDS, TYRE_NAMES, cdr
from msg_adapters.geometry import (
    odometry_values,
    odometry_values_rows,
    xyzw_from_yaw,
    yaw_from_xyzw,
)
from msg_adapters.joints import command_values, wheel_speed
from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate
from orca_estimator.filters.horizon import Horizon

CdrError = cdr.CdrError

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
COMMAND_TYPES = ("sensor_msgs/msg/JointState",)


def pose(data: bytes, receive_time_s: float | None = None) -> tuple[float, np.ndarray]:
    """(stamp [s], z = [x, y, yaw]) of a PoseStamped or PoseWithCovarianceStamped (the pose
    comes first in both); NaN where unusable, as pose.pose_measurement. A zero stamp (its
    publisher never set one) takes receive_time_s where given, as estimator_node stamps it."""
    stamp, z = pose_ns(data)
    if stamp == 0 and receive_time_s is not None:
        return receive_time_s, z
    return stamp * 1e-9, z


def pose_ns(data: bytes) -> tuple[int, np.ndarray]:
    """pose() with the stamp in integer ns, so a reply can carry the frame's exact stamp."""
    stamp, p = cdr.decode_pose_stamped(data)
    return stamp, np.array((p[0], p[1], yaw_from_xyzw(p[3], p[4], p[5], p[6])))


def frame_id(data: bytes) -> str:
    """The header's frame_id of a stamped message."""
    return cdr.frame_id(data)


def command(data: bytes, receive_time_s: float) -> tuple[float, float, float]:
    """(t, D, delta) of a command JointState; a zero stamp takes the receive time, as the node's
    command_from_joint_state takes its clock."""
    stamp, names, position = cdr.decode_joint_state(data)
    return ((stamp * 1e-9 if stamp else receive_time_s), *command_values(names, position))


def command_array(data: bytes, receive_time_s: float) -> tuple[float, float, float]:
    """(receive time, D, delta) of a Float64MultiArray command [D, delta] (it has no stamp);
    NaN when it holds fewer than two values, as command.command_from_array."""
    values = cdr.decode_float64_multi_array(data)
    if len(values) < 2:
        return receive_time_s, math.nan, math.nan
    return receive_time_s, values[0], values[1]


def imu(data: bytes, receive_time_s: float | None = None) -> tuple[float, float, float, float]:
    """(t [s], gyro z [rad/s], specific force x, y [m/s^2]) of a sensor_msgs/Imu; a zero stamp
    takes receive_time_s where given, as pose() does."""
    stamp, gyro, accel = cdr.decode_imu(data)
    t = receive_time_s if stamp == 0 and receive_time_s is not None else stamp * 1e-9
    return t, gyro[2], accel[0], accel[1]


def wheel(data: bytes, wanted: Sequence[str] = (), receive_time_s: float | None = None,
          ) -> tuple[float, float]:
    """(t [s], rear wheel speed [rad/s]) of a wheel_speeds JointState (joints.wheel_speed); a
    zero stamp takes receive_time_s where given, as pose() does."""
    stamp, names, velocity = cdr.decode_joint_state_velocity(data)
    t = receive_time_s if stamp == 0 and receive_time_s is not None else stamp * 1e-9
    return t, wheel_speed(names, velocity, wanted)


def state(data: bytes) -> tuple[float, np.ndarray]:
    """(stamp [s], [Px, vx, Py, vy, psi, psi_dot]) of a state (nav_msgs/Odometry)."""
    stamp, p, tw = cdr.decode_odometry(data)
    yaw = yaw_from_xyzw(p[3], p[4], p[5], p[6])
    return stamp * 1e-9, np.array((p[0], tw[0], p[1], tw[1], yaw, tw[5]))


def tyres(data: bytes, wanted: Sequence[str] = TYRE_NAMES) -> tuple[float, tuple[float, ...]]:
    """(stamp [s], values in the order of wanted (TYRE_NAMES), NaN where missing) of a tyres
    JointState."""
    stamp, names, position = cdr.decode_joint_state(data)
    vals = dict(zip(names, position))
    return stamp * 1e-9, tuple(vals.get(k, math.nan) for k in wanted)


def odometry_cdr(est: Estimate, stamp_ns: int, frame_id: str, child_frame_id: str) -> bytes:
    """The node's `state` message for an estimate, serialized: the pose in the track frame, the
    twist (vx, vy, yaw rate) in the car frame (child_frame_id) as REP-105 odometry has it, and
    the filter's covariances. Only the stamp and the numbers change from frame to frame, so the
    bytes between them come from a cache (test_cdr.py checks them against cdr.encode_odometry)."""
    return odometry_cdr_of(est.x, est.P, stamp_ns, frame_id, child_frame_id)


def odometry_cdr_of(x: np.ndarray, P: np.ndarray, stamp_ns: int, frame_id: str,
                    child_frame_id: str) -> bytes:
    """odometry_cdr for a state x ([Px, vx, Py, vy, psi, psi_dot]) and its 6x6 covariance P."""
    return (cdr.stamp_bytes(stamp_ns) + _odometry_frames(frame_id, child_frame_id)
            + odometry_values(x, wrap(float(x[4])), P).tobytes())


def odometry_cdr_rows(x: np.ndarray, P: np.ndarray, stamps_ns: Sequence[int], frame_id: str,
                      child_frame_id: str) -> list[bytes]:
    """odometry_cdr_of for n states x [n, 6] with covariances P [n, 36] (row-major): the same
    bytes, the numbers of all n laid out at once."""
    values = odometry_values_rows(x, [wrap(a) for a in x[:, 4].tolist()], P).tobytes()
    frames, size = _odometry_frames(frame_id, child_frame_id), 85 * 8
    return [cdr.stamp_bytes(ns) + frames + values[i * size:(i + 1) * size]
            for i, ns in enumerate(stamps_ns)]


def tyres_cdr_rows(values: np.ndarray, stamps_ns: Sequence[int], frame_id: str) -> list[bytes]:
    """tyres_cdr_of for n rows of values [n, len(ESTIMATE_TYRE_NAMES)], in that order."""
    head, tail = _tyres_layout(frame_id)
    raw, size = np.ascontiguousarray(values, "<f8").tobytes(), 8 * len(ESTIMATE_TYRE_NAMES)
    return [cdr.stamp_bytes(ns) + head + raw[i * size:(i + 1) * size] + tail
            for i, ns in enumerate(stamps_ns)]


def tyres_cdr(est: Estimate, stamp_ns: int, frame_id: str) -> bytes:
    """The node's `tyres` message for an estimate, serialized (ESTIMATE_TYRE_NAMES)."""
    return tyres_cdr_of(estimate_tyre_values(est), stamp_ns, frame_id)


def tyres_cdr_of(values: Sequence[float], stamp_ns: int, frame_id: str) -> bytes:
    """tyres_cdr for the values in ESTIMATE_TYRE_NAMES order."""
    head, tail = _tyres_layout(frame_id)
    return cdr.stamp_bytes(stamp_ns) + head + _TYRES.pack(*values) + tail


def estimate_tyre_values(est: Estimate) -> tuple[float, ...]:
    """An estimate's values in ESTIMATE_TYRE_NAMES order (what tyres_cdr writes)."""
    t = est.tyres
    return (t.slip_angle_front, t.slip_angle_rear, t.Ffy, t.Fry, t.Frx, est.slip_ratio_rear,
            est.slip_ratio_rear_wheel, t.Ffx)


_TYRES = struct.Struct(f"<{len(ESTIMATE_TYRE_NAMES)}d")


def pose_cdr(stamp_ns: int, frame_id: str, x: float, y: float, yaw: float) -> bytes:
    """A camera pose (geometry_msgs/PoseStamped, z = 0, yaw about z), serialized."""
    return cdr.encode_pose_stamped(stamp_ns, frame_id, (x, y, 0.0, *xyzw_from_yaw(yaw)))


def true_state_cdr(x: Sequence[float], stamp_ns: int, frame_id: str,
                   child_frame_id: str) -> bytes:
    """A simulator's true state [Px, vx, Py, vy, psi, psi_dot] as nav_msgs/Odometry (as the
    node's `state`, with no covariances), serialized."""
    return cdr.encode_odometry(stamp_ns, frame_id, child_frame_id,
                               (x[0], x[2], 0.0, *xyzw_from_yaw(x[4])), _ZEROS36,
                               (x[1], x[3], 0.0, 0.0, 0.0, x[5]), _ZEROS36)


_ZEROS36 = (0.0,) * 36


@functools.lru_cache(maxsize=64)
def _odometry_frames(frame_id: str, child_frame_id: str) -> bytes:
    """The bytes of an Odometry between its stamp and its 85 doubles."""
    full = cdr.encode_odometry(0, frame_id, child_frame_id, (0.0,) * 7, (0.0,) * 36, (0.0,) * 6,
                               (0.0,) * 36)
    return full[12:len(full) - 85 * 8]


@functools.lru_cache(maxsize=64)
def _tyres_layout(frame_id: str) -> tuple[bytes, bytes]:
    """The bytes of a tyres JointState before and after its positions."""
    n = len(ESTIMATE_TYRE_NAMES)
    full = cdr.encode_joint_state(0, frame_id, ESTIMATE_TYRE_NAMES, (0.0,) * n)
    return full[12:len(full) - 8 - 8 * n], full[len(full) - 8:]


def ns_from_sec(t: float) -> int:
    """Seconds -> ns exactly as msg_adapters.time.from_sec splits them."""
    sec = int(t // 1)
    return sec * 1_000_000_000 + int(round((t - sec) * 1e9))


def horizon_path_cdr(h: Horizon, frame_id: str) -> bytes:
    """horizon/path (nav_msgs/Path) serialized, as msg_adapters.horizon.path builds it."""
    stamps = [ns_from_sec(t) for t in h.t.tolist()]
    poses = [(x[0], x[2], 0.0, *xyzw_from_yaw(x[4])) for x in h.x.tolist()]
    return cdr.encode_path(stamps[0], frame_id, stamps, poses)


def horizon_slip_angles_cdr(h: Horizon) -> bytes:
    """horizon/slip_angles (std_msgs/Float64MultiArray) serialized, as
    msg_adapters.horizon.slip_angles builds it."""
    n = len(h.t)
    data = [v for row in zip(h.t.tolist(), h.slip_angle_front.tolist(),
                             h.slip_angle_rear.tolist()) for v in row]
    return cdr.encode_float64_multi_array((("step", n, 3 * n), (SLIP_FIELDS, 3, 3)), data)

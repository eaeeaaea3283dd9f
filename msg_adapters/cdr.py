"""CDR (XCDR1, little endian) bytes of the few message types the offline replay touches, read
and written directly with struct: no ROS import, and about 10x faster than building Python
message objects. The layouts are those rosbag2 stores; test_cdr.py checks every function
against rclpy.serialization (field for field: padding bytes are unspecified in CDR).
Anything malformed raises CdrError.

Alignment in CDR is relative to the byte after the 4-byte encapsulation header.
"""

from __future__ import annotations

import struct

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


class CdrError(ValueError):
    """Bytes that are not a valid message of the expected type."""


def _align(pos: int, n: int) -> int:
    return pos + (-(pos - 4)) % n


def _string(b: bytes, pos: int) -> tuple[str, int]:
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(b, pos)
    pos += 4
    if n == 0 or pos + n > len(b):
        raise CdrError("string out of bounds")
    return b[pos:pos + n - 1].decode("utf-8", "replace"), pos + n


def _skip_string(b: bytes, pos: int) -> int:
    """_string's checks and end, without decoding it (a frame_id nobody reads)."""
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(b, pos)
    pos += 4
    if n == 0 or pos + n > len(b):
        raise CdrError("string out of bounds")
    return pos + n


def _stamp_skip_frame(b: bytes) -> tuple[int, int]:
    """(stamp ns, the position after frame_id) of a message that starts with a Header."""
    if len(b) < 16 or b[:2] != b"\x00\x01":
        raise CdrError("not little-endian CDR")
    sec, nsec = _STAMP.unpack_from(b, 4)
    return sec * 1_000_000_000 + nsec, _skip_string(b, 12)


def frame_id(b: bytes) -> str:
    """The header frame_id of any message that starts with std_msgs/Header."""
    if len(b) < 16 or b[:2] != b"\x00\x01":
        raise CdrError("not little-endian CDR")
    return _string(b, 12)[0]


def stamp_bytes(stamp_ns: int) -> bytes:
    """The encapsulation header and a Header's stamp: the first 12 bytes of any message that
    starts with std_msgs/Header."""
    return ENCAPSULATION + _STAMP.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def stamp_ns(b: bytes) -> int:
    """The header stamp of any message that starts with std_msgs/Header, in ns."""
    if len(b) < 12:
        raise CdrError("too short for a header")
    sec, nsec = _STAMP.unpack_from(b, 4)
    return sec * 1_000_000_000 + nsec


def decode_pose_stamped(b: bytes) -> tuple[int, tuple[float, ...]]:
    """geometry_msgs/PoseStamped (or the start of PoseWithCovarianceStamped) ->
    (stamp ns, (px, py, pz, qx, qy, qz, qw))."""
    try:
        stamp, pos = _stamp_skip_frame(b)
        return stamp, _POSE.unpack_from(b, _align(pos, 8))
    except struct.error as exc:
        raise CdrError(str(exc)) from None


_POSE = struct.Struct("<7d")


def decode_odometry(b: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    """nav_msgs/Odometry -> (stamp ns, pose (px, py, pz, qx, qy, qz, qw),
    twist (vx, vy, vz, wx, wy, wz))."""
    try:
        stamp, pos = _stamp_skip_frame(b)
        pos = _align(_skip_string(b, pos), 8)
        v = struct.unpack_from("<85d", b, pos)
        return stamp, v[:7], v[43:49]
    except struct.error as exc:
        raise CdrError(str(exc)) from None


def _f64_seq(b: bytes, pos: int) -> tuple[tuple[float, ...], int]:
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(b, pos)
    pos += 4
    if n == 0:
        return (), pos
    pos = _align(pos, 8)
    if pos + 8 * n > len(b):
        raise CdrError("sequence out of bounds")
    return struct.unpack_from(f"<{n}d", b, pos), pos + 8 * n


# The frame_id and names of the last few JointState layouts decoded, as bytes (from offset
# 12), and the names: the streams of commands and wheel speeds repeat theirs, so their strings
# are decoded once per stream.
_known_names: list[tuple[bytes, tuple[str, ...]]] = []
KNOWN_NAMES_MAX = 4


def _joint_state(b: bytes, velocity: bool) -> tuple[int, list[str], tuple[float, ...]]:
    try:
        stamp, pos = _stamp_skip_frame(b)
        for known, names_known in _known_names:
            end = 12 + len(known)
            if b[12:end] == known:
                pos, names = end, list(names_known)
                break
        else:
            pos = _align(pos, 4)
            (n,) = _U32.unpack_from(b, pos)
            pos += 4
            if n > 1024:
                raise CdrError("implausible name count")
            names = []
            for _ in range(n):
                name, pos = _string(b, pos)
                names.append(name)
            _known_names.insert(0, (b[12:pos], tuple(names)))
            del _known_names[KNOWN_NAMES_MAX:]
        values, pos = _f64_seq(b, pos)
        if velocity:
            values, pos = _f64_seq(b, pos)
        return stamp, names, values
    except struct.error as exc:
        raise CdrError(str(exc)) from None


def decode_joint_state(b: bytes) -> tuple[int, list[str], tuple[float, ...]]:
    """sensor_msgs/JointState -> (stamp ns, names, positions)."""
    return _joint_state(b, velocity=False)


def decode_joint_state_velocity(b: bytes) -> tuple[int, list[str], tuple[float, ...]]:
    """sensor_msgs/JointState -> (stamp ns, names, velocities) (wheel_speeds)."""
    return _joint_state(b, velocity=True)


def decode_imu(b: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    """sensor_msgs/Imu -> (stamp ns, angular velocity (x, y, z), linear acceleration (x, y, z))."""
    try:
        stamp, pos = _stamp_skip_frame(b)
        v = _IMU.unpack_from(b, _align(pos, 8))  # orientation 4, cov 9, gyro 3, cov 9, accel 3
        return stamp, v[13:16], v[25:28]
    except struct.error as exc:
        raise CdrError(str(exc)) from None


_IMU = struct.Struct("<28d")


def decode_float64_multi_array(b: bytes) -> tuple[float, ...]:
    """std_msgs/Float64MultiArray -> data (the layout is skipped)."""
    if len(b) < 8 or b[:2] != b"\x00\x01":
        raise CdrError("not little-endian CDR")
    try:
        (n,) = _U32.unpack_from(b, 4)
        if n > 1024:
            raise CdrError("implausible dimension count")
        pos = 8
        for _ in range(n):  # MultiArrayDimension: label, size, stride
            _, pos = _string(b, pos)
            pos = _align(pos, 4) + 8
        pos = _align(pos, 4) + 4  # data_offset
        return _f64_seq(b, pos)[0]
    except struct.error as exc:
        raise CdrError(str(exc)) from None


class _Buf:
    __slots__ = ("parts", "pos")

    def __init__(self) -> None:
        self.parts = [ENCAPSULATION]
        self.pos = 4

    def pad(self, n: int) -> None:
        k = (-(self.pos - 4)) % n
        if k:
            self.parts.append(b"\x00" * k)
            self.pos += k

    def raw(self, data: bytes) -> None:
        self.parts.append(data)
        self.pos += len(data)

    def string(self, s: str) -> None:
        data = s.encode() + b"\x00"
        self.pad(4)
        self.raw(_U32.pack(len(data)) + data)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.raw(_STAMP.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000))
        self.string(frame_id)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def encode_odometry(stamp: int, frame_id: str, child_frame_id: str, pose7, pose_cov36,
                    twist6, twist_cov36) -> bytes:
    """nav_msgs/Odometry from its numbers (stamp in ns)."""
    buf = _Buf()
    buf.header(stamp, frame_id)
    buf.string(child_frame_id)
    buf.pad(8)
    buf.raw(struct.pack("<85d", *pose7, *pose_cov36, *twist6, *twist_cov36))
    return buf.bytes()


def encode_joint_state(stamp: int, frame_id: str, names, position, velocity=(),
                       effort=()) -> bytes:
    """sensor_msgs/JointState (stamp in ns)."""
    buf = _Buf()
    buf.header(stamp, frame_id)
    buf.pad(4)
    buf.raw(_U32.pack(len(names)))
    for name in names:
        buf.string(name)
    for seq in (position, velocity, effort):
        buf.pad(4)
        buf.raw(_U32.pack(len(seq)))
        if seq:
            buf.pad(8)
            buf.raw(struct.pack(f"<{len(seq)}d", *seq))
    return buf.bytes()


def encode_imu(stamp: int, frame_id: str, gyro3, accel3, gyro_var: float = 0.0,
               accel_var: float = 0.0) -> bytes:
    """sensor_msgs/Imu without orientation (REP-145: orientation_covariance[0] = -1)."""
    buf = _Buf()
    buf.header(stamp, frame_id)
    buf.pad(8)
    g, a = gyro_var, accel_var
    values = ((0.0, 0.0, 0.0, 1.0), (-1.0,) + (0.0,) * 8, tuple(gyro3),
              (g, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, g), tuple(accel3),
              (a, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, a))
    buf.raw(struct.pack("<37d", *(v for part in values for v in part)))
    return buf.bytes()


def encode_pose_stamped(stamp: int, frame_id: str, pose7) -> bytes:
    buf = _Buf()
    buf.header(stamp, frame_id)
    buf.pad(8)
    buf.raw(struct.pack("<7d", *pose7))
    return buf.bytes()


def encode_float64_multi_array(dims, data) -> bytes:
    """std_msgs/Float64MultiArray; dims: (label, size, stride) per dimension, data_offset 0."""
    buf = _Buf()
    buf.raw(_U32.pack(len(dims)))
    for label, size, stride in dims:
        buf.string(label)
        buf.pad(4)
        buf.raw(struct.pack("<II", size, stride))
    buf.pad(4)
    buf.raw(_U32.pack(0))
    buf.raw(_U32.pack(len(data)))
    if len(data):
        buf.pad(8)
        buf.raw(struct.pack(f"<{len(data)}d", *data))
    return buf.bytes()


def encode_path(stamp: int, frame_id: str, stamps, poses7) -> bytes:
    """nav_msgs/Path: one PoseStamped (in frame_id) per entry of stamps (ns) and poses7."""
    buf = _Buf()
    buf.header(stamp, frame_id)
    buf.pad(4)
    buf.raw(_U32.pack(len(stamps)))
    for t, p in zip(stamps, poses7):
        buf.header(t, frame_id)
        buf.pad(8)
        buf.raw(struct.pack("<7d", *p))
    return buf.bytes()

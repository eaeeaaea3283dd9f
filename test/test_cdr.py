"""msg_adapters.cdr against rclpy's own serialization, field for field (rclpy leaves
alignment padding bytes unspecified, so bytes are compared through a decode)."""

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from msg_adapters import cdr


@pytest.mark.parametrize("frame", ["", "t", "track", "frame_of_odd_len"])
def test_pose_stamped_round_trip(rng, frame):
    for _ in range(20):
        m = PoseStamped()
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(
            rng.integers(0, 10**9))
        m.header.frame_id = frame
        v = rng.normal(size=7)
        p, q = m.pose.position, m.pose.orientation
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = (float(a) for a in v)
        raw = serialize_message(m)
        stamp, pose = cdr.decode_pose_stamped(raw)
        assert stamp == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        np.testing.assert_array_equal(pose, v)
        assert cdr.frame_id(raw) == frame
        assert deserialize_message(cdr.encode_pose_stamped(stamp, frame, v), PoseStamped) == m
        w = PoseWithCovarianceStamped()
        w.header, w.pose.pose = m.header, m.pose
        assert cdr.decode_pose_stamped(serialize_message(w)) == (stamp, tuple(v))


@pytest.mark.parametrize("names", [[], ["throttle", "steering"], ["a", "bb", "ccc", "dddd", "e"]])
def test_joint_state_round_trip(rng, names):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 345
    m.header.frame_id = "base_link"
    m.name = names
    m.position = [float(x) for x in rng.normal(size=len(names))]
    m.velocity = [float(x) for x in rng.normal(size=len(names) // 2)]
    raw = serialize_message(m)
    stamp, got_names, pos = cdr.decode_joint_state(raw)
    assert (stamp, got_names, list(pos)) == (12 * 10**9 + 345, names, list(m.position))
    ours = cdr.encode_joint_state(stamp, "base_link", names, m.position, m.velocity)
    assert deserialize_message(ours, JointState) == m


def test_odometry_encoding_matches(rng):
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = 5, 10
    m.header.frame_id, m.child_frame_id = "track", "base_link"
    v = rng.normal(size=85)
    pp, q = m.pose.pose.position, m.pose.pose.orientation
    pp.x, pp.y, pp.z, q.x, q.y, q.z, q.w = (float(a) for a in v[:7])
    m.pose.covariance = v[7:43]
    t = m.twist.twist
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = (
        float(a) for a in v[43:49])
    m.twist.covariance = v[49:]
    raw = cdr.encode_odometry(5 * 10**9 + 10, "track", "base_link", v[:7], v[7:43], v[43:49],
                              v[49:])
    assert deserialize_message(raw, Odometry) == m
    assert len(raw) == len(serialize_message(m))


@pytest.mark.parametrize("bad", [b"", b"\x00\x01\x00\x00", b"\x01\x00\x00\x00" + b"\x00" * 60,
                                 b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\xff\xff\xff\x00"])
def test_malformed_bytes_raise_cdr_error(bad):
    with pytest.raises(cdr.CdrError):
        cdr.decode_pose_stamped(bad)
    with pytest.raises(cdr.CdrError):
        cdr.decode_joint_state(bad)


@pytest.mark.parametrize("frame", ["", "imu_link", "odd"])
def test_imu_and_wheel_velocity_decode(rng, frame):
    from sensor_msgs.msg import Imu

    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = 7, 123456789
    m.header.frame_id = frame
    m.orientation_covariance[0] = -1.0
    g, a = rng.normal(size=3), rng.normal(size=3)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in g)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
        float(v) for v in a)
    m.linear_acceleration_covariance = [float(v) for v in rng.normal(size=9)]
    stamp, gyro, accel = cdr.decode_imu(serialize_message(m))
    ours = deserialize_message(cdr.encode_imu(stamp, frame, g, a), Imu)
    assert ours.header == m.header and ours.orientation_covariance[0] == -1.0
    assert (ours.angular_velocity, ours.linear_acceleration) == (m.angular_velocity,
                                                                 m.linear_acceleration)
    assert stamp == 7 * 10**9 + 123456789
    np.testing.assert_array_equal(gyro, g)
    np.testing.assert_array_equal(accel, a)
    w = JointState()
    w.header.frame_id = frame
    w.name = ["rear_left_wheel_joint", "rear_right_wheel_joint"]
    w.velocity = [101.5, 99.25]
    assert cdr.decode_joint_state_velocity(serialize_message(w)) == (0, w.name, (101.5, 99.25))
    with pytest.raises(cdr.CdrError):
        cdr.decode_imu(serialize_message(m)[:60])


@pytest.mark.parametrize("dims", [[], [("step", 11, 33), ("t_s,slip", 3, 3)], [("odd", 1, 1)]])
def test_float64_multi_array_round_trip(rng, dims):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=a, size=b, stride=c) for a, b, c in dims]
    m.data = [float(v) for v in rng.normal(size=7)]
    assert cdr.decode_float64_multi_array(serialize_message(m)) == tuple(m.data)
    ours = cdr.encode_float64_multi_array(dims, m.data)
    assert deserialize_message(ours, Float64MultiArray) == m
    with pytest.raises(cdr.CdrError):  # truncated inside the data
        cdr.decode_float64_multi_array(serialize_message(m)[:-4])
    m.data = []
    assert cdr.decode_float64_multi_array(serialize_message(m)) == ()


@pytest.mark.parametrize("frame", ["", "track", "odd"])
def test_path_encoding_matches(rng, frame):
    from nav_msgs.msg import Path

    m = Path()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 4
    stamps, poses = [], []
    for k in range(4):
        p = PoseStamped()
        p.header.frame_id = frame
        p.header.stamp.sec, p.header.stamp.nanosec = 3 + k, 4 + k
        v = rng.normal(size=7)
        pos, q = p.pose.position, p.pose.orientation
        pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w = (float(a) for a in v)
        stamps.append((3 + k) * 10**9 + 4 + k)
        poses.append(v)
        m.poses.append(p)
    raw = cdr.encode_path(3 * 10**9 + 4, frame, stamps, poses)
    assert deserialize_message(raw, Path) == m
    assert len(raw) == len(serialize_message(m))


@pytest.mark.parametrize("frames", [("track", "base_link"), ("", "c"), ("odd", "")])
def test_the_nodes_cached_output_layouts_are_the_encoders_bytes(rng, frames):
    from msg_adapters import ESTIMATE_TYRE_NAMES, serialized
    from msg_adapters.geometry import ros_covariances, xyzw_from_yaw
    from orca_estimator.core.estimate import Estimate, UpdateStatus
    from orca_estimator.core.model import TyreForces

    a = rng.normal(size=(6, 6))
    est = Estimate(x=rng.normal(size=6), P=a @ a.T, tyres=TyreForces(*rng.normal(size=6)),
                   status=UpdateStatus.ACCEPTED, nis=1.0, innovation=np.zeros(3),
                   slip_ratio_rear=0.1, slip_ratio_rear_wheel=0.2)
    stamp = 1_700_000_000 * 10**9 + 123_456_789
    x = est.x.tolist()
    pose_cov, twist_cov = ros_covariances(est.P)
    assert serialized.odometry_cdr(est, stamp, *frames) == cdr.encode_odometry(
        stamp, *frames, (x[0], x[2], 0.0, *xyzw_from_yaw(est.yaw)), pose_cov,
        (x[1], x[3], 0.0, 0.0, 0.0, x[5]), twist_cov)
    t = est.tyres
    assert serialized.tyres_cdr(est, stamp, frames[1]) == cdr.encode_joint_state(
        stamp, frames[1], ESTIMATE_TYRE_NAMES, (t.slip_angle_front, t.slip_angle_rear, t.Ffy,
                                                t.Fry, t.Frx, 0.1, 0.2, t.Ffx))


def test_the_rig_nodes_cdr_is_the_message_they_built_before(rng):
    """sim_car and bridge_node publish CDR bytes; each decodes to the Python message those
    nodes used to fill (the stamp split as from_sec splits it)."""
    from sensor_msgs.msg import Imu

    from msg_adapters import serialized
    from msg_adapters.pose import quaternion_from_yaw
    from msg_adapters.time import from_sec

    for t in (1_765_000_000.123456789, 0.9999999996, 12.5):
        stamp = serialized.ns_from_sec(t)
        x = [float(v) for v in rng.normal(size=6)]
        truth = Odometry()
        truth.header.stamp, truth.header.frame_id = from_sec(t), "track"
        truth.child_frame_id = "base_link"
        truth.pose.pose.position.x, truth.pose.pose.position.y = x[0], x[2]
        truth.pose.pose.orientation = quaternion_from_yaw(x[4])
        truth.twist.twist.linear.x, truth.twist.twist.linear.y = x[1], x[3]
        truth.twist.twist.angular.z = x[5]
        got = deserialize_message(serialized.true_state_cdr(x, stamp, "track", "base_link"),
                                  Odometry)
        assert got == truth
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = from_sec(t), "track"
        pose.pose.position.x, pose.pose.position.y = x[0], x[2]
        pose.pose.orientation = quaternion_from_yaw(x[4])
        assert deserialize_message(serialized.pose_cdr(stamp, "track", x[0], x[2], x[4]),
                                   PoseStamped) == pose
        imu = Imu()
        imu.header.stamp, imu.header.frame_id = from_sec(t), "imu_link"
        imu.orientation_covariance[0] = -1.0
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = x[:3]
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = x[3:]
        imu.angular_velocity_covariance = [2.5e-5, 0.0, 0.0, 0.0, 2.5e-5, 0.0, 0.0, 0.0, 2.5e-5]
        imu.linear_acceleration_covariance = [1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3]
        assert deserialize_message(cdr.encode_imu(stamp, "imu_link", x[:3], x[3:], 2.5e-5, 1e-3),
                                   Imu) == imu
        wheel = JointState()
        wheel.header.stamp = from_sec(t)
        wheel.name = ["rear_left_wheel_joint", "rear_right_wheel_joint"]
        wheel.velocity = x[:2]
        assert deserialize_message(cdr.encode_joint_state(stamp, "", wheel.name, (), x[:2]),
                                   JointState) == wheel


def test_every_decoder_takes_damaged_bytes_as_cdr_error_or_a_message():
    """Each decoder the node and the replay use, on valid messages cut short at random lengths
    or with bytes overwritten: it decodes, or raises CdrError (counted as corrupt), never any
    other exception."""
    from msg_adapters import serialized

    rng = np.random.default_rng(0)
    joint = cdr.encode_joint_state(10**9, "", ["throttle", "steering"], [0.1, 0.2])
    good = {"pose": serialized.pose_cdr(10**9, "track", 1.0, 2.0, 0.3), "joint": joint,
            "odom": cdr.encode_odometry(10**9, "track", "base_link", (0.0,) * 7, (0.0,) * 36,
                                        (0.0,) * 6, (0.0,) * 36)}
    decoders = [("pose", serialized.pose), ("pose", serialized.pose_ns),
                ("joint", lambda b: serialized.command(b, 0.0)),
                ("joint", lambda b: serialized.command_array(b, 0.0)),
                ("joint", serialized.imu), ("joint", serialized.wheel),
                ("odom", serialized.state), ("joint", serialized.tyres)]
    outcomes = {"decoded": 0, "CdrError": 0}
    for name, decode in decoders:
        src = good[name]
        for trial in range(500):
            b = bytearray(src)
            if trial % 3 == 0:
                b = b[:int(rng.integers(0, len(b)))]
            else:
                for _ in range(int(rng.integers(1, 6))):
                    b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            try:
                decode(bytes(b))
                outcomes["decoded"] += 1
            except cdr.CdrError:
                outcomes["CdrError"] += 1
    assert outcomes["decoded"] > 0 and outcomes["CdrError"] > 0


def test_joint_states_decode_right_whichever_names_came_before():
    # the decoder keeps the last names it decoded: each message must still give its own
    cmd = cdr.encode_joint_state(1, "", ("throttle", "steering"), (0.1, 0.2))
    wheels = cdr.encode_joint_state(2, "", ("rear_left_wheel_joint", "rear_right_wheel_joint"),
                                    (1.0, 2.0))
    framed = cdr.encode_joint_state(3, "base", ("throttle", "steering"), (0.3, 0.4))
    short = cdr.encode_joint_state(4, "", ("throttle",), (0.5,))
    other = cdr.encode_joint_state(5, "", ("a", "b", "c"), (0.6, 0.7, 0.8))
    expected = {cmd: (1, ["throttle", "steering"], (0.1, 0.2)),
                wheels: (2, ["rear_left_wheel_joint", "rear_right_wheel_joint"], (1.0, 2.0)),
                framed: (3, ["throttle", "steering"], (0.3, 0.4)),
                short: (4, ["throttle"], (0.5,)),
                other: (5, ["a", "b", "c"], (0.6, 0.7, 0.8))}
    # more layouts than it keeps, in turn and mixed
    for raw in (cmd, cmd, wheels, cmd, framed, framed, short, cmd, short, other, wheels, cmd,
                other, framed, short, wheels):
        assert cdr.decode_joint_state(raw) == expected[raw]
    cdr.decode_joint_state(cmd)
    with pytest.raises(cdr.CdrError):  # the same names, its positions cut short
        cdr.decode_joint_state(cmd[:len(cmd) - 16])
    names = cdr.decode_joint_state(cmd)[1]
    names.append("changed by the caller")
    assert cdr.decode_joint_state(cmd)[1] == ["throttle", "steering"]


def test_outputs_encoded_together_are_the_bytes_of_each_alone(rng):
    # the replay encodes a batch of estimates at once: the same bytes as one at a time
    from msg_adapters import ESTIMATE_TYRE_NAMES, serialized

    n = 40
    x = rng.normal(size=(n, 6))
    x[:, 4] *= 20.0  # continuous yaw, several turns either way
    P = rng.normal(size=(n, 36))
    tyres = rng.normal(size=(n, len(ESTIMATE_TYRE_NAMES)))
    stamps = [int(v) for v in rng.integers(0, 2 * 10**18, size=n)]
    states = serialized.odometry_cdr_rows(x, P, stamps, "track", "base_link")
    tyre_msgs = serialized.tyres_cdr_rows(tyres, stamps, "base_link")
    for i in range(n):
        assert states[i] == serialized.odometry_cdr_of(x[i], P[i].reshape(6, 6), stamps[i],
                                                       "track", "base_link")
        assert tyre_msgs[i] == serialized.tyres_cdr_of(tyres[i].tolist(), stamps[i],
                                                       "base_link")

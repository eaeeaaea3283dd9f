"""One bag gives one answer everywhere: the serialized decoders the replay and identification
use (msg_adapters.serialized) give exactly what the live adapters give the node, for the same
message serialized by rclpy."""

import math

import numpy as np
import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from msg_adapters import serialized  # noqa: E402
from msg_adapters.command import command_from_joint_state  # noqa: E402
from msg_adapters.joints import REAR_WHEEL_JOINTS  # noqa: E402
from msg_adapters.pose import pose_measurement, quaternion_from_yaw  # noqa: E402
from msg_adapters.sensors import imu_measurement, wheel_measurement  # noqa: E402

ser = rclpy_serialization.serialize_message
STAMP = Time(sec=1_700_000_123, nanosec=456_789_000)


def _pose(cls, x: float, y: float, yaw: float, q=None):
    msg = cls()
    msg.header.stamp = STAMP
    pose = msg.pose.pose if cls is PoseWithCovarianceStamped else msg.pose
    pose.position.x, pose.position.y = x, y
    pose.orientation = q if q is not None else quaternion_from_yaw(yaw)
    return msg


@pytest.mark.parametrize("cls", [PoseStamped, PoseWithCovarianceStamped])
@pytest.mark.parametrize("x,y,yaw", [(1.25, -0.5, 0.3), (0.0, 0.0, -3.0), (math.nan, 1.0, 1.0)])
def test_poses_agree(cls, x, y, yaw):
    msg = _pose(cls, x, y, yaw)
    t_live, z_live = pose_measurement(msg)
    t_bag, z_bag = serialized.pose(ser(msg))
    assert t_bag == t_live
    np.testing.assert_array_equal(z_bag, z_live)


def test_a_zero_quaternion_is_nan_in_both():
    from geometry_msgs.msg import Quaternion

    msg = _pose(PoseStamped, 1.0, 2.0, 0.0, Quaternion(x=0.0, y=0.0, z=0.0, w=0.0))
    assert math.isnan(pose_measurement(msg)[1][2]) and math.isnan(serialized.pose(ser(msg))[1][2])


@pytest.mark.parametrize("names,stamped", [(["throttle", "steering"], True),
                                           (["steering", "throttle"], False),
                                           (["throttle"], True)])
def test_commands_agree_including_the_zero_stamp_fallback(names, stamped):
    msg = JointState()
    if stamped:
        msg.header.stamp = STAMP
    msg.name = names
    msg.position = [0.4, -0.2][: len(names)]
    now = 1_700_000_200.5
    live = command_from_joint_state(msg, now)
    bag = serialized.command(ser(msg), now)
    np.testing.assert_array_equal(np.array(bag), np.array(live))  # NaN where a name is missing


def test_imu_agrees():
    msg = Imu()
    msg.header.stamp = STAMP
    msg.angular_velocity.z = 1.5
    acc = msg.linear_acceleration
    acc.x, acc.y, acc.z = 2.0, -3.0, 9.81  # floats: rclpy serializes an int field badly
    assert serialized.imu(ser(msg)) == imu_measurement(msg)


@pytest.mark.parametrize("names", [list(REAR_WHEEL_JOINTS),
                                   ["front_left_wheel_joint", "front_right_wheel_joint",
                                    *REAR_WHEEL_JOINTS], []])
def test_wheel_speeds_agree_for_a_four_wheel_joint_state(names):
    msg = JointState()
    msg.header.stamp = STAMP
    msg.name = names
    msg.velocity = [10.0, 20.0, 30.0, 40.0][: max(len(names), 2)]
    live = wheel_measurement(msg, REAR_WHEEL_JOINTS)
    assert serialized.wheel(ser(msg), REAR_WHEEL_JOINTS) == live
    if len(names) == 4:
        assert live[1] == 35.0  # the rear joints only, as the node's wheel_joint_names say


@pytest.mark.parametrize("data", [[0.3, -0.1], [0.5], []])
def test_array_commands_agree(data):
    from std_msgs.msg import Float64MultiArray

    from msg_adapters.command import command_from_array

    msg = Float64MultiArray(data=data)
    live, ours = command_from_array(msg, 12.5), serialized.command_array(ser(msg), 12.5)
    assert ours == live or (len(data) < 2 and ours[0] == 12.5 and all(map(math.isnan, ours[1:])))


def test_the_serialized_horizon_is_the_horizon_messages():
    from nav_msgs.msg import Path
    from std_msgs.msg import Float64MultiArray

    from msg_adapters import horizon
    from orca_estimator.filters.horizon import Horizon

    rng = np.random.default_rng(3)
    n = 11
    h = Horizon(t=1_700_000_000.123 + 0.01 * np.arange(n), x=rng.normal(size=(n, 6)),
                slip_angle_front=rng.normal(size=n), slip_angle_rear=rng.normal(size=n),
                u=(0.2, 0.1))
    deser = rclpy_serialization.deserialize_message
    assert deser(serialized.horizon_path_cdr(h, "track"), Path) == horizon.path(h, "track")
    assert (deser(serialized.horizon_slip_angles_cdr(h), Float64MultiArray)
            == horizon.slip_angles(h))

"""sensor_msgs/Imu (imu/data_raw) and sensor_msgs/JointState (wheel_speeds) -> the pipeline's
floats. REP-145: the IMU's axes are taken as base_link's (the car's sensor PCB sits at the
CoG, x forward, z up); the accelerometer reads specific force without gravity's z."""

from __future__ import annotations

from sensor_msgs.msg import Imu, JointState

from msg_adapters.joints import wheel_speed
from msg_adapters.time import to_sec


def imu_measurement(msg: Imu) -> tuple[float, float, float, float]:
    """(t [s], gyro z [rad/s], specific force x, y [m/s^2])."""
    return (to_sec(msg.header.stamp), float(msg.angular_velocity.z),
            float(msg.linear_acceleration.x), float(msg.linear_acceleration.y))


def wheel_measurement(msg: JointState, names: tuple[str, ...] = ()) -> tuple[float, float]:
    """(t [s], rear wheel speed [rad/s]): joints.wheel_speed of the named joints."""
    return to_sec(msg.header.stamp), wheel_speed(msg.name, msg.velocity, names)

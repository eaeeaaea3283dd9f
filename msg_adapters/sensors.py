"""sensor_msgs/Imu (imu/data_raw) and sensor_msgs/JointState (wheel_speeds) -> the pipeline's
floats. REP-145: the IMU's axes are taken as base_link's (the car's sensor PCB sits at the
CoG, x forward, z up); the accelerometer reads specific force without gravity's z."""

from __future__ import annotations

import math

from sensor_msgs.msg import Imu, JointState

from msg_adapters.time import to_sec


def imu_measurement(msg: Imu) -> tuple[float, float, float, float]:
    """(t [s], gyro z [rad/s], specific force x, y [m/s^2])."""
    return (to_sec(msg.header.stamp), float(msg.angular_velocity.z),
            float(msg.linear_acceleration.x), float(msg.linear_acceleration.y))


def wheel_measurement(msg: JointState, names: tuple[str, ...] = ()) -> tuple[float, float]:
    """(t [s], rear wheel speed [rad/s]): the mean of the named joints' velocities (all joints
    when `names` is empty); NaN when none is there or finite, which the pipeline rejects."""
    vals = [v for n, v in zip(msg.name, msg.velocity) if not names or n in names]
    if not msg.name and msg.velocity:  # unnamed: take every velocity
        vals = list(msg.velocity)
    vals = [float(v) for v in vals if math.isfinite(v)]
    return to_sec(msg.header.stamp), (sum(vals) / len(vals) if vals else math.nan)

"""JointState fields -> the core's numbers, shared by the live messages (command.py, sensors.py)
and the serialized ones (serialized.py), so a bag gives what the node would get. No ROS import."""

from __future__ import annotations

import math
from collections.abc import Sequence

THROTTLE, STEERING = "throttle", "steering"
# The wheel_speeds joints averaged into the rear wheel speed (the node's wheel_joint_names).
REAR_WHEEL_JOINTS = ("rear_left_wheel_joint", "rear_right_wheel_joint")


def command_values(names: Sequence[str], positions: Sequence[float]) -> tuple[float, float]:
    """(D, delta) from a command JointState's names and positions; NaN where a name is missing,
    which the estimator refuses and counts."""
    values = dict(zip(names, positions))
    return float(values.get(THROTTLE, math.nan)), float(values.get(STEERING, math.nan))


def wheel_speed(names: Sequence[str], velocities: Sequence[float],
                wanted: Sequence[str] = ()) -> float:
    """The rear wheel speed [rad/s]: the mean of the finite velocities of the `wanted` joints
    (every joint when `wanted` is empty, or when the message names none); NaN when there is
    none, which the pipeline rejects."""
    if not names or not wanted:
        vals = list(velocities)
    else:
        vals = [v for n, v in zip(names, velocities) if n in wanted]
    vals = [float(v) for v in vals if math.isfinite(v)]
    return sum(vals) / len(vals) if vals else math.nan

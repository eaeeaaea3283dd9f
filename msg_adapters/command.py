"""Commands: sensor_msgs/JointState (["throttle", "steering"]) or std_msgs/Float64MultiArray
([D, delta], as ros2_control's forward controllers use) -> (t, D, delta)."""

from __future__ import annotations

import math

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_adapters.joints import STEERING, THROTTLE, command_values
from msg_adapters.time import is_zero, to_sec

COMMAND_TYPES = {"JointState": JointState, "Float64MultiArray": Float64MultiArray}


def command_from_joint_state(msg: JointState, now: float) -> tuple[float, float, float]:
    """(t, D, delta). The stamp, or `now` when the stamp is zero. Missing names give NaN,
    which the estimator refuses and counts."""
    t = now if is_zero(msg.header.stamp) else to_sec(msg.header.stamp)
    return (t, *command_values(msg.name, msg.position))


def command_from_array(msg: Float64MultiArray, now: float) -> tuple[float, float, float]:
    """(now, D, delta) from data[0], data[1]: the message has no stamp."""
    if len(msg.data) < 2:
        return now, math.nan, math.nan
    return now, float(msg.data[0]), float(msg.data[1])


def joint_state_command(t_msg, duty: float, steering: float) -> JointState:
    """A command message as the node expects it (for controllers, tests and the bridge)."""
    msg = JointState()
    msg.header.stamp = t_msg
    msg.name = [THROTTLE, STEERING]
    msg.position = [float(duty), float(steering)]
    return msg

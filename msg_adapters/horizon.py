"""The prediction horizon -> nav_msgs/Path (`horizon/path`) and std_msgs/Float64MultiArray
(`horizon/slip_angles`).

horizon/slip_angles layout (row-major, documented in the README):
  dim[0] label "step",  size N+1 (k = 0 is the estimate itself), stride 3 (N+1)
  dim[1] label "t_s,slip_angle_front_rad,slip_angle_rear_rad", size 3, stride 3
  row k: [t_k (the stamp clock, s), alpha_f (rad), alpha_r (rad)], t_k = path pose k's stamp.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from orca_estimator.horizon import Horizon

from .geometry import xyzw_from_yaw
from .time import from_sec

SLIP_FIELDS = "t_s,slip_angle_front_rad,slip_angle_rear_rad"


def path(h: Horizon, frame_id: str, msg: Path | None = None) -> Path:
    msg = msg or Path()
    msg.header.stamp = from_sec(float(h.t[0]))
    msg.header.frame_id = frame_id
    poses = []
    for t, x in zip(h.t.tolist(), h.x.tolist()):
        p = PoseStamped()
        p.header.stamp = from_sec(t)
        p.header.frame_id = frame_id
        p.pose.position.x, p.pose.position.y = x[0], x[2]
        _, _, qz, qw = xyzw_from_yaw(x[4])
        p.pose.orientation.z, p.pose.orientation.w = qz, qw
        poses.append(p)
    msg.poses = poses
    return msg


def slip_angles(h: Horizon) -> Float64MultiArray:
    n = len(h.t)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="step", size=n, stride=3 * n),
                      MultiArrayDimension(label=SLIP_FIELDS, size=3, stride=3)]
    data = []
    for t, af, ar in zip(h.t.tolist(), h.slip_angle_front.tolist(), h.slip_angle_rear.tolist()):
        data += (t, af, ar)
    msg.data = data
    return msg


def slip_angles_from_msg(msg: Float64MultiArray) -> list[tuple[float, float, float]]:
    """The inverse, for subscribers: [(t, alpha_f, alpha_r), ...]."""
    d = list(msg.data)
    return [tuple(d[i:i + 3]) for i in range(0, len(d) - 2, 3)]

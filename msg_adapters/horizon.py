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

from msg_adapters import SLIP_FIELDS
from msg_adapters.geometry import xyzw_from_yaw
from msg_adapters.time import fill_stamp, from_sec
from orca_estimator.filters.horizon import Horizon


def path(h: Horizon, frame_id: str, msg: Path | None = None) -> Path:
    """Pass the previous `msg` to refill it: its poses are reused when the length matches
    (building 11 PoseStamped a frame costs more than the prediction itself)."""
    msg = msg or Path()
    n = len(h.t)
    if len(msg.poses) != n or msg.header.frame_id != frame_id:
        poses = []
        for _ in range(n):
            p = PoseStamped()
            p.header.frame_id = frame_id
            poses.append(p)
        msg.poses = poses
    msg.header.stamp = from_sec(float(h.t[0]))
    msg.header.frame_id = frame_id
    for p, t, x in zip(msg.poses, h.t.tolist(), h.x.tolist()):
        fill_stamp(p.header.stamp, t)
        pos, q = p.pose.position, p.pose.orientation
        pos.x, pos.y = x[0], x[2]
        _, _, q.z, q.w = xyzw_from_yaw(x[4])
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

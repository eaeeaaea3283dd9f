"""The estimate as visualization_msgs/MarkerArray for a 3D view (Foxglove, RViz): the car's
footprint, its velocity vector, the front and rear lateral tyre forces as arrows labelled with
the slip angles, the horizon, and the track's edges. Positions in the track frame [m]."""

from __future__ import annotations

import math
from collections.abc import Sequence

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters.geometry import xyzw_from_yaw

NS = "orca_estimator"
FORCE_SCALE_M_PER_N = 0.5  # a 0.2 N tyre force is a 10 cm arrow
VELOCITY_SCALE_S = 0.1  # a 2 m/s velocity is a 20 cm arrow
LIFETIME_S = 0.5  # markers vanish when the estimate stops


def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _marker(mid: int, kind: int, frame_id: str, stamp, color: ColorRGBA) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = NS
    m.id = mid
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.color = color
    m.lifetime = Duration(sec=0, nanosec=int(LIFETIME_S * 1e9))
    return m


def _arrow(mid: int, frame_id: str, stamp, start, end, color, width: float = 0.006) -> Marker:
    m = _marker(mid, Marker.ARROW, frame_id, stamp, color)
    m.points = [Point(x=float(start[0]), y=float(start[1]), z=0.01),
                Point(x=float(end[0]), y=float(end[1]), z=0.01)]
    m.scale.x, m.scale.y, m.scale.z = width, 2.0 * width, 2.0 * width
    return m


def _text(mid: int, frame_id: str, stamp, at, text: str, color) -> Marker:
    m = _marker(mid, Marker.TEXT_VIEW_FACING, frame_id, stamp, color)
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(at[0]), float(at[1]), 0.03
    m.scale.z = 0.025
    m.text = text
    return m


def car_markers(stamp, frame_id: str, x: Sequence[float], tyres: dict[str, float],
                steering: float, lf: float, lr: float, length: float = 0.06,
                width: float = 0.03, horizon: Sequence[tuple[float, float]] = ()) -> MarkerArray:
    """x = [Px, vx, Py, vy, psi, psi_dot]; tyres: the `tyres` topic's names -> values; the
    steering angle [rad] of the command acting; horizon: (x, y) of the predicted path."""
    px, vx, py, vy, psi = (float(v) for v in x[:5])
    c, s = math.cos(psi), math.sin(psi)

    def world(bx: float, by: float) -> tuple[float, float]:
        return px + c * bx - s * by, py + s * bx + c * by

    out = MarkerArray()
    body = _marker(0, Marker.CUBE, frame_id, stamp, _color(0.2, 0.4, 1.0, 0.6))
    body.pose.position.x, body.pose.position.y, body.pose.position.z = px, py, 0.005
    q = xyzw_from_yaw(psi)
    o = body.pose.orientation
    o.x, o.y, o.z, o.w = q
    body.scale.x, body.scale.y, body.scale.z = length, width, 0.01
    out.markers.append(body)
    v_end = world(VELOCITY_SCALE_S * vx, VELOCITY_SCALE_S * vy)
    out.markers.append(_arrow(1, frame_id, stamp, (px, py), v_end, _color(0.1, 0.8, 0.1)))
    front, rear = world(lf, 0.0), world(-lr, 0.0)
    ffy, fry = tyres.get("Ffy", 0.0), tyres.get("Fry", 0.0)
    d = steering  # the front force acts across the steered wheel
    f_end = world(lf - FORCE_SCALE_M_PER_N * ffy * math.sin(d),
                  FORCE_SCALE_M_PER_N * ffy * math.cos(d))
    r_end = world(-lr, FORCE_SCALE_M_PER_N * fry)
    out.markers.append(_arrow(2, frame_id, stamp, front, f_end, _color(1.0, 0.5, 0.0)))
    out.markers.append(_arrow(3, frame_id, stamp, rear, r_end, _color(1.0, 0.1, 0.1)))
    af = math.degrees(tyres.get("slip_angle_front", math.nan))
    ar = math.degrees(tyres.get("slip_angle_rear", math.nan))
    out.markers.append(_text(4, frame_id, stamp, f_end, f"af {af:.1f} deg", _color(1, 0.5, 0)))
    out.markers.append(_text(5, frame_id, stamp, r_end, f"ar {ar:.1f} deg", _color(1, 0.1, 0.1)))
    if horizon:
        h = _marker(6, Marker.LINE_STRIP, frame_id, stamp, _color(0.9, 0.9, 0.1))
        h.scale.x = 0.004
        h.points = [Point(x=float(a), y=float(b), z=0.008) for a, b in horizon]
        out.markers.append(h)
    return out


def track_markers(stamp, frame_id: str, edges: Sequence[Sequence[tuple[float, float]]]
                  ) -> MarkerArray:
    """The track's edges as closed line strips (no lifetime: publish once, latched)."""
    out = MarkerArray()
    for i, edge in enumerate(edges):
        m = _marker(100 + i, Marker.LINE_STRIP, frame_id, stamp, _color(0.6, 0.6, 0.6))
        m.ns = f"{NS}/track"
        m.lifetime = Duration()
        m.scale.x = 0.005
        pts = [Point(x=float(a), y=float(b), z=0.0) for a, b in edge]
        m.points = pts + pts[:1]
        out.markers.append(m)
    return out

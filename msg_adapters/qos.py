"""rclpy QoS profiles -> the bag's OfferedQos (rosbag2's offered_qos_profiles)."""

from __future__ import annotations

from rclpy.qos import QoSProfile

from orca_estimator.bag.qos import OfferedQos

_INFINITE_NS = 9_223_372_036_854_775_807


def _ns(duration) -> int | None:
    ns = duration.nanoseconds
    return None if ns >= _INFINITE_NS or ns < 0 else ns


def offered_qos(profile: QoSProfile) -> OfferedQos:
    """A publisher's QoS (from get_publishers_info_by_topic) as rosbag2 records it."""
    return OfferedQos(
        history=profile.history.name.lower(), depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        liveliness=profile.liveliness.name.lower(),
        deadline_ns=_ns(profile.deadline), lifespan_ns=_ns(profile.lifespan),
        liveliness_lease_duration_ns=_ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))

"""The `offered_qos_profiles` channel metadata of rosbag2 (Jazzy, metadata version 9): the QoS
each publisher of a topic offered, as YAML, so that `ros2 bag play` offers the same again."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import yaml

# rmw's "infinite" duration, as rosbag2 writes it
INFINITE = {"sec": 9223372036, "nsec": 854775807}


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's QoS, in rosbag2's names (rmw_qos_*_policy_to_str)."""

    history: str = "keep_last"  # keep_last, keep_all, system_default
    depth: int = 10
    reliability: str = "reliable"  # reliable, best_effort, system_default
    durability: str = "volatile"  # volatile, transient_local, system_default
    liveliness: str = "automatic"  # automatic, manual_by_topic, system_default
    deadline_ns: int | None = None  # None: infinite
    lifespan_ns: int | None = None
    liveliness_lease_duration_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False

    def to_yaml_dict(self) -> dict:
        d = asdict(self)
        out = {"history": d["history"], "depth": d["depth"], "reliability": d["reliability"],
               "durability": d["durability"]}
        for key in ("deadline", "lifespan"):
            out[key] = _duration(d[f"{key}_ns"])
        out["liveliness"] = d["liveliness"]
        out["liveliness_lease_duration"] = _duration(d["liveliness_lease_duration_ns"])
        out["avoid_ros_namespace_conventions"] = d["avoid_ros_namespace_conventions"]
        return out


def _duration(ns: int | None) -> dict:
    if ns is None:
        return dict(INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


DEFAULT_OFFER = OfferedQos()  # a ROS 2 publisher with the default profile (depth 10)


def offered_qos_yaml(offers: list[OfferedQos]) -> str:
    """The metadata string: a YAML sequence with one profile per publisher."""
    return yaml.safe_dump([o.to_yaml_dict() for o in offers], sort_keys=False)


def parse_offered_qos(text: str) -> list[OfferedQos]:
    """The profiles of a channel's offered_qos_profiles (version 9 strings only)."""
    out = []
    for d in yaml.safe_load(text) or []:
        ns = {k: (None if d[k] == INFINITE else d[k]["sec"] * 1_000_000_000 + d[k]["nsec"])
              for k in ("deadline", "lifespan", "liveliness_lease_duration")}
        out.append(OfferedQos(d["history"], int(d["depth"]), d["reliability"], d["durability"],
                              d["liveliness"], ns["deadline"], ns["lifespan"],
                              ns["liveliness_lease_duration"],
                              bool(d["avoid_ros_namespace_conventions"])))
    return out

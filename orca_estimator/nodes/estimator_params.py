"""estimator_node's own parameters, and every key its params file may hold, without ROS: the
offline tools read the same file and name what they would ignore, as the node does."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from msg_adapters.joints import REAR_WHEEL_JOINTS
from orca_estimator.core.names import unknown_keys
from orca_estimator.core.params import field_specs, load_section
from orca_estimator.pipeline import PipelineConfig

# Parameters of the node itself: name -> (default, description, (min, max) or None, read_only).
# The pipeline's (PipelineConfig) and the filter's (EstimatorParams) come from their dataclasses.
NODE_PARAMS = {
    "cars": ([""], "car names; each gets its own filter and topics under <name>/", None, True),
    "pose_type": ("PoseStamped", "PoseStamped or PoseWithCovarianceStamped", None, True),
    "command_type": ("JointState", "JointState or Float64MultiArray", None, True),
    "qos_reliability": ("best_effort", "input subscriptions: best_effort (matches any "
                        "publisher) or reliable", None, True),
    "frame_id": ("track", "frame of the camera poses and of state's pose", None, False),
    "child_frame_id": ("base_link", "car frame of state's twist", None, False),
    "diagnostics_period_s": (1.0, "period of /diagnostics [s]", (0.05, 60.0), True),
    "max_input_lag_s": (0.05, "a pose, IMU or wheel message that waited longer than this in "
                        "the node's queues is shed (counted), so a node that fell behind answers "
                        "the newest data; 0: never shed [s]", (0.0, 10.0), True),
    "input_queue_depth": (10, "subscription depth of poses and wheel speeds (IMU: twice this, "
                          "commands: five times)", (1, 1000), True),
    "horizon_steps": (10, "steps of Ts in horizon/*, last command held; 0: not published",
                      (0, 1000), True),
    "wheel_joint_names": (list(REAR_WHEEL_JOINTS),
                          "wheel_speeds joints averaged into the rear wheel speed", None, True),
}
# what rclpy declares on every node
ROS_PARAMS = ("use_sim_time", "start_type_description_service")


def ignored_keys(path: str | Path, node_name: str = "estimator_node") -> list[str]:
    """The keys of a params file that no parameter of estimator_node has, each with the name
    it most resembles (core.names.unknown_keys)."""
    known = {*NODE_PARAMS, *(f.name for f in dataclasses.fields(PipelineConfig)),
             *field_specs(), *ROS_PARAMS}
    return unknown_keys(load_section(path, node_name), known)


def ignored_warning(path: str | Path) -> str | None:
    """The line the offline tools print for ignored_keys(path), as estimator_node logs it."""
    ignored = ignored_keys(path)
    return (f"warning: {path}: keys no parameter of the estimator has, ignored: "
            f"{', '.join(ignored)}") if ignored else None

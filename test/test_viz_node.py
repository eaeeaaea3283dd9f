"""viz_node as a real process: the markers it draws from a known estimate, and the Foxglove
layout that shows them."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from ros_helpers import ROOT, Process, rclpy_session, spin_until  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from msg_adapters import ESTIMATE_TYRE_NAMES, cdr  # noqa: E402
from msg_adapters.geometry import xyzw_from_yaw  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with rclpy_session(tmp_path_factory.mktemp("ros"), 5) as session:
        yield session


def test_the_markers_show_the_estimate(env, tmp_path):
    e, _ = env
    proc = Process(["viz_node", "--ros-args", "-p", "rate_hz:=20.0"], e, tmp_path / "viz.log")
    node = rclpy.create_node("viz_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got: list[MarkerArray] = []
    track: list[MarkerArray] = []
    try:
        state = node.create_publisher(Odometry, "state", 10)
        tyres = node.create_publisher(JointState, "tyres", 10)
        command = node.create_publisher(JointState, "command", 10)
        path = node.create_publisher(Path, "horizon/path", 10)
        node.create_subscription(MarkerArray, "viz/markers", got.append, 10)
        node.create_subscription(MarkerArray, "viz/track", track.append, QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        assert spin_until(ex, lambda: state.get_subscription_count() > 0, 15.0)
        yaw = math.pi / 2  # facing +y: the car's x axis is the track's y
        x = (1.0, 2.0, 0.5, 0.5, yaw, 1.0)  # Px, vx, Py, vy, psi, psi_dot
        def drawn() -> bool:  # a drawing made after every input (the horizon too) arrived
            return bool(got) and any(k.type == Marker.LINE_STRIP for k in got[-1].markers)

        end = time.monotonic() + 5.0
        while time.monotonic() < end and not drawn():
            stamp = int(time.time() * 1e9)
            state.publish(cdr.encode_odometry(
                stamp, "track", "base_link", (x[0], x[2], 0.0, *xyzw_from_yaw(yaw)), (0.0,) * 36,
                (x[1], x[3], 0.0, 0.0, 0.0, x[5]), (0.0,) * 36))
            tyres.publish(cdr.encode_joint_state(stamp, "base_link", ESTIMATE_TYRE_NAMES,
                                                 (0.05, 0.1, 0.2, 0.1, 0.05, 0.0, 0.0, 0.0)))
            command.publish(cdr.encode_joint_state(stamp, "", ["throttle", "steering"],
                                                   [0.3, 0.0]))
            p = Path()
            p.poses = [PoseStamped() for _ in range(3)]
            path.publish(p)
            spin_until(ex, drawn, 0.1)
        assert got, proc.output()
        spin_until(ex, lambda: bool(track), 3.0)
        m = {k.id: k for k in got[-1].markers}
        body, velocity, front, rear = m[0], m[1], m[2], m[3]
        assert body.type == Marker.CUBE and body.header.frame_id == "track"
        assert (body.pose.position.x, body.pose.position.y) == (1.0, 0.5)
        v = np.array([velocity.points[1].x - velocity.points[0].x,
                      velocity.points[1].y - velocity.points[0].y])
        # vx 2 along the car's x (track +y), vy 0.5 along the car's y (track -x), 0.1 s scale
        np.testing.assert_allclose(v, [-0.05, 0.2], atol=1e-9)
        r = np.array([rear.points[1].x - rear.points[0].x, rear.points[1].y - rear.points[0].y])
        np.testing.assert_allclose(r, [-0.05, 0.0], atol=1e-9)  # Fry 0.1 N to the car's left
        assert rear.points[0].y == pytest.approx(0.5 - 0.033)  # at the rear axle (lr)
        assert front.points[0].y == pytest.approx(0.5 + 0.029)  # the front axle (lf)
        texts = [k.text for k in got[-1].markers if k.type == Marker.TEXT_VIEW_FACING]
        assert "af 2.9 deg" in texts and "ar 5.7 deg" in texts
        assert any(k.type == Marker.LINE_STRIP and len(k.points) == 3
                   for k in got[-1].markers)  # the horizon
        assert track and len(track[0].markers) == 2 and len(track[0].markers[0].points) > 400
        _, rc = proc.stop()
        assert rc == 0, proc.output()
    finally:
        ex.shutdown()
        node.destroy_node()
        if proc.proc.poll() is None:
            proc.stop()


def test_the_foxglove_layout_shows_the_published_topics():
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    for topic in ("/viz/markers", "/viz/track", "/mpc/path", "/horizon/path"):
        assert three_d["topics"][topic]["visible"] is True
    paths = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    names = list(ESTIMATE_TYRE_NAMES)
    assert f"/tyres.position[{names.index('slip_angle_rear')}]" in paths
    assert f"/tyres.position[{names.index('Fry')}]" in paths

    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none extra

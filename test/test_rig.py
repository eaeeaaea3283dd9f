"""The whole rig, one short lap: every process starts and stops cleanly, commands reach the
plant, estimates reach the controller, the bag holds every topic."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from ros_helpers import ros_env

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("controller", ["stanley", "mpc"])
def test_one_lap_of_the_rig(tmp_path, controller):
    pytest.importorskip("rclpy")
    env = ros_env(tmp_path)
    env["ROS_DOMAIN_ID"] = str((int(env["ROS_DOMAIN_ID"]) + 29 + (controller == "mpc")) % 200 + 1)
    out = tmp_path / "rig"
    # the MPC can stall in a bend for tens of seconds and then get going again (docs/mpc.md:
    # a 54 s lap on an idle machine): this test is about the rig's plumbing, so it waits
    longest_lap = 120.0 if controller == "mpc" else 30.0
    proc = subprocess.run([str(Path(sys.executable).parent / "orca_rig"), "--laps", "1",
                           "--controller", controller, "--a-lat", "4.0", "--out", str(out),
                           "--timeout", f"{longest_lap + 30.0:g}"],
                          env=env, capture_output=True, text=True, timeout=longest_lap + 120.0)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]
    assert len(s["laps"]) >= 1 and 8.0 < s["laps"][0] < longest_lap
    assert s["commands_at_firmware"] > 200  # controller -> bridge -> pty -> firmware -> plant
    assert s["states_at_controller"] > 500  # estimator -> controller
    for topic in ("/camera/pose", "/command", "/state", "/tyres", "/imu/data_raw",
                  "/wheel_speeds", "/truth/state", "/truth/tyres", "/diagnostics"):
        assert s["topics_recorded"].get(topic, 0) > 0, topic
    assert s["accuracy"]["ekf"]["pos"] < 0.01
    assert (out / "plots" / "fig5_1_path.png").is_file()
    assert "orca_rig: done" in proc.stdout
    assert os.path.getsize(out / "rig.mcap") > 10_000

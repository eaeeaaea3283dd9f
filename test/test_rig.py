"""The whole rig, briefly: every process starts and stops cleanly, commands reach the plant,
estimates reach the controller, the bag holds every topic."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from ros_helpers import ros_env

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("controller", ["stanley", "mpc"])
def test_the_rig_drives_end_to_end(tmp_path, controller):
    """The stand-in drives one lap. The MPC drives for 20 s: beside a busy process it can
    leave the track (docs/mpc.md), so its lap is the benchmark's business, and this test
    checks what the code controls: the pipeline, the MPC armed and driving, clean exits."""
    pytest.importorskip("rclpy")
    env = ros_env(tmp_path)
    env["ROS_DOMAIN_ID"] = str((int(env["ROS_DOMAIN_ID"]) + 29 + (controller == "mpc")) % 200 + 1)
    out = tmp_path / "rig"
    how = ["--laps", "1", "--timeout", "60"] if controller == "stanley" else ["--drive-for", "20"]
    proc = subprocess.run([str(Path(sys.executable).parent / "orca_rig"), *how,
                           "--controller", controller, "--a-lat", "4.0", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=180.0)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]
    if controller == "stanley":
        assert len(s["laps"]) >= 1 and 8.0 < s["laps"][0] < 30.0
    else:
        assert s["controller_progress_m"] > 3.0, s  # it drove along the track
        assert s["commands_from_controller"] > 200, s
    assert s["commands_at_firmware"] > 200  # controller -> bridge -> pty -> firmware -> plant
    assert s["states_at_controller"] > 500  # estimator -> controller
    for topic in ("/camera/pose", "/command", "/state", "/tyres", "/imu/data_raw",
                  "/wheel_speeds", "/truth/state", "/truth/tyres", "/diagnostics"):
        assert s["topics_recorded"].get(topic, 0) > 0, topic
    assert s["accuracy"]["ekf"]["pos"] < 0.01
    assert (out / "plots" / "fig5_1_path.png").is_file()
    assert "orca_rig: done" in proc.stdout
    nice = s["niceness"]  # where it may raise priorities: the plant first, the loop's stages
    if "could not raise the priority" not in proc.stdout:  # at one level, the recorder behind
        assert nice["sim_car"] < nice["controller"] == nice["estimator_node"] == \
            nice["bridge_node"] < nice["recorder"], nice
    assert os.path.getsize(out / "rig.mcap") > 10_000

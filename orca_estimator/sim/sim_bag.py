"""A simulated run as an MCAP bag, as the rig would record it, plus the simulator's ground truth
(the `orca_sim_bag` tool):

  <ns>/camera/pose   geometry_msgs/PoseStamped   camera frames (lost ones absent)
  <ns>/command       sensor_msgs/JointState      the controller's [throttle, steering]
  <ns>/imu/data_raw  sensor_msgs/Imu             the simulated IMU (gyro z, accel x, y; biased)
  <ns>/wheel_speeds  sensor_msgs/JointState      rear wheel speed (velocity) [rad/s]
  <ns>/truth/state   nav_msgs/Odometry           true state at each frame time
  <ns>/truth/tyres   sensor_msgs/JointState      true slip angles, Ffy, Fry, Frx
"""

from __future__ import annotations

from pathlib import Path

from msg_adapters import TYRE_NAMES, cdr
from msg_adapters.geometry import xyzw_from_yaw
from msg_adapters.joints import REAR_WHEEL_JOINTS
from orca_estimator.bag import BagWriter
from orca_estimator.sim.simulator import SimRun

T0_NS = 1_700_000_000 * 1_000_000_000  # runs start at a plausible wall-clock epoch
COMMAND_DELAY_NS = 1_000_000  # the controller answers 1 ms after the frame
SENSOR_DELAY_NS = 500_000  # IMU and wheel samples reach the PC 0.5 ms after sampling
WHEEL_JOINTS = REAR_WHEEL_JOINTS


def _ns(t: float) -> int:
    return T0_NS + int(round(t * 1e9))


def write_run(run: SimRun, path: str | Path, ns: str = "", truth: bool = True,
              chunk_size: int = 1 << 20, sensors: bool = True) -> Path:
    """sensors False: leave out the IMU and wheel topics (a camera-only rig)."""
    ns = ns.rstrip("/")
    topics = {
        "pose": (f"{ns}/camera/pose", "geometry_msgs/msg/PoseStamped"),
        "command": (f"{ns}/command", "sensor_msgs/msg/JointState"),
        "imu": (f"{ns}/imu/data_raw", "sensor_msgs/msg/Imu"),
        "wheel": (f"{ns}/wheel_speeds", "sensor_msgs/msg/JointState"),
        "truth_state": (f"{ns}/truth/state", "nav_msgs/msg/Odometry"),
        "truth_tyres": (f"{ns}/truth/tyres", "sensor_msgs/msg/JointState"),
    }
    events: list[tuple[int, int, str, bytes, int]] = []  # (log ns, order, topic, data, stamp)
    for t, u in zip(run.cmd_t, run.cmd_u):
        stamp = _ns(t)
        data = cdr.encode_joint_state(stamp, "", ("throttle", "steering"), (u[0], u[1]))
        events.append((stamp + COMMAND_DELAY_NS, 1, topics["command"][0], data, stamp))
    imu_t, wheel_t = (run.imu_t, run.wheel_t) if sensors else ((), ())
    for t, (g, ax, ay) in zip(imu_t, run.imu):
        stamp = _ns(t)
        data = cdr.encode_imu(stamp, "imu_link", (0.0, 0.0, g), (ax, ay, 9.81), 4e-4, 0.09)
        events.append((stamp + SENSOR_DELAY_NS, 4, topics["imu"][0], data, stamp))
    for t, w in zip(wheel_t, run.wheel_omega):
        stamp = _ns(t)
        data = cdr.encode_joint_state(stamp, "", WHEEL_JOINTS, (), (w, w))
        events.append((stamp + SENSOR_DELAY_NS, 5, topics["wheel"][0], data, stamp))
    idx = run.truth_index(run.cam_t)
    for k in range(len(run.cam_t)):
        stamp = _ns(run.cam_t[k])
        if run.cam_valid[k]:
            x, y, yaw = run.cam_z[k]
            pose = (x, y, 0.0, *xyzw_from_yaw(yaw))
            events.append((_ns(run.cam_arrival[k]), 0, topics["pose"][0],
                           cdr.encode_pose_stamped(stamp, "track", pose), stamp))
        if truth:
            s = run.x[idx[k]]
            pose = (s[0], s[2], 0.0, *xyzw_from_yaw(s[4]))
            twist = (s[1], s[3], 0.0, 0.0, 0.0, s[5])
            zeros = (0.0,) * 36
            events.append((stamp, 2, topics["truth_state"][0],
                           cdr.encode_odometry(stamp, "track", "base_link", pose, zeros, twist,
                                               zeros), stamp))
            j = idx[k]
            vals = (run.slip_angle_front[j], run.slip_angle_rear[j], run.Ffy[j], run.Fry[j],
                    run.Frx[j])
            events.append((stamp, 3, topics["truth_tyres"][0],
                           cdr.encode_joint_state(stamp, "base_link", TYRE_NAMES, vals), stamp))
    events.sort(key=lambda e: (e[0], e[1]))
    with BagWriter(path, chunk_size=chunk_size) as bag:
        for name, (topic, msgtype) in topics.items():
            if (truth or not name.startswith("truth")) and (
                    name not in ("imu", "wheel") or len(imu_t if name == "imu" else wheel_t)):
                bag.add_topic(topic, msgtype)
        for log_ns, _, topic, data, stamp in events:
            bag.write(topic, data, log_ns, stamp)
    return Path(path)

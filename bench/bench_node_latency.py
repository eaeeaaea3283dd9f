"""End-to-end latency of estimator_node: publishing a camera frame to receiving its `state`,
at 100 Hz per car, with 1 car and with 8 cars in one node process; and the node's CPU use.

    python bench/bench_node_latency.py [--duration 20] [--cars 1 8] [--horizon-steps 10]
                                       [--imu] [--busy 0 2]

--busy N runs each case again beside N busy processes (a Python loop each, the load an MPC and
the camera software put on the lab PC), and reports the share of frames answered, the latency
and the node's resets (its log's "re-initialised" and "filter reset" lines) under that load.

--imu also publishes each car's IMU at 200 Hz (two samples before each frame) and fuses it;
--horizon-steps sets the node's horizon (config/dnano.yaml: 10; 0 publishes none).

The node runs as its own process (config/dnano.yaml, reliable subscriptions); this script
publishes every car's poses and commands from a simulated lap at 100 Hz and times each
frame from just before publish to the arrival of the state message with that stamp. CPU use
is the node's user + system time over the measurement, from /proc, as a share of one core.
Everything runs on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _env(tmp: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_LOG_DIR", os.path.join(tmp, "ros_log"))
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 50 + 50))
    env["AMENT_PREFIX_PATH"] = sys.prefix
    return env


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


BUSY_LOOP = "while True: pass"


def measure(n_cars: int, duration: float, env: dict[str, str], tmp: str, horizon_steps: int = 10,
            imu: bool = False, busy: int = 0) -> dict[str, float]:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, JointState

    from msg_adapters.command import joint_state_command
    from msg_adapters.pose import quaternion_from_yaw
    from msg_adapters.time import from_sec, to_sec
    from orca_estimator.nodes.runner import make_executor
    from orca_estimator.sim.scenarios import make_scenario

    cars = [f"car{i}" for i in range(n_cars)]
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    log_path = os.path.join(tmp, f"node_{n_cars}_{busy}.log")
    log = open(log_path, "w")
    node_proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "estimator_node"), "--ros-args", "--params-file",
         str(ROOT / "config/dnano.yaml"), "-p", f"cars:=[{', '.join(cars)}]",
         "-p", "qos_reliability:=reliable", "-p", f"horizon_steps:={horizon_steps}",
         "-p", f"sensors.imu_enabled:={str(imu).lower()}"],
        env=env, stdout=log, stderr=subprocess.STDOUT,
    )
    node = rclpy.create_node(f"latency_probe_{n_cars}")
    ex = make_executor()  # the probe's own overhead is kept low the same way
    ex.add_node(node)
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    sent: dict[tuple[str, float], float] = {}
    lat: list[float] = []
    pose_pubs, cmd_pubs, imu_pubs = {}, {}, {}

    def on_state(msg, car):
        t0 = sent.pop((car, to_sec(msg.header.stamp)), None)
        if t0 is not None:
            lat.append(time.perf_counter() - t0)

    for car in cars:
        pose_pubs[car] = node.create_publisher(PoseStamped, f"{car}/camera/pose", qos)
        cmd_pubs[car] = node.create_publisher(JointState, f"{car}/command", qos)
        imu_pubs[car] = node.create_publisher(Imu, f"{car}/imu/data_raw", qos)
        node.create_subscription(Odometry, f"{car}/state", lambda m, c=car: on_state(m, c), qos)
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not all(
        p.get_subscription_count() > 0 for p in pose_pubs.values()
    ):
        ex.spin_once(timeout_sec=0.05)
    run = make_scenario("nominal", 0, duration_s=duration + 2.0).run(0)
    imu_i = 0
    warmup = 100  # frames before timing starts (discovery, caches)
    n_frames = min(len(run.cam_t), int(duration * 100) + warmup)
    cpu0 = wall0 = None
    t_next = time.perf_counter()
    for k in range(n_frames):
        if k == warmup:
            lat.clear()
            sent.clear()
            cpu0, wall0 = _cpu_seconds(node_proc.pid), time.monotonic()
        samples = []
        while imu and imu_i < len(run.imu_t) and run.imu_t[imu_i] <= run.cam_t[k]:
            m = Imu()
            m.header.stamp = from_sec(run.imu_t[imu_i])
            m.angular_velocity.z = float(run.imu[imu_i, 0])
            m.linear_acceleration.x = float(run.imu[imu_i, 1])
            m.linear_acceleration.y = float(run.imu[imu_i, 2])
            samples.append(m)
            imu_i += 1
        for car in cars:
            for m in samples:
                imu_pubs[car].publish(m)
            if k:
                u = run.cmd_u[k - 1]
                cmd_pubs[car].publish(joint_state_command(from_sec(run.cmd_t[k - 1]), *u))
            msg = PoseStamped()
            msg.header.stamp = from_sec(run.cam_t[k])
            msg.header.frame_id = "track"
            z = run.cam_z[k]
            msg.pose.position.x, msg.pose.position.y = float(z[0]), float(z[1])
            msg.pose.orientation = quaternion_from_yaw(float(z[2]))
            sent[(car, to_sec(msg.header.stamp))] = time.perf_counter()
            pose_pubs[car].publish(msg)
        t_next += 0.01
        while True:  # serve the replies until the next 10 ms tick
            left = t_next - time.perf_counter()
            if left <= 0:
                break
            ex.spin_once(timeout_sec=min(left, 0.002))
    cpu1, wall1 = _cpu_seconds(node_proc.pid), time.monotonic()
    end = time.monotonic() + 1.0
    while time.monotonic() < end and sent:
        ex.spin_once(timeout_sec=0.01)
    node_proc.send_signal(signal.SIGINT)
    try:
        node_proc.wait(5)
    except subprocess.TimeoutExpired:
        node_proc.kill()
    ex.shutdown()
    node.destroy_node()
    log.close()
    for h in hogs:
        h.kill()
        h.wait()
    text = Path(log_path).read_text()
    resets = text.count("re-initialised") + text.count("filter reset")
    expected = (n_frames - warmup) * n_cars
    a = np.array(lat) * 1e3 if lat else np.array([np.nan])
    return {"cars": n_cars, "imu": imu, "horizon": horizon_steps, "frames": expected,
            "received": len(lat), "busy": busy, "resets": resets,
            "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "cpu_share": (cpu1 - cpu0) / (wall1 - wall0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds per case")
    ap.add_argument("--cars", type=int, nargs="*", default=[1, 8])
    ap.add_argument("--horizon-steps", type=int, default=10)
    ap.add_argument("--imu", action="store_true")
    ap.add_argument("--busy", type=int, nargs="*", default=[0],
                    help="busy processes beside the node, one run per value")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = _env(tmp)
        os.environ.update(env)
        import rclpy

        rclpy.init()
        rows = [measure(n, args.duration, env, tmp, args.horizon_steps, args.imu, b)
                for b in args.busy for n in args.cars]
        rclpy.shutdown()
    print(f"estimator_node end-to-end latency, 100 Hz per car, {args.duration:g} s per case, "
          f"{os.cpu_count()} cores")
    print("| busy | cars | IMU | horizon | frames | answered | p50 [ms] | p99 [ms] | max [ms] | "
          "resets | node CPU [% of a core] |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['busy']} | {r['cars']} | {'200 Hz' if r['imu'] else '-'} | {r['horizon']} | "
              f"{r['frames']} | {100 * r['received'] / r['frames']:.1f} % | {r['p50_ms']:.2f} | "
              f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['resets']} | "
              f"{100 * r['cpu_share']:.1f} |")


if __name__ == "__main__":
    main()

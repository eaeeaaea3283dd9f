"""End-to-end latency of estimator_node: publishing a camera frame to receiving its `state`,
at 100 Hz per car, with 1 car and with 8 cars in one node process; and the node's CPU use.

    python bench/bench_node_latency.py [--duration 20] [--cars 1 8] [--horizon-steps 10]
                                       [--imu] [--busy 0 2]

--busy N runs each case again beside N busy processes (a Python loop each, the load an MPC and
the camera software put on the lab PC), and reports the share of frames answered, the latency
and the node's resets (its log's "re-initialised" and "filter reset" lines) under that load.

--command-phase-ms P sends each frame's command P ms after its pose, as an MPC that replies to
the state does (default 0: each command just before the next pose, in the same burst): then
the node wakes up twice a frame.

--imu also publishes each car's IMU at 200 Hz (two samples before each frame) and fuses it;
with --imu-spread each sample at its own time instead (one with the frame, one 5 ms after it),
as a bridge on its own clock sends them;
--horizon-steps sets the node's horizon (config/dnano.yaml: 10; 0 publishes none).

--compare TREE also runs, case by case in the same run, the estimator_node of another source
tree (a git worktree of another commit): CPU figures on this shared machine mean
something only as ratios measured together. --floor adds a minimal raw rclpy node (EventsExecutor,
raw subscriptions, a fixed reply per frame, no estimation) on the same traffic: what rclpy and
Fast DDS alone cost for these messages.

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

from orca_estimator.eval.cpu import cpu_seconds

ROOT = Path(__file__).resolve().parents[1]


def _env(tmp: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_LOG_DIR", os.path.join(tmp, "ros_log"))
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 50 + 50))
    env["AMENT_PREFIX_PATH"] = sys.prefix
    return env


BUSY_LOOP = "while True: pass"
T0_S = 1000.0  # the stamp of the simulated run's start [s]


def floor_node(cars: list[str], horizon_steps: int, imu: bool) -> None:
    """The --floor reference: per frame it publishes a fixed state and tyres (and, with a
    horizon, a fixed path and slip array) carrying the frame's stamp, from raw subscriptions."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, JointState
    from std_msgs.msg import Float64MultiArray

    from msg_adapters import cdr
    from orca_estimator.nodes.runner import run

    odom = cdr.encode_odometry(0, "track", "base_link", (0.0,) * 7, (0.0,) * 36, (0.0,) * 6,
                               (0.0,) * 36)
    tyres = cdr.encode_joint_state(0, "base_link", ["a"] * 7, [0.0] * 7)
    n = horizon_steps + 1
    path = cdr.encode_path(0, "track", [0] * n, [(0.0,) * 7] * n)
    slips = cdr.encode_float64_multi_array((), [0.0] * 3 * n)

    def make():
        node = rclpy.create_node("estimator_node")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        for car in cars:
            pubs = [node.create_publisher(Odometry, f"{car}/state", 10),
                    node.create_publisher(JointState, f"{car}/tyres", 10)]
            out = [odom, tyres]
            if horizon_steps:
                pubs += [node.create_publisher(Path, f"{car}/horizon/path", 10),
                         node.create_publisher(Float64MultiArray, f"{car}/horizon/slip_angles", 10)]
                out += [path, slips]

            def on_pose(data, pubs=pubs, out=out):
                for pub, b in zip(pubs, out):
                    pub.publish(b[:4] + data[4:12] + b[12:])

            node.create_subscription(PoseStamped, f"{car}/camera/pose", on_pose, qos, raw=True)
            node.create_subscription(JointState, f"{car}/command", lambda d: None,
                                     QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
                                     raw=True)
            if imu:
                node.create_subscription(Imu, f"{car}/imu/data_raw", lambda d: None, qos, raw=True)
        return node

    raise SystemExit(run(make, None, None, "floor"))


def _ns(t: float) -> int:
    """A simulated time as a stamp: offset by T0_S, since the node takes a stamp of 0 for one
    its publisher never set (and stamps it on arrival, then sees time jump back)."""
    return int(round((t + T0_S) * 1e9))


def _imu_message(run, i: int) -> bytes:
    from msg_adapters import cdr

    g, ax, ay = (float(v) for v in run.imu[i, :3])
    return cdr.encode_imu(_ns(run.imu_t[i]), "base_link", (0.0, 0.0, g),
                          (ax, ay, 9.81))


def measure(n_cars: int, duration: float, env: dict[str, str], tmp: str, horizon_steps: int = 10,
            imu: bool = False, busy: int = 0, variant: str = "this tree",
            tree: str | None = None, command_phase_s: float = 0.0,
            imu_spread: bool = False) -> dict[str, float]:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, JointState

    from msg_adapters import cdr
    from msg_adapters.geometry import xyzw_from_yaw
    from orca_estimator.nodes.runner import make_executor
    from orca_estimator.sim.scenarios import make_scenario

    cars = [f"car{i}" for i in range(n_cars)]
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    log_path = os.path.join(tmp, f"node_{n_cars}_{busy}_{len(os.listdir(tmp))}.log")
    log = open(log_path, "w")
    node_env = dict(env)
    if variant == "floor":
        cmd = [sys.executable, __file__, "--as-floor-node", ",".join(cars),
               str(horizon_steps), str(int(imu))]
    else:
        node = ([str(Path(sys.executable).parent / "estimator_node")] if tree is None
                else [sys.executable, "-m", "orca_estimator.nodes.estimator_node"])
        if tree is not None:
            node_env["PYTHONPATH"] = tree
        cmd = [*node, "--ros-args", "--params-file",
               str(ROOT / "config/dnano.yaml"), "-p", f"cars:=[{', '.join(cars)}]",
               "-p", "qos_reliability:=reliable", "-p", f"horizon_steps:={horizon_steps}",
               "-p", f"sensors.imu_enabled:={str(imu).lower()}"]
    # cwd: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH
    node_proc = subprocess.Popen(cmd, env=node_env, stdout=log, stderr=subprocess.STDOUT,
                                 cwd=tree or tmp)
    node = rclpy.create_node(f"latency_probe_{n_cars}")
    ex = make_executor()  # the probe's own overhead is kept low the same way
    ex.add_node(node)
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    sent: dict[tuple[str, int], float] = {}
    lat: list[float] = []
    pose_pubs, cmd_pubs, imu_pubs = {}, {}, {}

    def on_state(data, car):
        t0 = sent.pop((car, cdr.stamp_ns(data)), None)
        if t0 is not None:
            lat.append(time.perf_counter() - t0)

    for car in cars:
        pose_pubs[car] = node.create_publisher(PoseStamped, f"{car}/camera/pose", qos)
        cmd_pubs[car] = node.create_publisher(JointState, f"{car}/command", qos)
        imu_pubs[car] = node.create_publisher(Imu, f"{car}/imu/data_raw", qos)
        node.create_subscription(Odometry, f"{car}/state", lambda m, c=car: on_state(m, c), qos,
                                 raw=True)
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
            cpu0, wall0 = cpu_seconds(node_proc.pid), time.monotonic()
        samples = []  # serialized here, so the probe loads the machine as little as it can
        timed = []  # (seconds after this frame's burst, publishers, message): sent in the wait
        while imu and imu_i < len(run.imu_t) and run.imu_t[imu_i] <= run.cam_t[k]:
            samples.append(_imu_message(run, imu_i))
            imu_i += 1
        if imu and imu_spread and k + 1 < n_frames:  # the samples between two frames, each at
            while (imu_i < len(run.imu_t)  # its own time (a bridge's, not the camera's, clock)
                   and run.imu_t[imu_i] < run.cam_t[k + 1] - 1e-4):
                timed.append((run.imu_t[imu_i] - run.cam_t[k], imu_pubs, _imu_message(run, imu_i)))
                imu_i += 1
        stamp = _ns(run.cam_t[k])
        z = run.cam_z[k]
        pose = cdr.encode_pose_stamped(stamp, "track", (float(z[0]), float(z[1]), 0.0,
                                                        *xyzw_from_yaw(float(z[2]))))
        if command_phase_s > 0.0:  # this frame's command, sent after the pose (an MPC's reply)
            command = None
            timed.append((command_phase_s, cmd_pubs,
                          cdr.encode_joint_state(_ns(run.cmd_t[k]), "",
                                                 ["throttle", "steering"],
                                                 [float(v) for v in run.cmd_u[k]])))
        else:
            command = (cdr.encode_joint_state(_ns(run.cmd_t[k - 1]), "",
                                              ["throttle", "steering"],
                                              [float(v) for v in run.cmd_u[k - 1]])
                       if k else None)
        for car in cars:
            for m in samples:
                imu_pubs[car].publish(m)
            if command is not None:
                cmd_pubs[car].publish(command)
            sent[(car, stamp)] = time.perf_counter()
            pose_pubs[car].publish(pose)
        timed = sorted(((t_next + dt, pubs, m) for dt, pubs, m in timed), key=lambda e: e[0])
        t_next += 0.01
        while True:  # serve the replies until the next 10 ms tick, sending what is timed
            now = time.perf_counter()
            while timed and now >= timed[0][0]:
                _, pubs, m = timed.pop(0)
                for car in cars:
                    pubs[car].publish(m)
            left = (timed[0][0] if timed else t_next) - now
            if left <= 0:
                if not timed:
                    break
                continue
            ex.spin_once(timeout_sec=min(left, 0.002))
    cpu1, wall1 = cpu_seconds(node_proc.pid), time.monotonic()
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
    return {"variant": variant, "cars": n_cars, "imu": imu, "horizon": horizon_steps,
            "frames": expected,
            "received": len(lat), "busy": busy, "resets": resets,
            "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "cpu_share": (cpu1 - cpu0) / (wall1 - wall0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds per case")
    ap.add_argument("--cars", type=int, nargs="*", default=[1, 8])
    ap.add_argument("--horizon-steps", type=int, default=10)
    ap.add_argument("--imu", action="store_true")
    ap.add_argument("--command-phase-ms", type=float, default=0.0,
                    help="send each frame's command this long after its pose, as an MPC "
                         "replying to the state does (0: before the pose)")
    ap.add_argument("--imu-spread", action="store_true",
                    help="with --imu, send each IMU sample at its own time, not with the frame")
    ap.add_argument("--busy", type=int, nargs="*", default=[0],
                    help="busy processes beside the node, one run per value")
    ap.add_argument("--compare", metavar="TREE", default=None,
                    help="also run the estimator_node of this source tree, case by case")
    ap.add_argument("--floor", action="store_true",
                    help="also run a minimal raw rclpy node on the same traffic")
    ap.add_argument("--repeats", type=int, default=1,
                    help="run each case this many times, the variants alternating; with --compare "
                    "also print each repeat's CPU ratio and their median")
    ap.add_argument("--as-floor-node", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.as_floor_node:
        cars, steps, imu = args.as_floor_node
        floor_node(cars.split(","), int(steps), imu == "1")
    variants = [("this tree", None)]
    if args.compare:
        variants.append((f"{args.compare}", str(Path(args.compare).resolve())))
    if args.floor:
        variants.append(("floor", None))
    with tempfile.TemporaryDirectory() as tmp:
        env = _env(tmp)
        os.environ.update(env)
        import rclpy

        rclpy.init()
        rows = [measure(n, args.duration, env, tmp, args.horizon_steps, args.imu, b, name, tree,
                        args.command_phase_ms * 1e-3, args.imu_spread)
                for b in args.busy for n in args.cars for _ in range(args.repeats)
                for name, tree in variants]
        rclpy.shutdown()
    print(f"estimator_node end-to-end latency, 100 Hz per car, {args.duration:g} s per case, "
          f"{os.cpu_count()} cores")
    print("| node | busy | cars | IMU | horizon | frames | answered | p50 [ms] | p99 [ms] | "
          "max [ms] | resets | node CPU [% of a core] |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['variant']} | {r['busy']} | {r['cars']} | {'200 Hz' if r['imu'] else '-'} | "
              f"{r['horizon']} | "
              f"{r['frames']} | {100 * r['received'] / r['frames']:.1f} % | {r['p50_ms']:.2f} | "
              f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['resets']} | "
              f"{100 * r['cpu_share']:.1f} |")
    if args.compare and args.repeats > 1:
        # the machine's speed drifts between cases: the ratio of neighbours means more
        print(f"\nnode CPU, this tree / {args.compare}, repeat by repeat:")
        this = [r for r in rows if r["variant"] == "this tree"]
        other = [r for r in rows if r["variant"] == args.compare]
        for key in dict.fromkeys((r["busy"], r["cars"]) for r in this):
            ratios = [a["cpu_share"] / b["cpu_share"] for a, b in zip(this, other)
                      if (a["busy"], a["cars"]) == key]
            print(f"- busy {key[0]}, {key[1]} car(s): " + ", ".join(f"{x:.2f}" for x in ratios)
                  + f"; median {float(np.median(ratios)):.2f}")


if __name__ == "__main__":
    main()

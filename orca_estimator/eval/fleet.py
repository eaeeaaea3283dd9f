"""A fleet of cars estimated by several estimator_node processes on one host, and used from a
second host: the lab PC split in two. On this machine the two hosts are two network namespaces
joined by a veth pair (each its own IP stack; DDS discovers across the pair by multicast), so
the traffic really leaves one network stack for another and nothing goes beyond them.

- "est" host: `processes` estimator_node processes, each estimating its share of the cars
  (`cars:=[car0, car1]`, topics car0/..., car1/...).
- "lab" host: a camera/MPC stand-in (`lab_probe`, this module run as a script) that publishes
  every car's camera poses and commands at 100 Hz and times each car's `state` coming back, and
  the recorder, writing every car's state and tyres to an MCAP bag.

Inside the namespaces ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (the veth is the subnet); outside
them LOCALHOST stays mandatory. Creating namespaces needs root (CAP_NET_ADMIN) and `ip`.

    python -m orca_estimator.eval.fleet probe --cars car0,car1 --seconds 5   (inside "lab")
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orca_estimator.eval.cpu import cpu_seconds


class NamespaceError(RuntimeError):
    """The two hosts could not be made (no root, no `ip`, no veth support)."""


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode:
        raise NamespaceError(f"ip {' '.join(args)}: {r.stderr.strip()}")


@dataclass
class TwoHosts:
    """Two network namespaces joined by a veth pair, each end with an address on a private
    /24 and a multicast route (for DDS discovery). Names and subnet derive from `tag`, so runs
    side by side do not collide."""

    tag: int = field(default_factory=os.getpid)

    def __post_init__(self) -> None:
        k = self.tag % 200 + 20
        self.est, self.lab = f"orca_est_{self.tag}", f"orca_lab_{self.tag}"
        self._veth = (f"oe{self.tag % 10**6}", f"ol{self.tag % 10**6}")
        self.addresses = (f"10.231.{k}.1", f"10.231.{k}.2")

    def up(self) -> None:
        if shutil.which("ip") is None:
            raise NamespaceError("the `ip` command (iproute2) is not installed")
        try:
            _ip("netns", "add", self.est)
            _ip("netns", "add", self.lab)
            _ip("link", "add", self._veth[0], "type", "veth", "peer", "name", self._veth[1])
            for ns, dev, addr in zip((self.est, self.lab), self._veth, self.addresses):
                _ip("link", "set", dev, "netns", ns)
                _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", dev, "up")
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        except NamespaceError:
            self.down()
            raise

    def down(self) -> None:
        """Kill what still runs inside and delete both namespaces (and with them the veth)."""
        for ns in (self.est, self.lab):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            for pid in pids.stdout.split():
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), 9)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def command(self, ns: str, args: list[str]) -> list[str]:
        return ["ip", "netns", "exec", ns, *args]

    def __enter__(self) -> TwoHosts:
        self.up()
        return self

    def __exit__(self, *exc) -> None:
        self.down()


def host_env(base: dict[str, str]) -> dict[str, str]:
    """A process inside a namespace: discovery over the namespace's subnet (the veth)."""
    env = dict(base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    return env


def split_cars(n_cars: int, processes: int) -> list[list[str]]:
    """car0..car{n-1} dealt to the processes in contiguous groups."""
    cars = [f"car{i}" for i in range(n_cars)]
    size = -(-n_cars // processes)
    return [cars[i:i + size] for i in range(0, n_cars, size)]


# -- the lab host's camera/MPC stand-in ------------------------------------------------------------
def lab_probe(cars: list[str], seconds: float, state_subscribers: int = 1,
              connect_timeout_s: float = 30.0) -> dict:
    """Publish each car's poses and commands of a simulated lap at 100 Hz, stamped on this
    host's clock, and time each car's `state` from publish to arrival (raw, decoded stamp).
    It starts once every car's estimator subscribes and each state topic has
    `state_subscribers` subscribers (this probe's own included: 2 with the recorder)."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from msg_adapters import cdr
    from msg_adapters.geometry import xyzw_from_yaw
    from orca_estimator.sim.scenarios import make_scenario

    rclpy.init()
    node = rclpy.create_node("lab_probe")
    ex = EventsExecutor()  # as the nodes spin: the probe's own overhead stays low
    ex.add_node(node)
    qos = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
    sent: dict[tuple[str, int], float] = {}
    lat: dict[str, list[float]] = {c: [] for c in cars}

    def on_state(data: bytes, car: str) -> None:
        t0 = sent.pop((car, cdr.stamp_ns(data)), None)
        if t0 is not None:
            lat[car].append(time.perf_counter() - t0)

    pose_pubs = {c: node.create_publisher(PoseStamped, f"/{c}/camera/pose", qos) for c in cars}
    cmd_pubs = {c: node.create_publisher(JointState, f"/{c}/command", qos) for c in cars}
    for c in cars:
        node.create_subscription(Odometry, f"/{c}/state", lambda d, c=c: on_state(d, c), qos,
                                 raw=True)
    end = time.monotonic() + connect_timeout_s

    def ready() -> bool:
        return all(p.get_subscription_count() > 0 for p in pose_pubs.values()) and all(
            node.count_subscribers(f"/{c}/state") >= state_subscribers for c in cars)

    while time.monotonic() < end and not ready():
        ex.spin_once(timeout_sec=0.05)
    connected = ready()
    run = make_scenario("nominal", 0, duration_s=seconds + 2.0).run(0)
    warmup = 100
    n = min(len(run.cam_t), int(seconds * 100) + warmup)
    t_origin = time.time() - run.cam_t[0]  # stamps on this host's clock, as a camera's
    t_next = time.perf_counter()
    for k in range(n if connected else 0):
        if k == warmup:
            sent.clear()
            for v in lat.values():
                v.clear()
        stamp = int((t_origin + run.cam_t[k]) * 1e9)
        z = run.cam_z[k]
        pose = cdr.encode_pose_stamped(stamp, "track", (float(z[0]), float(z[1]), 0.0,
                                                        *xyzw_from_yaw(float(z[2]))))
        cmd = (cdr.encode_joint_state(int((t_origin + run.cmd_t[k - 1]) * 1e9), "",
                                      ["throttle", "steering"],
                                      [float(v) for v in run.cmd_u[k - 1]]) if k else None)
        for c in cars:
            if cmd is not None:
                cmd_pubs[c].publish(cmd)
            sent[(c, stamp)] = time.perf_counter()
            pose_pubs[c].publish(pose)
        t_next += 0.01
        while (left := t_next - time.perf_counter()) > 0:
            ex.spin_once(timeout_sec=min(left, 0.002))
    end = time.monotonic() + 1.0
    while time.monotonic() < end and sent:
        ex.spin_once(timeout_sec=0.01)
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    frames = max(n - warmup, 0)
    out = {"connected": connected, "frames_per_car": frames, "cars": {}}
    for c, v in lat.items():
        a = np.array(v) * 1e3
        out["cars"][c] = {"answered": len(v),
                          "p50_ms": float(np.percentile(a, 50)) if len(a) else None,
                          "p99_ms": float(np.percentile(a, 99)) if len(a) else None}
    return out


@dataclass
class FleetRun:
    probe: dict
    # per process: its cars, return code, CPU share of a core while the probe ran, log
    estimators: list[tuple[list[str], int, float, str]]
    recorder_rc: int
    recorder_log: str
    bag: Path


def run_fleet(n_cars: int, processes: int, seconds: float, out_dir: Path,
              params_file: Path, base_env: dict[str, str], tag: int | None = None,
              node_args: tuple[str, ...] = ()) -> FleetRun:
    """The whole two-host run: estimators in "est", recorder and probe in "lab".
    node_args: more of the estimators' --ros-args (e.g. "-p", "max_input_lag_s:=0.0")."""
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = split_cars(n_cars, processes)
    all_cars = [c for g in groups for c in g]
    env = host_env(base_env)
    bin_dir = Path(sys.executable).parent
    bag = out_dir / "fleet.mcap"
    bag.unlink(missing_ok=True)  # the folder holds the last run; the recorder overwrites nothing
    with TwoHosts(**({} if tag is None else {"tag": tag})) as hosts:
        estimators = []
        for i, cars in enumerate(groups):
            log = open(out_dir / f"estimator_{i}.log", "w")
            args = [str(bin_dir / "estimator_node"), "--ros-args", "--params-file",
                    str(params_file), "-r", f"__node:=estimator_{i}",
                    "-p", f"cars:=[{', '.join(cars)}]", *node_args]
            estimators.append((cars, subprocess.Popen(hosts.command(hosts.est, args), env=env,
                                                      stdout=log, stderr=subprocess.STDOUT),
                               log))
        topics = [f"/{c}/{t}" for c in all_cars for t in ("state", "tyres")]
        rec_log = open(out_dir / "recorder.log", "w")
        recorder = subprocess.Popen(
            hosts.command(hosts.lab, [str(bin_dir / "recorder"), "--ros-args",
                                      "-p", f"output:={bag}",
                                      "-p", f"topics:=[{', '.join(topics)}]"]),
            env=env, stdout=rec_log, stderr=subprocess.STDOUT)
        cpu0 = [cpu_seconds(proc.pid) for _, proc, _ in estimators]
        t0 = time.monotonic()
        probe = subprocess.run(
            hosts.command(hosts.lab, [sys.executable, "-m", "orca_estimator.eval.fleet",
                                      "probe", "--cars", ",".join(all_cars),
                                      "--seconds", str(seconds), "--state-subscribers", "2"]),
            env=env, capture_output=True, text=True, timeout=seconds + 120)
        wall = time.monotonic() - t0
        results = []
        for (cars, proc, log), c0 in zip(estimators, cpu0):
            cpu = (cpu_seconds(proc.pid) - c0) / wall
            results.append((cars, _stop(proc), cpu, ""))
            log.close()
        rec_rc = _stop(recorder)
        rec_log.close()
    try:
        report = json.loads(probe.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        report = {"connected": False, "error": probe.stdout[-2000:] + probe.stderr[-2000:]}
    estimators_out = [(cars, rc, cpu, (out_dir / f"estimator_{i}.log").read_text())
                      for i, (cars, rc, cpu, _) in enumerate(results)]
    return FleetRun(report, estimators_out, rec_rc, (out_dir / "recorder.log").read_text(), bag)


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT, then SIGINT again, then SIGKILL (see test/ros_helpers.Process.stop), with the
    node's stack into its log just before the kill (SIGUSR1: runner.STACK_SIGNAL)."""
    for sig, wait in ((2, 5.0), (2, 2.0), (signal.SIGUSR1, 0.5), (9, 2.0)):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(wait)
    return proc.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_estimator.eval.fleet")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("probe", help="the lab host's camera/MPC stand-in; prints JSON")
    p.add_argument("--cars", required=True)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--state-subscribers", type=int, default=1)
    args = ap.parse_args(argv)
    print(json.dumps(lab_probe(args.cars.split(","), args.seconds, args.state_subscribers)),
          flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

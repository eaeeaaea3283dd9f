"""Bridge latency and sustained rates: a ROS command message to its bytes decoded at the
firmware simulator, over a real pty, and the IMU and wheel frame rates that reach ROS.

    python bench/bench_bridge.py [--seconds 10] [--rates 50 500]

The bridge sends the latest command at a fixed rate, so the latency is mostly the wait for the
next send tick: about half the period on average. Times are CLOCK_MONOTONIC in both processes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run(rate_hz: float, seconds: float, tmp: Path) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu, JointState

    from msg_adapters.command import joint_state_command
    from msg_adapters.time import from_sec

    bin_dir = Path(sys.executable).parent
    link, log = tmp / f"tty{int(rate_hz)}", tmp / f"fw{int(rate_hz)}.jsonl"
    fw = subprocess.Popen([str(bin_dir / "firmware_sim"), "--link", str(link), "--log",
                           str(log), "--imu-rate", "500", "--wheel-rate", "100"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    while not link.exists():
        time.sleep(0.02)
    br = subprocess.Popen([str(bin_dir / "bridge_node"), "--ros-args", "-p", f"port:={link}",
                           "-p", f"command_rate_hz:={rate_hz}"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    node = rclpy.create_node(f"bench_bridge_{int(rate_hz)}")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    pub = node.create_publisher(JointState, "command", 10)
    imu_n, wheel_n = [0], [0]
    node.create_subscription(Imu, "imu/data_raw", lambda m: imu_n.__setitem__(0, imu_n[0] + 1),
                             100)
    node.create_subscription(JointState, "wheel_speeds",
                             lambda m: wheel_n.__setitem__(0, wheel_n[0] + 1), 100)
    end = time.monotonic() + 15
    while time.monotonic() < end and (pub.get_subscription_count() == 0 or imu_n[0] < 50):
        ex.spin_once(timeout_sec=0.02)
    sent: dict[float, float] = {}
    imu0, wheel0, t0 = imu_n[0], wheel_n[0], time.monotonic()
    k = 0
    t_next = time.monotonic()
    while time.monotonic() - t0 < seconds:
        duty = round(0.1 + (k % 5000) * 1e-4, 4)
        sent[duty] = time.monotonic()
        pub.publish(joint_state_command(from_sec(time.time()), duty, 0.0))
        k += 1
        t_next += 0.01
        while time.monotonic() < t_next:
            ex.spin_once(timeout_sec=max(0.0, t_next - time.monotonic()))
    elapsed = time.monotonic() - t0
    imu_rate, wheel_rate = (imu_n[0] - imu0) / elapsed, (wheel_n[0] - wheel0) / elapsed
    time.sleep(0.3)
    for p in (br, fw):
        p.send_signal(signal.SIGINT)
        p.wait(10)
    ex.shutdown()
    node.destroy_node()
    first_seen: dict[float, float] = {}
    n_cmd = 0
    for line in log.read_text().splitlines():
        r = json.loads(line)
        if r["kind"] == "command" and r["armed"]:
            n_cmd += 1
            d = round(r["duty"], 4)
            if d in sent and d not in first_seen:
                first_seen[d] = r["t"]
    lat = np.array([first_seen[d] - sent[d] for d in first_seen]) * 1e3
    return {"rate": rate_hz, "published": len(sent), "delivered": len(lat),
            "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "cmd_hz": n_cmd / elapsed, "imu_hz": imu_rate, "wheel_hz": wheel_rate}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", type=float, nargs="*", default=[50.0, 500.0])
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_LOG_DIR", str(tmp / "ros_log"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 50 + 100))
    import rclpy

    rclpy.init()
    rows = [run(r, args.seconds, tmp) for r in args.rates]
    rclpy.shutdown()
    print(f"bridge over a pty, commands published at 100 Hz for {args.seconds:g} s, firmware "
          "IMU 500 Hz, wheels 100 Hz")
    print("| command send rate [Hz] | commands published | seen at firmware | latency p50 [ms] "
          "| p99 [ms] | commands at firmware [Hz] | IMU to ROS [Hz] | wheels to ROS [Hz] |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['rate']:g} | {r['published']} | {r['delivered']} | {r['p50']:.2f} | "
              f"{r['p99']:.2f} | {r['cmd_hz']:.1f} | {r['imu_hz']:.1f} | {r['wheel_hz']:.1f} |")


if __name__ == "__main__":
    main()

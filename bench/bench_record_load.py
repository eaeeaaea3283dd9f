"""Recorder load test: 10 topics at 100 Hz for 60 s through a real recorder process; counts
published against recorded, per topic.

    python bench/bench_record_load.py [--seconds 60] [--topics 10] [--rate 100]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--topics", type=int, default=10)
    ap.add_argument("--rate", type=float, default=100.0)
    args = ap.parse_args()
    tmp = tempfile.mkdtemp()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(tmp, "ros_log"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 50 + 150))
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from orca_estimator.bag import BagReader
    from orca_estimator.nodes.runner import make_executor

    names = [f"/load/topic{i}" for i in range(args.topics)]
    out = Path(tmp) / "load.mcap"
    rec = subprocess.Popen(
        [str(Path(sys.executable).parent / "recorder"), "--ros-args", "-p", f"output:={out}",
         "-p", f"topics:=[{', '.join(names)}]"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    node = rclpy.create_node("load_publisher")
    ex = make_executor()
    ex.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(Imu, n, qos) for n in names]
    end = time.monotonic() + 20
    while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs):
        ex.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    sent = [0] * len(pubs)
    ticks = int(args.seconds * args.rate)
    t_next = time.monotonic()
    late = 0
    for k in range(ticks):
        for i, p in enumerate(pubs):
            msg = Imu()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 10_000_000, 10**9)
            msg.linear_acceleration.x = float(k)
            p.publish(msg)
            sent[i] += 1
        t_next += 1.0 / args.rate
        left = t_next - time.monotonic()
        if left > 0:
            time.sleep(left)
        else:
            late += 1
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    output, _ = rec.communicate(timeout=20)
    counts: dict[str, int] = {}
    for m in BagReader(out).messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    printed = re.search(r"wrote (\d+) messages", output)
    print(f"recorder load test: {args.topics} topics x {args.rate:g} Hz x {args.seconds:g} s "
          f"(sensor_msgs/Imu, reliable); publisher ticks late: {late} of {ticks}")
    print("| topic | published | recorded | lost |")
    print("|---|---:|---:|---:|")
    for n, s in zip(names, sent):
        print(f"| {n} | {s} | {counts.get(n, 0)} | {s - counts.get(n, 0)} |")
    total_sent, total_rec = sum(sent), sum(counts.values())
    print(f"| all | {total_sent} | {total_rec} | {total_sent - total_rec} |")
    print(f"recorder reported: {printed.group(1) if printed else '?'} messages written")
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

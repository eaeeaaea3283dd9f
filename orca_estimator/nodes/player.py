"""`orca_play`: publish a bag's messages on their topics with the recorded timing, and /clock,
so that nodes with use_sim_time follow the bag's time.

    orca_play BAG [--rate 1.0] [--start-offset 0.0] [--loop] [--topics T ...] [--no-clock]
                  [--wait-subscribers S] [--ack-timeout 5.0] [--ros-args ...]

Messages go out raw (the recorded CDR bytes) in recorded order, each at
start + (log_time - first log_time - offset) / rate. /clock (rosgraph_msgs/Clock) carries the
recorded log time of the message about to be published, and ticks at 100 Hz in between. At
the end it waits (up to --ack-timeout) until the subscribers have acknowledged every message.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from orca_estimator.bag import BagError, BagReader
from orca_estimator.nodes.recorder import message_class


def _clock(ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
    return msg


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv
    ap = argparse.ArgumentParser(prog="orca_play", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    ap.add_argument("--start-offset", type=float, default=0.0, help="skip this many seconds")
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--topics", nargs="*", default=None, help="only these topics")
    ap.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    ap.add_argument("--wait-subscribers", type=float, default=0.0,
                    help="wait up to this many seconds for a subscriber on every topic")
    ap.add_argument("--ack-timeout", type=float, default=5.0,
                    help="at the end, wait up to this long for the subscribers to acknowledge "
                    "every message [s]")
    args = ap.parse_args(own)
    if args.rate <= 0:
        ap.error("--rate must be positive")
    try:
        reader = BagReader(args.bag)
        topics = reader.topics()
    except BagError as exc:
        print(f"orca_play: {exc}", file=sys.stderr)
        return 2
    if args.topics:
        missing = [t for t in args.topics if t not in topics]
        if missing:
            print(f"orca_play: not in the bag: {', '.join(missing)}; it has: "
                  f"{', '.join(sorted(topics))}", file=sys.stderr)
            return 2
        topics = {t: topics[t] for t in args.topics}

    rclpy.init(args=["--ros-args", *ros_args[1:]] if ros_args else None,
               signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node("orca_play")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {}
    for topic, msgtype in topics.items():
        try:
            pubs[topic] = node.create_publisher(message_class(msgtype), topic, qos)
        except (ImportError, AttributeError, ValueError):
            node.get_logger().warning(f"{topic}: type {msgtype} is not installed; skipped")
    clock_pub = None if args.no_clock else node.create_publisher(
        Clock, "/clock", QoSProfile(depth=10, durability=QoSDurabilityPolicy.VOLATILE))
    if args.wait_subscribers > 0:
        end = time.monotonic() + args.wait_subscribers
        while time.monotonic() < end and not stop and not all(
                p.get_subscription_count() > 0 for p in pubs.values()):
            time.sleep(0.02)
    published = 0
    offset_ns = int(args.start_offset * 1e9)
    try:
        while not stop:
            t_wall0 = time.monotonic()
            first = None
            last_clock = 0.0
            for msg in reader.messages(set(pubs)):
                if stop:
                    break
                if first is None:
                    first = msg.log_time_ns
                rel = msg.log_time_ns - first - offset_ns
                if rel < 0:
                    continue
                due = t_wall0 + rel * 1e-9 / args.rate
                while True:
                    now = time.monotonic()
                    if clock_pub is not None and now - last_clock >= 0.01:
                        bag_ns = first + offset_ns + int((now - t_wall0) * args.rate * 1e9)
                        clock_pub.publish(_clock(min(bag_ns, msg.log_time_ns)))
                        last_clock = now
                    if now >= due or stop:
                        break
                    time.sleep(min(due - now, 0.005))
                if clock_pub is not None:
                    clock_pub.publish(_clock(msg.log_time_ns))
                pubs[msg.topic].publish(msg.data)
                published += 1
            warning = reader.report.warning()
            if warning:
                node.get_logger().warning(warning)
            if not args.loop:
                break
    finally:
        print(f"orca_play: published {published} messages", flush=True)
        if not stop:
            _wait_acked(node, pubs.values(), args.ack_timeout)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _wait_acked(node, pubs, timeout_s: float) -> None:
    """Let the reliable writers deliver what they hold before the process goes: a subscriber
    that fell behind (a starved machine) would otherwise lose the messages not yet taken."""
    end = time.monotonic() + timeout_s
    late = [p.topic_name for p in pubs
            if not p.wait_for_all_acked(Duration(seconds=max(0.0, end - time.monotonic())))]
    if late:
        node.get_logger().warning(f"not acknowledged within {timeout_s:g} s by every "
                                  f"subscriber: {', '.join(late)}")


if __name__ == "__main__":
    raise SystemExit(main())

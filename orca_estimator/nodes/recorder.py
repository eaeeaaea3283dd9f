"""`recorder`: record topics to an MCAP bag in rosbag2's layout, from raw (serialized)
subscriptions, so nothing is deserialised.

    ros2 run orca_estimator recorder --ros-args -p output:=out/run.mcap
    ros2 run orca_estimator recorder --ros-args -p output:=out/run_bag -p folder:=true \
        -p "topics:=[/car1/camera/pose, /car1/command]"

Topics are subscribed as they appear (checked every `discovery_period_s`), reliable where every
publisher offers reliable, else best-effort. log_time is the receive time on the node's clock,
publish_time the header stamp where the type has one. SIGINT or SIGTERM closes the file (summary,
statistics, metadata.yaml) and prints how many messages were written.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from msg_adapters import cdr
from msg_adapters.qos import offered_qos
from orca_estimator.bag import BagWriter
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import clock_ns, fail, run

DEFAULT_TOPICS = ["camera/pose", "command", "state", "tyres", "imu/data_raw", "wheel_speeds",
                  "/diagnostics"]


def message_class(msgtype: str):
    """'pkg/msg/Type' -> the Python class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class Recorder(OrcaNode):
    def __init__(self) -> None:
        super().__init__("recorder")
        stamp = time.strftime("%Y%m%d_%H%M%S")
        self.declare_parameter("topics", DEFAULT_TOPICS, ParameterDescriptor(
            description="topics to record; relative names resolve in the node's namespace",
            read_only=True))
        self.declare_parameter("output", f"out/bags/orca_{stamp}.mcap", ParameterDescriptor(
            description="a .mcap file, or with folder:=true a bag folder", read_only=True))
        self.declare_parameter("folder", False, ParameterDescriptor(
            description="write a rosbag2 bag folder with metadata.yaml", read_only=True))
        self.declare_parameter("compression", "zstd", ParameterDescriptor(
            description="chunk compression: zstd, lz4 or none", read_only=True))
        self.declare_parameter("chunk_size_kib", 256, ParameterDescriptor(
            description="MCAP chunk size: a truncated file loses at most its last chunk",
            read_only=True))
        self.declare_parameter("chunk_max_age_s", 1.0, ParameterDescriptor(
            description="a chunk is written, and the file flushed, once its oldest message is "
                        "this old [s]: a recorder that is killed loses at most this much (0: "
                        "only when a chunk is full)", read_only=True))
        self.declare_parameter("discovery_period_s", 0.2, ParameterDescriptor(
            description="how often new topics are looked for [s]", read_only=True))
        output = Path(self.get_parameter("output").value)
        if self.get_parameter("folder").value and output.suffix == ".mcap":
            output = output.with_suffix("")
        if output.exists():  # as rosbag2 does: a recording is never written over
            raise SystemExit(f"recorder: {output} exists; choose another output (a recording "
                             "is never overwritten)")
        max_age = float(self.get_parameter("chunk_max_age_s").value)
        if not max_age >= 0.0:
            raise SystemExit(f"recorder: chunk_max_age_s must be >= 0 s, not {max_age}")
        self.writer = BagWriter(output, self.get_parameter("compression").value,
                                chunk_size=1024 * self.get_parameter("chunk_size_kib").value,
                                chunk_max_age_s=max_age)
        self.output = output
        self.wanted = [self.resolve_topic_name(t) for t in self.get_parameter("topics").value]
        self.subs: dict[str, object] = {}
        self._has_header: dict[str, bool] = {}
        self.now_ns = clock_ns(self)
        self._discovery = self.create_timer(self.get_parameter("discovery_period_s").value,
                                            self.discover)
        self.discover()
        self.failed: OSError | None = None
        if max_age > 0.0:  # a stream that stops still gets its last chunk onto the disk
            self.create_timer(max(0.05, 0.5 * max_age), self.flush_old_chunk)
        self.get_logger().info(f"recording {', '.join(self.wanted)} to {output}")

    def discover(self) -> None:
        known = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self.subs or topic not in known:
                continue
            msgtype = known[topic][0]
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().error(f"{topic}: type {msgtype} is not installed; not recorded")
                self.subs[topic] = None
                continue
            infos = self.get_publishers_info_by_topic(topic)
            reliable = bool(infos) and all(
                i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            self.writer.add_topic(topic, msgtype, [offered_qos(i.qos_profile) for i in infos])
            self._has_header[topic] = "header" in cls.get_fields_and_field_types()
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self.on_message(t, data), qos, raw=True)
            self.get_logger().info(f"recording {topic} ({msgtype}, "
                                   f"{'reliable' if reliable else 'best effort'})")
        if len(self.subs) == len(set(self.wanted)):  # every topic found: no more graph queries
            self._discovery.cancel()

    def on_message(self, topic: str, data: bytes) -> None:
        now = self.now_ns()
        stamp = None
        if self._has_header[topic]:
            try:
                stamp = cdr.stamp_ns(data)
            except cdr.CdrError:
                stamp = None
        if self.failed is not None:
            return
        try:
            self.writer.write(topic, data, now, stamp)
        except OSError as exc:
            self._fail(exc)

    def flush_old_chunk(self) -> None:
        if self.failed is not None:
            return
        try:
            self.writer.flush_old_chunk(self.now_ns())
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """A write failed (the disk is full, the drive gone): nothing more can be written
        after it, so the recorder stops, and says so, rather than crash or record a hole."""
        self.failed = exc
        fail(f"cannot write {self.output}: {exc.strerror or exc}; stopped after "
             f"{self.writer.message_count} messages (the file reads as a bag cut short after "
             "the last chunk written whole)")

    def close(self) -> None:
        if self.failed is None:
            try:
                self.writer.close()
                return
            except OSError as exc:  # the summary did not fit: the chunks before it stand
                self.failed = exc
                fail(f"cannot finish {self.output}: {exc.strerror or exc}")
        self.writer.abandon()


def main(args: list[str] | None = None) -> int:
    def close(node: Recorder) -> None:
        node.close()
        if node.failed is not None:  # run() has said why, and returns 1
            return
        counts = ", ".join(f"{t}: {n}" for t, n in node.writer.counts.items())
        print(f"recorder: wrote {node.writer.message_count} messages to {node.output} "
              f"({counts})", flush=True)

    return run(Recorder, args, close, "recorder")


if __name__ == "__main__":
    raise SystemExit(main())

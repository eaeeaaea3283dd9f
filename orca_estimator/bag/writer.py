"""Write MCAP files as rosbag2 (Jazzy) does: profile "ros2", schemas in ros2msg encoding with
the complete definition, cdr messages, zstd or lz4 chunks, summary and statistics on close;
optionally a bag folder with metadata.yaml."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import yaml
from mcap.writer import CompressionType

from orca_estimator.bag.lean_mcap import LeanWriter
from orca_estimator.bag.msgdef import full_definition, normalise
from orca_estimator.bag.qos import DEFAULT_OFFER, OfferedQos, offered_qos_yaml

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}


class BagWriter:
    """`path` ending in .mcap: a bare file; anything else: a bag folder with metadata.yaml
    and <folder>_0.mcap inside.

    chunk_max_age_s > 0: a chunk is also written, and the file flushed to the OS, once its
    oldest message is that old (at the next write, or at flush_old_chunk()): a process that is
    killed, or a file that is cut, then loses at most that much of the recording, however
    slowly the messages come. Not an fsync: a power cut may lose what the OS still holds."""

    def __init__(self, path: str | Path, compression: str = "zstd",
                 chunk_size: int = 1 << 20, chunk_max_age_s: float = 0.0) -> None:
        path = Path(path)
        self.folder = None if path.suffix == ".mcap" else path
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=False)
            self.file = self.folder / f"{self.folder.name}_0.mcap"
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.file = path
        self._stream = open(self.file, "wb")
        self._writer = LeanWriter(self._stream, chunk_size=chunk_size,
                                  compression=COMPRESSION[compression])
        self._writer.start(profile="ros2", library="orca_estimator")
        self._max_age_ns = int(chunk_max_age_s * 1e9)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._qos: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, offers: Sequence[OfferedQos] = (),
                  qos_yaml: str | None = None) -> None:
        """Register a topic (idempotent). msgtype like 'nav_msgs/msg/Odometry'. The QoS its
        publishers offered (offers; none known: a default ROS publisher's), or qos_yaml
        verbatim (copied from another bag), goes into offered_qos_profiles."""
        msgtype = normalise(msgtype)
        if topic in self._channels:
            if self._channels[topic][1] != msgtype:
                raise ValueError(f"topic {topic} is {self._channels[topic][1]}, not {msgtype}")
            return
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=full_definition(msgtype).encode())
        if qos_yaml is None:
            qos_yaml = offered_qos_yaml(list(offers) or [DEFAULT_OFFER])
        cid = self._writer.register_channel(topic=topic, message_encoding="cdr",
                                            schema_id=self._schemas[msgtype],
                                            metadata={"offered_qos_profiles": qos_yaml})
        self._channels[topic] = (cid, msgtype)
        self._qos[topic] = qos_yaml
        self.counts[topic] = 0

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        cid = self._channels[topic][0]
        self._writer.add_message(channel_id=cid, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns if publish_time_ns is None
                                 else publish_time_ns)
        self.counts[topic] += 1
        if self._max_age_ns > 0:
            self.flush_old_chunk(log_time_ns)
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if self.last_ns is None or log_time_ns > self.last_ns:
            self.last_ns = log_time_ns

    def flush_old_chunk(self, now_ns: int) -> bool:
        """Write the chunk being built, and flush the file, if its oldest message is
        chunk_max_age_s older than now_ns (the writer's log-time clock). Whether it did."""
        start = self._writer.open_chunk_start()
        if start is None or self._max_age_ns <= 0 or now_ns - start < self._max_age_ns:
            return False
        self._writer.flush()  # mcap's: finishes the chunk, writes it, flushes the stream
        return True

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def abandon(self) -> None:
        """Close the file as it is, without the summary (after a failed write: the disk is
        full). It reads as a bag cut short after the last chunk written whole."""
        if self.closed:
            return
        self.closed = True
        try:
            self._stream.close()
        except OSError:  # what it still buffered cannot be written either
            pass

    def close(self) -> None:
        if self.closed:
            return
        self._writer.finish()
        self._stream.close()
        self.closed = True
        if self.folder is not None:
            (self.folder / "metadata.yaml").write_text(self._metadata())

    def _metadata(self) -> str:
        start = self.first_ns or time.time_ns()
        duration = (self.last_ns or start) - start
        info = {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": topic, "type": msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": self._qos[topic],
                                    "type_description_hash": ""},
                 "message_count": self.counts[topic]}
                for topic, (_, msgtype) in self._channels.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file.name],
            "files": [{"path": self.file.name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": self.message_count}],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
        return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

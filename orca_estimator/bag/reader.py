"""Read MCAP bags (a bare .mcap, or a rosbag2 folder with metadata.yaml) record by record, so
that a truncated file yields every message before the damage, a damaged chunk costs only its own
messages, and the report says how much was lost."""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.stream_reader import StreamReader

from orca_estimator.bag.lean_mcap import DamagedChunk, data_records, next_chunk_start

# what a damaged or cut-short file raises in mcap's parsers and ours: each is a part that does
# not read, never the tool's crash (struct.error and OverflowError: a length or count hit)
UNREADABLE = (McapError, EOFError, OSError, ValueError, struct.error, OverflowError, MemoryError)


class BagError(RuntimeError):
    """A bag that cannot be read as asked: the message says what is wrong."""


@dataclass(slots=True)
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class ReadReport:
    files: int = 0
    messages: int = 0
    truncated: bool = False
    bytes_total: int = 0
    bytes_lost: int = 0  # at the end of a truncated file
    error: str = ""  # the last damage met
    chunks_damaged: int = 0  # skipped, the read went on after each
    bytes_damaged: int = 0

    @property
    def damaged(self) -> bool:
        return self.truncated or self.chunks_damaged > 0

    def warning(self) -> str | None:
        if not self.damaged:
            return None
        total = max(1, self.bytes_total)
        lost = []
        if self.chunks_damaged:
            lost.append(f"{self.chunks_damaged} damaged chunk(s) were skipped "
                        f"({self.bytes_damaged} bytes, {100.0 * self.bytes_damaged / total:.1f} %"
                        " of the file)")
        if self.truncated:
            lost.append(f"the last {self.bytes_lost} bytes "
                        f"({100.0 * self.bytes_lost / total:.1f} % of the file) were lost")
        return (f"bag is truncated or damaged ({self.error}): read {self.messages} messages; "
                + " and ".join(lost))


def mcap_files(path: str | Path) -> list[Path]:
    path = Path(path)
    if path.is_dir():
        meta = path / "metadata.yaml"
        if meta.is_file():
            info = yaml.safe_load(meta.read_text()).get("rosbag2_bagfile_information", {})
            storage = info.get("storage_identifier", "mcap")
            if storage != "mcap":
                raise BagError(f"{path}: storage '{storage}' is not supported, only mcap")
            files = [path / f for f in info.get("relative_file_paths", [])]
        else:
            files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"{path}: no .mcap file in the bag folder")
        return files
    if not path.is_file():
        raise BagError(f"{path}: no such bag file or folder")
    return [path]


class BagReader:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.files = mcap_files(path)
        self.report = ReadReport()

    def topics(self) -> dict[str, str]:
        """topic -> message type: from the summary, or by a scan where there is none (a
        truncated file)."""
        out: dict[str, str] = {}
        for f in self.files:
            with open(f, "rb") as stream:
                summary = None
                try:
                    summary = make_reader(stream).get_summary()
                except UNREADABLE:
                    pass
                if summary is not None:
                    for ch in summary.channels.values():
                        schema = summary.schemas.get(ch.schema_id)
                        out[ch.topic] = schema.name if schema else ""
                    continue
                stream.seek(0)
                schemas: dict[int, str] = {}
                try:
                    for rec in StreamReader(stream, emit_chunks=False).records:
                        if isinstance(rec, Schema):
                            schemas[rec.id] = rec.name
                        elif isinstance(rec, Channel):
                            out[rec.topic] = schemas.get(rec.schema_id, "")
                except UNREADABLE as exc:
                    if not out:
                        why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                        raise BagError(f"{f}: not a readable MCAP file ({why}), or damaged "
                                       "before its first complete chunk") from None
        return out

    def qos_profiles(self) -> dict[str, str]:
        """topic -> its offered_qos_profiles metadata (rosbag2's YAML), where the summary has
        the channel and the channel has it."""
        out: dict[str, str] = {}
        for f in self.files:
            with open(f, "rb") as stream:
                try:
                    summary = make_reader(stream).get_summary()
                except UNREADABLE:
                    continue
                for ch in (summary.channels.values() if summary else ()):
                    if "offered_qos_profiles" in ch.metadata:
                        out[ch.topic] = ch.metadata["offered_qos_profiles"]
        return out

    def message_count(self) -> int | None:
        """From the files' statistics records, where every file has one."""
        total = 0
        for f in self.files:
            with open(f, "rb") as stream:
                try:
                    summary = make_reader(stream).get_summary()
                except UNREADABLE:
                    return None
                if summary is None or summary.statistics is None:
                    return None
                total += summary.statistics.message_count
        return total

    def messages(self, topics: set[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order (the order they were recorded). After the iteration,
        self.report says how many were read and what was lost."""
        rep = self.report = ReadReport(files=len(self.files))
        for f in self.files:
            size = os.path.getsize(f)
            rep.bytes_total += size
            with open(f, "rb") as stream:
                yield from _file_messages(stream, size, topics, rep)


def _file_messages(stream, size: int, topics: set[str] | None, rep: ReadReport,
                   ) -> Iterator[BagMessage]:
    """One file's messages. A damaged chunk is skipped (lean_mcap.DamagedChunk); where a
    record's framing is lost, the read goes on at the next chunk of the summary's index, and
    without one (a truncated file) at the next record shaped as a chunk
    (lean_mcap.next_chunk_start)."""
    # the summary's channels, where it reads: a damaged chunk may hold the records that
    # define the channels of the chunks after it
    schemas, channels, chunk_starts = _summary_channels(stream)
    stream.seek(0)
    good, start, lost_from = 0, None, None  # lost_from: where a stretch being skipped began
    while True:
        try:
            for rec in data_records(stream, size, start):
                if lost_from is not None:  # reading again after a lost stretch
                    rep.chunks_damaged += 1
                    rep.bytes_damaged += start - lost_from
                    lost_from = None
                if type(rec) is tuple:  # a message (lean_mcap: a tuple)
                    ch = channels.get(rec[0])
                    if ch is not None and (topics is None or ch[0] in topics):
                        rep.messages += 1
                        yield BagMessage(ch[0], ch[1], rec[1], rec[2], rec[3])
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, DamagedChunk):
                    rep.chunks_damaged += 1
                    rep.bytes_damaged += rec.length
                    rep.error = f"McapError: {rec.error}"
                good = stream.tell()
            if lost_from is not None:
                rep.chunks_damaged += 1
                rep.bytes_damaged += start - lost_from
            return
        except UNREADABLE as exc:
            rep.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            lost_from = good if lost_from is None else lost_from
            after = good if start is None else max(good, start)
            if chunk_starts:
                start = next((o for o in chunk_starts if o > after), None)
            else:
                start = next_chunk_start(stream, size, after)
            if start is None:
                rep.truncated = True
                rep.bytes_lost += max(0, size - lost_from)
                return


def _summary_channels(stream) -> tuple[dict[int, str], dict[int, tuple[str, str]], list[int]]:
    """schema id -> name, channel id -> (topic, type) and the chunks' offsets, in order, from a
    file's summary; empty where it has none or it does not read (a truncated file)."""
    try:
        summary = make_reader(stream).get_summary()
    except UNREADABLE:
        return {}, {}, []
    if summary is None:
        return {}, {}, []
    schemas = {i: s.name for i, s in summary.schemas.items()}
    return (schemas, {i: (c.topic, schemas.get(c.schema_id, ""))
                      for i, c in summary.channels.items()},
            sorted(c.chunk_start_offset for c in summary.chunk_indexes))

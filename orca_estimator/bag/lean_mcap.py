"""The per-message paths of the mcap library (pinned: requirements.txt), without its per-field
calls. mcap's Writer.add_message builds a Message dataclass and packs each of its five fields
with a call of its own (about 6 us a message here), and its StreamReader parses every record of
a chunk, and every entry of every message index, the same way. The recorder and the replay
write and read four to seven messages per camera frame, so these paths are what a frame costs
in I/O.

- LeanWriter packs a message's record, and each chunk's message index, in one call, into the
  chunk mcap is building, and keeps its statistics as mcap's add_message does. Everything else
  (header, schemas, channels, compression, chunk indexes, summary) is mcap's, and the file is
  mcap's byte for byte (test_bags.py compares them).
- data_records reads a file's schemas, channels and messages, opening each chunk in one pass
  (chunk_messages, held to mcap's breakup_chunk) with its CRC checked, and skips the indexes
  and the summary unparsed. A chunk that is whole as a record but damaged inside is skipped
  (DamagedChunk), and the read goes on: one bad chunk costs its own messages only.
- next_chunk_start finds the next chunk record by its shape, where a record's length was hit
  and the file has no summary to say where the next chunk begins (a truncated recording).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, MessageIndex, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import Writer

try:
    import zstandard
except ImportError:  # pragma: no cover - mcap's zstd support is a dependency
    zstandard = None
try:
    import lz4.frame
except ImportError:  # pragma: no cover
    lz4 = None

# what a damaged chunk raises in the decompressors (a hit size field: Overflow- or MemoryError)
_DECOMPRESS_ERRORS = (RuntimeError, ValueError, OverflowError, MemoryError) + (
    (zstandard.ZstdError,) if zstandard else ())
MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX = 0x06, 0x07
_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log and publish time
_MESSAGE_FIELDS = struct.Struct("<HIQQ")
_MESSAGE_FIXED = 22  # channel (2) + sequence (4) + log time (8) + publish time (8)


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex, written in one pack instead of two calls per message."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.write(struct.pack(f"<BQHI{2 * n}Q", OP_MESSAGE_INDEX, 6 + 16 * n,
                                 self.channel_id, 16 * n,
                                 *[v for record in self.records for v in record]))


class LeanWriter(Writer):
    """mcap.writer.Writer whose add_message packs the record in one call. The chunk builder and
    statistics it updates are Writer's own (name-mangled, hence the spelled-out attributes).
    A Writer without them (an mcap other than the pinned one) keeps its own add_message."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._lean = all(hasattr(self, a) for a in (
            "_Writer__chunk_builder", "_Writer__statistics", "_Writer__chunk_size",
            "_Writer__finalize_chunk"))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        cb = self._Writer__chunk_builder if self._lean else None
        if cb is None:  # unchunked files, or another mcap: mcap's own path
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics
        if st.message_count == 0:
            st.message_start_time = st.message_end_time = log_time
        elif log_time < st.message_start_time:
            st.message_start_time = log_time
        elif log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0:
            cb.message_start_time = cb.message_end_time = log_time
        elif log_time < cb.message_start_time:
            cb.message_start_time = log_time
        elif log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _MessageIndex(channel_id, [])
        buf = cb.record_writer._buffer
        offset = buf.tell()
        index.records.append((log_time, offset))
        cb.num_messages += 1
        buf.write(_MESSAGE.pack(OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence,
                                log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:
            self._Writer__finalize_chunk()

    def open_chunk_start(self) -> int | None:
        """The earliest log time [ns] in the chunk being built, None where it is empty (or
        the file is unchunked, or another mcap's Writer)."""
        cb = self._Writer__chunk_builder if self._lean else None
        return cb.message_start_time if cb is not None and cb.num_messages else None


@dataclass(frozen=True, slots=True)
class DamagedChunk:
    """A chunk record whose length fits the file but whose contents do not read: it does not
    decompress, its CRC does not match, or a record inside it runs past its end."""

    offset: int  # of the chunk's record in the file
    length: int  # the record's bytes
    error: str


def data_records(stream: BinaryIO, size: int, start: int | None = None,
                 ) -> Iterator[tuple[int, int, int, bytes] | Schema | Channel | DamagedChunk]:
    """mcap's StreamReader(...).records for a reader of messages: schemas, channels and every
    message (as chunk_messages gives them), chunks opened in place with their CRCs checked;
    the other records (indexes, summary) are skipped unparsed, up to the footer and the closing
    magic. A damaged chunk is yielded as a DamagedChunk, and the read goes on after it (its
    record's length still frames the next record). A file that ends early or holds a record
    longer than what is left of it raises EOFError; a malformed record outside a chunk,
    McapError. start: the offset of a record to begin at (a chunk's, from the summary's index),
    instead of the file's magic."""
    if start is not None:
        stream.seek(start)
    elif stream.read(8) != MAGIC:
        raise McapError("not an MCAP file (no magic)")
    read, head = stream.read, _HEAD.unpack
    while True:
        h = read(9)
        if len(h) < 9:
            raise EOFError("the file ends inside a record header")
        op, length = head(h)
        if length > size - stream.tell():
            raise EOFError(f"a record of {length} bytes runs past the end of the file")
        if op == OP_CHUNK:
            offset, body = stream.tell() - 9, read(length)
            try:
                yield from chunk_messages(_parsed(Chunk, body), True)
            except McapError as exc:
                yield DamagedChunk(offset, 9 + length, str(exc))
        elif op == OP_MESSAGE:
            body = read(length)
            if length < _MESSAGE_FIXED:
                raise McapError(f"message record of {length} bytes is too short")
            channel_id, _, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(body)
            yield channel_id, log_time, publish_time, body[_MESSAGE_FIXED:]
        elif op in (OP_SCHEMA, OP_CHANNEL):
            yield _parsed(Schema if op == OP_SCHEMA else Channel, read(length))
        elif op == OP_FOOTER:
            stream.seek(length, 1)
            if read(8) != MAGIC:
                raise EOFError("the file ends without its closing magic")
            return
        else:
            stream.seek(length, 1)


# a chunk record's head: opcode, length, start and end time, uncompressed size and CRC, and the
# compression's name length; then the name, and the records' length
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_COMPRESSIONS = (b"", b"lz4", b"zstd")  # what mcap writes
_SCAN_BLOCK = 1 << 20


def next_chunk_start(stream: BinaryIO, size: int, after: int) -> int | None:
    """The offset of the first record after `after` that has a chunk record's shape: its opcode,
    a length that fits the file, start time <= end time, a compression mcap writes, and a
    records length that fills the record exactly. Compressed bytes pass all five by chance
    about once in 2^60 candidates; data_records then checks the chunk's CRC. None if there is
    none. Leaves the stream's position where it was."""
    here, pos = stream.tell(), after + 1
    try:
        while pos < size:
            stream.seek(pos)
            block = stream.read(_SCAN_BLOCK + _CHUNK_HEAD.size + 12)
            i = block.find(b"\x06")
            while 0 <= i < min(len(block), _SCAN_BLOCK):
                if _is_chunk_head(block, i, size - pos - i):
                    return pos + i
                i = block.find(b"\x06", i + 1)
            pos += _SCAN_BLOCK
        return None
    finally:
        stream.seek(here)


def _is_chunk_head(b: bytes, i: int, left: int) -> bool:
    """Whether b[i:] starts a plausible chunk record in a file with `left` bytes from i."""
    if i + _CHUNK_HEAD.size + 12 > len(b):
        return False
    _, length, t0, t1, _, _, n = _CHUNK_HEAD.unpack_from(b, i)
    if length > left - 9 or t0 > t1 or n > 4:
        return False
    j = i + _CHUNK_HEAD.size
    if b[j:j + n] not in _COMPRESSIONS:
        return False
    (records,) = struct.unpack_from("<Q", b, j + n)
    return records == length - (_CHUNK_HEAD.size - 9 + n + 8)


def chunk_messages(chunk: Chunk, validate_crc: bool = False,
                   ) -> Iterator[tuple[int, int, int, bytes] | Schema | Channel]:
    """A chunk's records in order: each message as (channel id, log time, publish time, data),
    schemas and channels as mcap's records. A record that runs past the chunk's end raises
    McapError, as a damaged chunk does in mcap's reader."""
    try:
        if chunk.compression == "zstd" and zstandard is not None:
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == "lz4" and lz4 is not None:
            data = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "":
            data = chunk.data
        else:  # mcap's own error for a compression it lacks
            get_chunk_data_stream(chunk, validate_crc)
            return
    except _DECOMPRESS_ERRORS as exc:
        raise McapError(f"chunk does not decompress ({chunk.compression}: {exc})") from None
    if validate_crc and chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch: the chunk is damaged")
    n, off = len(data), 0
    head, fields = _HEAD.unpack_from, _MESSAGE_FIELDS.unpack_from
    while off < n:
        if off + 9 > n:
            raise McapError(f"chunk record header cut off at byte {off} of {n}")
        op, length = head(data, off)
        start, off = off + 9, off + 9 + length
        if off > n:
            raise McapError(f"chunk record of {length} bytes runs past the chunk's end")
        if op == OP_MESSAGE:
            if length < _MESSAGE_FIXED:
                raise McapError(f"message record of {length} bytes is too short")
            channel_id, _, log_time, publish_time = fields(data, start)
            yield channel_id, log_time, publish_time, data[start + _MESSAGE_FIXED:off]
        elif op in (OP_SCHEMA, OP_CHANNEL):
            yield _parsed(Schema if op == OP_SCHEMA else Channel, data[start:off])


def _parsed(record: type[Chunk] | type[Schema] | type[Channel], body: bytes):
    """mcap's own parse of a record's body; a malformed one raises McapError."""
    try:
        return record.read(ReadDataStream(BytesIO(body)))
    except (struct.error, EOFError, ValueError, OverflowError) as exc:  # a length hit
        raise McapError(f"malformed {record.__name__} record ({exc})") from None

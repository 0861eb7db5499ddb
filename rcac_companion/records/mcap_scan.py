"""Read every complete record of an MCAP file from the front: recovery of unfinished files.

Format: MCAP (https://mcap.dev/spec), any profile, chunked or not, zstd / lz4 / uncompressed.

``mcap.reader.make_reader`` reads the footer first, so it fails on a file whose writer died or
that was cut. :func:`scan_mcap` reads records from the front instead, with
:class:`mcap.stream_reader.StreamReader` (chunks whole, message indexes left unparsed),
decompresses and checks (CRC) each chunk, takes the messages of the topics asked for through
the chunk's message indexes (walking the chunk record by record when they are missing or do
not match it), and stops at the first incomplete or undecodable record: every complete chunk
before it is recovered, and :func:`recovery_of` says how much was read, the time span, and
what was lost (exactly, from the summary's statistics, when the file is complete). A chunk
with a bad CRC is skipped and counted, and the scan goes on. Finished files take the same
path, so there is one reader for both.

Also here: :class:`JsonDecoderFactory`, the JSON decoder the ``mcap`` library lacks, for
``make_reader(f, decoder_factories=[JsonDecoderFactory()]).iter_decoded_messages()``.

Not covered: records after a damaged stretch of the file (the scan stops at the first bad
record outside a chunk), files split over several parts, decoding (the scan keeps raw bytes).
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader

from rcac_companion.records.flight_log import MCAP_MAGIC, FlightLogError, Recovery

_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length
_CHANNEL_ID = struct.Struct("<H")     # a message's first field
_LOG_TIME = struct.Struct("<Q")       # after channel id (2 bytes) and sequence (4 bytes)


class JsonDecoderFactory(DecoderFactory):
    """Decodes ``json`` messages with :func:`json.loads` (for ``mcap.reader`` users)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        return json.loads if message_encoding == "json" else None


@dataclass(frozen=True)
class _RawIndex:
    """A message-index record left unparsed: its channel and (log time, offset) pairs as
    little-endian uint64 bytes."""

    channel_id: int
    entries: bytes


class _ScanReader(StreamReader):
    """A StreamReader that hands message-index records over unparsed (mcap parses them entry
    by entry in Python, which costs as much as the messages)."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            body = self._stream.read(length)
            return _RawIndex(_CHANNEL_ID.unpack_from(body)[0], body[6:])
        return super()._read_record(opcode, length)


@dataclass
class McapScan:
    """What a scan found: channels, the raw messages of the ``topics`` asked for, metadata,
    attachments, and how much was read. A topic of ``redundant`` is not kept when the file
    has the channel it maps to (the same data elsewhere), nor ever when it maps to None.

    A chunk is taken when the record after its message indexes arrives: with indexes, its
    messages are located from them (the records between indexed messages, such as channel
    definitions, are walked); without, the whole chunk is walked record by record."""

    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    header: Header | None = None
    statistics: Statistics | None = None
    complete: bool = False
    chunks: int = 0
    corrupt_chunks: int = 0
    message_count: int = 0
    first_log_time: int | None = None
    last_log_time: int | None = None
    bytes_read: int = 0
    file_size: int = 0
    stop_reason: str = ""
    pending: Chunk | None = None
    pending_indexes: list[_RawIndex] = field(default_factory=list)
    topics: Collection[str] = ()
    redundant: Mapping[str, str | None] = field(default_factory=dict)

    def add_message(self, channel_id: int, log_time: int, data: bytes) -> None:
        """A message outside any chunk (unchunked files)."""
        self.message_count += 1
        self._span(log_time, log_time)
        target = self._target(channel_id)
        if target is not None:
            target.append((log_time, data))

    def _span(self, first: int, last: int) -> None:
        if self.first_log_time is None or first < self.first_log_time:
            self.first_log_time = first
        if self.last_log_time is None or last > self.last_log_time:
            self.last_log_time = last

    def _target(self, channel_id: int) -> list | None:
        """The message list of a channel of an asked-for topic with JSON messages, else
        None."""
        channel = self.channels.get(channel_id)
        if channel is None or channel.topic not in self.topics:
            return None
        if channel.message_encoding != "json":
            return None
        if channel.topic in self.redundant:
            source = self.redundant[channel.topic]
            if source is None or any(c.topic == source for c in self.channels.values()):
                return None
        return self.messages.setdefault(channel.topic, [])

    def add_chunk(self, chunk: Chunk) -> None:
        self.take_pending()
        self.pending = chunk

    def add_index(self, index: _RawIndex) -> None:
        if self.pending is not None:
            self.pending_indexes.append(index)

    def take_pending(self) -> None:
        """Decompress, check and take the chunk read last, with its message indexes."""
        chunk, indexes = self.pending, self.pending_indexes
        self.pending, self.pending_indexes = None, []
        if chunk is None:
            return
        try:
            data = _decompress(chunk)
        except Exception:  # any codec error (zstd, lz4, mcap) means a damaged chunk
            self.corrupt_chunks += 1
            return
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            self.corrupt_chunks += 1
            return
        self.chunks += 1
        if not (indexes and self._take_indexed(data, indexes)):
            self._walk(data)
        self._span(chunk.message_start_time, chunk.message_end_time)

    def _take_indexed(self, data: bytes, indexes: list[_RawIndex]) -> bool:
        """Take a chunk's messages through its indexes; False (nothing taken) if the indexes
        do not describe the chunk's message records exactly."""
        entries = {}
        for index in indexes:
            if len(index.entries) % 16:
                return False
            entries[index.channel_id] = np.frombuffer(index.entries, dtype="<u8").reshape(-1, 2)
        offsets = np.sort(np.concatenate([e[:, 1] for e in entries.values()])).astype(np.int64)
        end = len(data)
        if not offsets.size or offsets[-1] + 9 > end:
            return False
        raw = np.frombuffer(data, dtype=np.uint8)
        lengths = raw[offsets[:, None] + np.arange(1, 9)].copy().view("<u8").ravel()
        stops = offsets + 9 + lengths.astype(np.int64)
        if np.any(raw[offsets] != Opcode.MESSAGE) or np.any(stops[:-1] > offsets[1:]) or (
                stops[-1] > end):
            return False
        gaps = zip(np.concatenate(([0], stops)).tolist(), np.append(offsets, end).tolist())
        for a, b in gaps:  # definitions (and anything unindexed) between messages
            if b > a:
                self._walk(data[a:b])
        self.message_count += int(offsets.size)
        unpack_record = _RECORD_HEADER.unpack_from
        for channel_id, e in entries.items():
            target = self._target(channel_id)
            if target is None:
                continue
            for log_time, off in e.tolist():
                length = unpack_record(data, off)[1]
                target.append((log_time, data[off + 31:off + 9 + length]))
        return True

    def _walk(self, data: bytes) -> int:
        """Take the records of a decompressed chunk; returns the number of messages."""
        off, end, count = 0, len(data), 0
        unpack_record, unpack_channel = _RECORD_HEADER.unpack_from, _CHANNEL_ID.unpack_from
        unpack_time = _LOG_TIME.unpack_from
        targets: dict[int, list | None] = {}
        while off + 9 <= end:
            opcode, length = unpack_record(data, off)
            off += 9
            if off + length > end:
                break
            if opcode == Opcode.MESSAGE:
                count += 1
                channel_id = unpack_channel(data, off)[0]
                if channel_id not in targets:
                    targets[channel_id] = self._target(channel_id)
                target = targets[channel_id]
                if target is not None:
                    target.append((unpack_time(data, off + 6)[0], data[off + 22:off + length]))
            elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                self.add_definition(_read_definition(opcode, data[off:off + length]))
                targets.clear()
            off += length
        self.message_count += count
        return count

    def add_definition(self, record) -> None:
        if isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Schema):
            self.schemas[record.id] = record


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise McapError(f"unsupported compression {chunk.compression!r}")


def _read_definition(opcode: int, body: bytes):
    from io import BytesIO

    from mcap.data_stream import ReadDataStream

    stream = ReadDataStream(BytesIO(body))
    return Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)


def scan_mcap(path: Path, topics: Collection[str],
              redundant: Mapping[str, str | None] | None = None) -> McapScan:
    """Read every complete record of an MCAP file from the front (see the module docstring),
    keeping the raw JSON messages of ``topics`` (see :class:`McapScan` for ``redundant``).

    Raises:
        FlightLogError: not an MCAP file, or unreadable.
    """
    path = Path(path)
    scan = McapScan(topics=frozenset(topics), redundant=dict(redundant or {}))
    try:
        scan.file_size = path.stat().st_size
        f = path.open("rb")
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    with f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise FlightLogError(f"{path}: not an MCAP file")
        f.seek(0)
        records = _ScanReader(f, emit_chunks=True,
                              record_size_limit=max(scan.file_size, 1)).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, struct.error, ValueError, UnicodeDecodeError, EOFError) as exc:
                scan.stop_reason = _stop_reason(exc)
                break
            scan.bytes_read = f.tell()
            _take(scan, record)
        scan.take_pending()
    return scan


def _stop_reason(exc: Exception) -> str:
    if type(exc).__name__ == "EndOfFile":
        return "the file ends inside a record"
    return f"unreadable record ({type(exc).__name__}: {exc})"[:160]


def _take(scan: McapScan, record) -> None:
    if isinstance(record, _RawIndex):
        scan.add_index(record)
        return
    if isinstance(record, Chunk):
        scan.add_chunk(record)
        return
    scan.take_pending()
    if isinstance(record, Message):
        scan.add_message(record.channel_id, record.log_time, record.data)
    elif isinstance(record, Channel | Schema):
        scan.add_definition(record)
    elif isinstance(record, Metadata):
        scan.metadata[record.name] = dict(record.metadata)
    elif isinstance(record, Attachment):
        scan.attachments.append(record)
    elif isinstance(record, Statistics):
        scan.statistics = record
    elif isinstance(record, Header):
        scan.header = record
    elif isinstance(record, Footer):
        scan.complete = True


def recovery_of(scan: McapScan, start_time_ns: int | None) -> Recovery:
    """How much of the file a scan read, with a one-line note."""
    origin = start_time_ns if start_time_ns is not None else (scan.first_log_time or 0)
    span = None
    if scan.first_log_time is not None:
        span = ((scan.first_log_time - origin) / 1e9, (scan.last_log_time - origin) / 1e9)
    lost = None
    if scan.complete and scan.statistics is not None:
        lost = max(0, scan.statistics.message_count - scan.message_count)
    bytes_lost = max(0, scan.file_size - scan.bytes_read)
    if scan.complete:
        note = (f"complete file: {scan.message_count} messages in {scan.chunks} chunks"
                + (f", {lost} lost" if lost else "")
                + (f", {scan.corrupt_chunks} corrupt chunks skipped" if scan.corrupt_chunks
                   else ""))
    else:
        when = f" ({span[0]:.2f}-{span[1]:.2f} s)" if span else ""
        note = (f"unfinished file (no summary): recovered {scan.chunks} complete chunks, "
                f"{scan.message_count} messages{when}; the last {bytes_lost} bytes are lost"
                f" ({scan.stop_reason or 'no footer'})")
        if scan.corrupt_chunks:
            note += f"; {scan.corrupt_chunks} corrupt chunks skipped"
    return Recovery(complete=scan.complete, chunks=scan.chunks,
                    corrupt_chunks=scan.corrupt_chunks, messages=scan.message_count,
                    messages_lost=lost, bytes_read=scan.bytes_read, bytes_lost=bytes_lost,
                    span_s=span, note=note)

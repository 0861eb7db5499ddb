"""MAVLink's log protocol as PX4 v1.15 answers it (``src/modules/mavlink/mavlink_log_handler.cpp``
of the v1.15 release: the ``LogListHelper`` version), over the simulated vehicle's logs.

One :class:`LogServer` per link (PX4 has one handler per MAVLink instance), all serving the
:class:`sim.flight_logger.FlightLogger`'s folder. Messages are answered whatever their
target (PX4's receiver hands every LOG_* message to the handler).

- **LOG_REQUEST_LIST** (start, end): a snapshot of the logs is taken (each file's size and
  modification time, ``time_utc``) when there is none, or when ``end - start`` is more than
  the snapshot's count (a new listing; MAVSDK always asks 0..0xffff, so every listing is
  fresh); otherwise the old snapshot is listed again (PX4's re-request after a loss). The
  range is clamped to the logs there are, and one LOG_ENTRY (id, num_logs, last_log_num =
  the clamped end, time_utc, size) is sent per log from start to end. With no log at all,
  one LOG_ENTRY with num_logs 0 (id 0, size 0, time 0), as PX4 sends. The log being written
  is listed with its size so far (the real v1.15.2 capture: id 0, num_logs 1, 9.2 MB while
  flying; 21.3 MB after landing).
- **LOG_REQUEST_DATA** (id, ofs, count): ignored without a snapshot (no list asked, or ended)
  or for an id not in it; otherwise LOG_DATA of up to 90 bytes each (id, ofs, count, data
  zero-padded) from ``ofs`` for ``min(count, size - ofs)`` bytes, size as listed (a file
  still growing is served up to its listed size); a short read ends the run. An offset at or
  past the end, or a count of 0, is answered with one LOG_DATA of count 0 at that offset.
  A new request replaces the one running.
- **LOG_REQUEST_END**: the snapshot is dropped (a data request after it is ignored until the
  next list). **LOG_ERASE**: the snapshot is dropped and every log deleted (the one being
  written too: its file is unlinked, as on PX4, and what is written after is lost).

Sending: at most :data:`BYTES_PER_FRAME` of LOG_ENTRY / LOG_DATA payload per link at a time,
first as soon as the request is handled, then each vehicle frame (PX4 sends as much as its
transmit buffer takes, up to 256 KiB a loop of its MAVLink thread; MAVSDK 4 asks 11,520
bytes, 128 LOG_DATA, at a time, so a request is answered whole at once). Measured with
MAVSDK 4.1 over UDP loopback: about 1 MB/s (``benchmarks/bench_sim_log.py``), MAVSDK's
round trip per 11,520-byte request being most of it.

Truncated requests: MAVLink 2 drops trailing zero bytes of a payload and the receiver puts
them back as zeros (PX4's decoder and pymavlink's alike), so a request cut short reads as
its fields with zeros after the cut (a LOG_REQUEST_DATA without its count asks 0 bytes).
Garbled ones fail their CRC and never reach the handler.

Departure: a LOG_REQUEST_LIST whose start is past its end on an old snapshot lists the one
entry at start; PX4 v1.15 counts up from start until it wraps around to end (a few billion
entries).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import development as mavlink

from sim.flight_logger import FlightLogger

DATA_LEN = 90  # LOG_DATA payload bytes (MAVLINK_MSG_LOG_DATA_FIELD_DATA_LEN)
ENTRY_LEN = 14  # LOG_ENTRY payload bytes
BYTES_PER_FRAME = 64 * 1024
IDLE, LISTING, SENDING = "idle", "listing", "sending"
LOG_MESSAGES = ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE")


@dataclass(frozen=True)
class _Entry:
    time_utc: int
    size: int
    path: Path


class _Snapshot:
    """PX4's LogListHelper: the logs as they were when listed, and the transfer state."""

    def __init__(self, logger: FlightLogger) -> None:
        self.entries: list[_Entry] = []
        for f in logger.listed():
            try:
                st = os.stat(f.path)
            except OSError:
                continue
            self.entries.append(_Entry(int(st.st_mtime), int(st.st_size), f.path))
        self.status = IDLE
        self.next_entry = self.last_entry = 0
        self.current = 0xFFFF  # the log open for sending
        self.current_size = 0
        self.file = None
        self.offset = self.remaining = 0

    @property
    def count(self) -> int:
        return len(self.entries)

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None


class LogServer:
    """The log protocol on one link (module docstring).

    :meth:`handle` takes a LOG_* message; :meth:`pending` gives the replies due this frame.
    """

    def __init__(self, logger: FlightLogger, bytes_per_frame: int = BYTES_PER_FRAME) -> None:
        self.logger = logger
        self.bytes_per_frame = bytes_per_frame
        self.snapshot: _Snapshot | None = None
        self.bytes_sent = 0

    # ------------------------------------------------------------------ requests
    def handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            self._request_list(int(msg.start), int(msg.end))
        elif kind == "LOG_REQUEST_DATA":
            self._request_data(int(msg.id), int(msg.ofs), int(msg.count))
        elif kind == "LOG_REQUEST_END":
            self._drop()
        elif kind == "LOG_ERASE":
            self._drop()
            self._erase()

    def _drop(self) -> None:
        if self.snapshot is not None:
            self.snapshot.close()
        self.snapshot = None

    def _request_list(self, start: int, end: int) -> None:
        s = self.snapshot
        if s is not None:
            s.status = IDLE
            if end - start > s.count:
                self._drop()
                s = None
        if s is None:
            s = self.snapshot = _Snapshot(self.logger)
        if s.count:
            s.next_entry = start if start < s.count else s.count - 1
            s.last_entry = end if end < s.count else s.count - 1
        s.status = LISTING

    def _request_data(self, log_id: int, ofs: int, count: int) -> None:
        s = self.snapshot
        if s is None or log_id >= s.count:
            return
        s.status = IDLE
        if s.current != log_id:
            s.close()
            s.current = log_id
            entry = s.entries[log_id]
            s.current_size = entry.size
            try:
                s.file = open(entry.path, "rb")  # noqa: SIM115 - kept open across requests
            except OSError:
                s.file = None  # PX4: open fails, reads give 0 bytes
        s.offset = ofs
        s.remaining = 0 if ofs >= s.current_size else s.current_size - ofs
        s.remaining = min(s.remaining, count)
        s.status = SENDING

    def _erase(self) -> None:
        root = self.logger.log_dir
        if not root.is_dir():
            return
        for p in root.iterdir():
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)

    # ------------------------------------------------------------------ replies
    def pending(self) -> list:
        """The LOG_ENTRY / LOG_DATA messages to send this frame."""
        s = self.snapshot
        if s is None or s.status == IDLE:
            return []
        out = []
        budget = self.bytes_per_frame
        while s.status == LISTING and budget > 0:
            out.append(self._entry(s))
            budget -= ENTRY_LEN
            self.bytes_sent += ENTRY_LEN
        if s.status == SENDING and budget > 0:
            out.extend(self._data(s, budget))
        return out

    def _entry(self, s: _Snapshot):
        i = s.next_entry
        e = s.entries[i] if i < s.count else None
        msg = mavlink.MAVLink_log_entry_message(i, s.count, s.last_entry,
                                                e.time_utc if e else 0, e.size if e else 0)
        if s.next_entry >= s.last_entry:  # done (start past end: this one entry only)
            s.status = IDLE
        else:
            s.next_entry += 1
        return msg

    def _data(self, s: _Snapshot, budget: int) -> list:
        want = min(s.remaining, max(DATA_LEN, budget - budget % DATA_LEN))
        block = b""
        if want > 0 and s.file is not None:
            try:
                s.file.seek(s.offset)
                block = s.file.read(want)
            except OSError:
                block = b""
        out = []
        pos = 0
        while True:
            chunk = block[pos:pos + DATA_LEN]
            n = len(chunk)
            out.append(mavlink.MAVLink_log_data_message(
                s.current, s.offset, n, list(chunk.ljust(DATA_LEN, b"\0"))))
            self.bytes_sent += DATA_LEN
            s.offset += n
            s.remaining -= n
            pos += n
            if n < DATA_LEN or s.remaining <= 0:
                s.status = IDLE
                break
            if pos >= len(block):  # the frame's budget is used; go on next frame
                break
        return out

"""One MAVLink link of the simulated vehicle: a UDP socket as PX4 SITL opens it, with faults.

PX4 SITL opens one UDP socket per link, bound to a local port, and sends to a remote port on
127.0.0.1; when a packet arrives from another address it answers there instead (the
partner is whoever talked last). Instance N shifts the ports by N (here every port, the
ground-station one included, so that tests can run several vehicles side by side; PX4 keeps
14550 for every instance).

| link | PX4 local port | PX4 sends to | PX4 stream mode |
|---|---|---|---|
| ``gcs`` (ground station) | 18570 + N | 14550 + N | normal |
| ``api`` (offboard / MAVSDK) | 14580 + N | 14540 + N | onboard |

Faults, on vehicle time so that they scale with the speed factor: packet loss (each packet in
either direction dropped with a probability, seeded), latency (each packet in either direction
held back that long), and a cut (from a time, for a duration or for good, nothing passes).
"""

from __future__ import annotations

import heapq
import math
import socket
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

GCS_REMOTE_PORT, GCS_LOCAL_PORT = 14550, 18570
API_REMOTE_PORT, API_LOCAL_PORT = 14540, 14580


@dataclass(frozen=True)
class LinkFaults:
    """Faults of a link, in vehicle time.

    Attributes:
        packet_loss: probability that a packet (either direction) is dropped, in [0, 1).
        latency_s: one-way delay added to every packet (either direction) [s].
        cut_at_s: vehicle time at which the link goes silent both ways [s] (None: never).
        cut_for_s: how long it stays cut [s] (inf: for good).
    """

    packet_loss: float = 0.0
    latency_s: float = 0.0
    cut_at_s: float | None = None
    cut_for_s: float = math.inf

    def __post_init__(self) -> None:
        if not 0.0 <= self.packet_loss < 1.0:
            raise ValueError(f"packet_loss must be in [0, 1), got {self.packet_loss!r}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ValueError(f"latency_s must be >= 0, got {self.latency_s!r}")
        if self.cut_at_s is not None and not self.cut_at_s >= 0.0:
            raise ValueError(f"cut_at_s must be >= 0, got {self.cut_at_s!r}")
        if not self.cut_for_s > 0.0:
            raise ValueError(f"cut_for_s must be positive, got {self.cut_for_s!r}")

    def cut(self, t: float) -> bool:
        return self.cut_at_s is not None and self.cut_at_s <= t < self.cut_at_s + self.cut_for_s


class Link:
    """A UDP MAVLink link (MAVLink 2, PX4's development dialect).

    Args:
        name: ``"gcs"`` or ``"api"``.
        bind: (address, port) to bind.
        remote: (address, port) to send to until someone else talks to us.
        faults: fault profile; rng: generator for packet loss.
        system_id, component_id: ours (PX4: 1, 1).
    """

    def __init__(self, name: str, bind: tuple[str, int], remote: tuple[str, int],
                 faults: LinkFaults, rng: np.random.Generator, system_id: int = 1,
                 component_id: int = 1) -> None:
        self.name = name
        self.faults, self.rng = faults, rng
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"cannot bind the {name} link to {bind[0]}:{bind[1]} "
                          f"({exc.strerror}): is another vehicle or PX4 SITL running? "
                          "Try another --instance") from None
        self.sock.setblocking(False)
        self.remote = remote
        self.mav = mavlink.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.now = 0.0  # vehicle time, set by the owner before sending
        self._outgoing: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._incoming: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._seq = 0
        self.sent = self.dropped_out = self.received = self.dropped_in = 0

    # pymavlink calls write() with each packed message
    def write(self, buf: bytes) -> None:
        if self.faults.cut(self.now) or self._lost():
            self.dropped_out += 1
            return
        if self.faults.latency_s > 0.0:
            self._seq += 1
            heapq.heappush(self._outgoing, (self.now + self.faults.latency_s, self._seq,
                                            bytes(buf), self.remote))
            return
        self._sendto(buf, self.remote)

    def send(self, msg) -> None:
        """Pack and send a pymavlink message object."""
        self.mav.send(msg)

    def _sendto(self, buf: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(buf, addr)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError, OSError):
            self.dropped_out += 1  # nobody listening, or the buffer is full: as UDP does

    def _lost(self) -> bool:
        return self.faults.packet_loss > 0.0 and self.rng.random() < self.faults.packet_loss

    def poll(self) -> list:
        """Read every waiting datagram; return the MAVLink messages due by now (after
        faults), in order. The sender of the last datagram becomes the remote."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self.faults.cut(self.now) or self._lost():
                self.dropped_in += 1
                continue
            self._seq += 1
            heapq.heappush(self._incoming, (self.now + self.faults.latency_s, self._seq, data,
                                            addr))
        out = []
        while self._incoming and self._incoming[0][0] <= self.now:
            _, _, data, addr = heapq.heappop(self._incoming)
            self.remote = addr
            msgs = self.mav.parse_buffer(data) or []
            self.received += len(msgs)
            out.extend(msgs)
        return out

    def flush(self) -> None:
        """Send the delayed packets that are due."""
        while self._outgoing and self._outgoing[0][0] <= self.now:
            _, _, buf, addr = heapq.heappop(self._outgoing)
            self._sendto(buf, addr)

    def close(self) -> None:
        self.sock.close()

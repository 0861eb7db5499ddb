"""One flight in memory: what the MCAP and ULog readers produce and the metrics, replay, report
and plots consume.

Frames and units are PX4's: world NED [m], body FRD, quaternions (w, x, y, z) body -> NED,
angles [rad], time ``t`` [s] from the log's own origin (MCAP: the recorder's start, in vehicle
time; ULog: the log's first timestamp). The estimate's samples set the main time base; every
setpoint is put on it by a zero-order hold (:func:`hold`): the latest setpoint at or before
each sample, never interpolated, and NaN where there is none, where the setpoint itself is
NaN, or where the latest one is older than ``max_age_s`` (a topic that stopped, e.g. after a
switch to a manual mode, is not held for ever).

Attitude, body rates, thrust and torque keep their own time bases (:class:`Track`). What a log
cannot give is named in ``unavailable`` with the reason, and never faked: a missing series is
``None``, a missing value is NaN.

Reading starts at :func:`rcac_companion.records.read_log.read_flight_log`, which tells the
formats apart by their first bytes (MCAP magic ``\\x89MCAP0\\r\\n``, ULog magic
``ULog\\x01\\x12\\x35``), not by the file name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ULOG_MAGIC = b"ULog\x01\x12\x35"


class FlightLogError(RcacError, ValueError):
    """A flight log is missing, unreadable, of an unknown format, or holds nothing to score."""


@dataclass(frozen=True)
class Track:
    """A measured signal and its setpoint on the signal's own time base.

    Attributes:
        t: (m,) sample times [s].
        value: (m, k) measured (or commanded, for thrust and torque) values.
        setpoint: (m, k) zero-order-held setpoints, NaN where none; None if the log has none.
        labels: k column names (e.g. ``("roll", "pitch", "yaw")``).
        units: k units (e.g. ``("rad",) * 3``; ``"normalized"`` for PX4's [-1, 1] setpoints).
        angular: errors of this track are angles, wrapped to (-pi, pi].
    """

    t: np.ndarray
    value: np.ndarray
    setpoint: np.ndarray | None
    labels: tuple[str, ...]
    units: tuple[str, ...]
    angular: bool = False

    def error(self) -> np.ndarray | None:
        """(m, k) value minus setpoint (wrapped if angular), or None without a setpoint."""
        if self.setpoint is None:
            return None
        from rcac_companion.records.attitude import wrap_angle

        e = self.value - self.setpoint
        return wrap_angle(e) if self.angular else e


@dataclass(frozen=True)
class Segment:
    """A stretch of the flight [start_s, end_s) with one flight mode or one parameter set.

    ``detail`` holds, for a parameter segment, the parameters changed at its start."""

    start_s: float
    end_s: float
    name: str
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Recovery:
    """How much of an MCAP file was read.

    Attributes:
        complete: the footer and summary were read (the writer finished the file).
        chunks: complete chunks read; corrupt_chunks: chunks skipped for a bad CRC or
            undecodable data.
        messages: messages recovered; messages_lost: from the summary's statistics when the
            file is complete, else None (the lost tail's content is unknown).
        bytes_read: bytes up to the end of the last complete record; bytes_lost: the rest.
        span_s: (first, last) log time of the recovered messages [s from the recording's
            start], or None if no message was recovered.
        note: one line for people.
    """

    complete: bool
    chunks: int
    corrupt_chunks: int
    messages: int
    messages_lost: int | None
    bytes_read: int
    bytes_lost: int
    span_s: tuple[float, float] | None
    note: str

    def as_json(self) -> dict:
        return {"complete": self.complete, "chunks": self.chunks,
                "corrupt_chunks": self.corrupt_chunks, "messages": self.messages,
                "messages_lost": self.messages_lost, "bytes_read": self.bytes_read,
                "bytes_lost": self.bytes_lost,
                "span_s": list(self.span_s) if self.span_s else None, "note": self.note}


@dataclass
class FlightLog:
    """A flight as read from a file (see the module docstring for frames and time).

    Attributes:
        source: the file; kind: ``"mcap"`` or ``"ulog"``.
        t: (n,) estimate sample times [s].
        position, velocity: (n, 3) estimate, NED [m], [m/s] (NaN where invalid).
        position_setpoint: (n, 3) held onto ``t`` (NaN where none); yaw, yaw_setpoint: (n,)
            heading and its held setpoint [rad].
        airborne: (n,) bool on ``t``; airborne_intervals: [(t0, t1)) the same as half-open
            intervals (t1 = inf: still airborne when the log ends).
        attitude: roll, pitch, yaw [rad] and their setpoints, own time base; quaternion: (m, 4)
            (w, x, y, z) body -> NED on ``attitude.t``.
        rates: body rates p, q, r [rad/s] (FRD) and setpoints.
        thrust: collective thrust (k = 1) [N or normalized]; torque: tau_x, tau_y, tau_z
            [N m or normalized] (FRD).
        tracking: the tracking error as the flight itself scored it (estimate minus
            reference; x, y, z [m] NED, yaw [rad]) when the recording carries it.
        modes: flight-mode segments; parameters: the parameter set at the start (name ->
            value); parameter_changes: [(t, name, value)]; parameter_sets: [(t, role, values)]
            as recorded (MCAP roles backup / flown / restored).
        events: [(t, level, text)]; metadata: strings about the flight; attachments:
            [(name, media type, size in bytes)].
        scoring_window: (start_s, end_s) the flight's own score used, or None.
        setpoint_source: where ``position_setpoint`` came from (topic or channel).
        unavailable: what the log cannot give -> why.
        recovery: MCAP only: how much of the file was read.
    """

    source: Path
    kind: str
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    position_setpoint: np.ndarray
    yaw: np.ndarray
    yaw_setpoint: np.ndarray
    airborne_intervals: list[tuple[float, float]]
    attitude: Track | None = None
    quaternion: np.ndarray | None = None
    rates: Track | None = None
    thrust: Track | None = None
    torque: Track | None = None
    tracking: Track | None = None
    modes: list[Segment] = field(default_factory=list)
    parameters: dict[str, float] = field(default_factory=dict)
    parameter_changes: list[tuple[float, str, float]] = field(default_factory=list)
    parameter_sets: list[tuple[float, str, dict]] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    attachments: list[tuple[str, str, int]] = field(default_factory=list)
    scoring_window: tuple[float, float] | None = None
    setpoint_source: str = ""
    unavailable: dict[str, str] = field(default_factory=dict)
    recovery: Recovery | None = None

    @property
    def airborne(self) -> np.ndarray:
        """(n,) True where the estimate sample lies in an airborne interval."""
        return self.airborne_at(self.t)

    def airborne_at(self, t: np.ndarray) -> np.ndarray:
        """Bool array: each time [s] lies in an airborne interval [t0, t1) (the state of the
        latest in-air / landed sample at or before it)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for t0, t1 in self.airborne_intervals:
            out |= (t >= t0) & (t < t1)
        return out

    @property
    def airborne_s(self) -> float:
        """Airborne time within the log [s]."""
        end = max(float(self.t[-1]) if self.t.size else 0.0, 0.0)
        return float(sum(max(0.0, min(t1, end) - t0) for t0, t1 in self.airborne_intervals))

    @property
    def duration_s(self) -> float:
        """Time from the first to the last estimate sample [s] (0 without samples)."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def parameter_segments(self) -> list[Segment]:
        """Segments of constant parameters: the set the flight took off with (``detail``: the
        changes made before the first airborne sample, e.g. at boot), then a new segment at
        each change in or after the first airborne stretch (changes with the same time stamp
        are one change; ``detail``: what changed)."""
        first = float(self.t[0]) if self.t.size else 0.0
        end = float(self.t[-1]) if self.t.size else 0.0
        takeoff = max(self.airborne_intervals[0][0], first) if self.airborne_intervals else first
        groups: dict[float, dict[str, float]] = {}
        for tc, name, value in sorted(self.parameter_changes, key=lambda c: c[0]):
            groups.setdefault(float(tc) if tc > takeoff else -np.inf, {})[name] = value
        early = groups.pop(-np.inf, {})
        times = sorted(groups)
        ends = [*times, end]
        segments = [Segment(first, ends[0], "initial parameters", early)]
        for i, tc in enumerate(times):
            segments.append(Segment(tc, max(tc, ends[i + 1]), f"parameters #{i + 1}",
                                    groups[tc]))
        return segments


def hold(t_src: np.ndarray, values: np.ndarray, t_dst: np.ndarray,
         max_age_s: float | None = None) -> np.ndarray:
    """Zero-order hold of ``values`` (m,) or (m, k), sampled at sorted ``t_src`` [s], onto
    ``t_dst`` [s]: the latest sample at or before each time; NaN before the first sample, where
    the held sample is NaN, or where it is older than ``max_age_s`` [s] (default
    :func:`default_max_age`). Never interpolates."""
    t_src = np.asarray(t_src, dtype=float)
    values = np.asarray(values, dtype=float)
    out_shape = (len(t_dst),) + values.shape[1:]
    if t_src.size == 0:
        return np.full(out_shape, np.nan)
    if max_age_s is None:
        max_age_s = default_max_age(t_src)
    idx = np.searchsorted(t_src, t_dst, side="right") - 1
    ok = idx >= 0
    safe = np.where(ok, idx, 0)
    ok &= (np.asarray(t_dst) - t_src[safe]) <= max_age_s
    out = values[safe].copy()
    out[~ok] = np.nan
    return out


def default_max_age(t_src: np.ndarray) -> float:
    """How long a setpoint sample is held [s]: three of the topic's median sample intervals,
    at least 0.5 s (PX4 logs setpoints at 5-50 Hz; a stopped topic ends within a second)."""
    if t_src.size < 2:
        return 0.5
    return max(0.5, 3.0 * float(np.median(np.diff(t_src))))


def intervals_from_flags(t: np.ndarray, flags: np.ndarray) -> list[tuple[float, float]]:
    """Half-open intervals [t0, t1) where a step signal ``flags`` (each sample holding from
    its time ``t`` [s] to the next) is True; one still True at the end ends at +inf."""
    out: list[tuple[float, float]] = []
    start = None
    for ti, f in zip(np.asarray(t, dtype=float), np.asarray(flags, dtype=bool)):
        if f and start is None:
            start = float(ti)
        elif not f and start is not None:
            out.append((start, float(ti)))
            start = None
    if start is not None:
        out.append((start, math.inf))
    return out


def segments_from_steps(t: np.ndarray, names: list[str], end_s: float) -> list[Segment]:
    """Segments of a step signal of names (held from each sample time ``t`` [s])."""
    out: list[Segment] = []
    for ti, name in zip(np.asarray(t, dtype=float), names):
        if out and out[-1].name == name:
            continue
        if out:
            out[-1] = Segment(out[-1].start_s, float(ti), out[-1].name)
        out.append(Segment(float(ti), float(end_s), name))
    if out:
        out[-1] = Segment(out[-1].start_s, max(out[-1].start_s, float(end_s)), out[-1].name)
    return out

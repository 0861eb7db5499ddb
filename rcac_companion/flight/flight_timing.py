"""How well a flight kept time, measured on the application's side, with what it affected.

A flight flies on the vehicle's clock (:class:`rcac_companion.flight.offboard_flight.
FlightClock`), so a simulator that runs slower than its speed factor shifts nothing by
itself; what degrades a flight is time in which the vehicle flew on a stale setpoint, or in
which the application did not see the vehicle. Measured here, for any autopilot (PX4 SITL
says nothing about its own pace):

- **the achieved speed factor**: flight (vehicle) seconds of the vehicle's timestamps over
  wall seconds, for the whole flight and per window of ``WINDOW_WALL_S`` of wall time; a
  window below ``SLOW_FRACTION`` of the factor in force (the one asked, or the one the
  simulated vehicle lowered itself to) is **behind**;
- **the longest stall**: the longest wall time between two new vehicle timestamps;
- **setpoint gaps**: flight time between two setpoints sent, once the offboard stream has
  started, longer than ``GAP_PERIODS`` setpoint periods (the setpoints are sent on the
  vehicle's clock, so a gap is vehicle time without a new setpoint);
- **telemetry gaps**: flight time between two position estimates received in the scored
  window longer than ``GAP_PERIODS`` periods of the stream asked (the rate of the setpoints);
  the RMS counts such time as missing (:mod:`rcac_companion.records.metrics`), so the scored
  seconds *counted* fall short of the window;
- **the simulated vehicle's own reports**: its STATUSTEXTs ``SIM speed xA -> xB`` (it lowered
  its speed factor) and ``SIM behind: ...`` (:mod:`sim.pacing`).

Every gap that overlaps the scoring window is an *affected* interval of mission time; the
report names them and the whole mission seconds they touch. A vehicle slower than its speed
factor is reported (behind windows, the slowest one, its steps) but affects no second by
itself: the flight is flown on its clock, and a slower clock only shows where it left gaps.
Times are flight seconds (the vehicle's clock, as the recording's ``t_s``) unless named wall.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from sim.pacing import parse_text

GAP_PERIODS = 5.0  # a gap is longer than this many periods (sim.pacing's default too)
WINDOW_WALL_S = 1.0
SLOW_FRACTION = 0.8  # as sim.pacing's: a window below this fraction of the factor is behind
MAX_LISTED = 50  # gaps and affected intervals listed one by one (all are counted)


def merge_intervals(intervals: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """Overlapping ``(start, end, why)`` intervals merged, sorted; the reasons of merged ones
    are joined with ``"; "`` (each reason once)."""
    out: list[list] = []
    for a, b, why in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
            if why not in out[-1][2].split("; "):
                out[-1][2] += f"; {why}"
        else:
            out.append([a, b, why])
    return [(a, b, why) for a, b, why in out]


def whole_seconds(intervals, start_s: float, end_s: float) -> list[int]:
    """The whole seconds ``k`` (``[k, k + 1)`` of mission time) that the intervals touch,
    within ``[start_s, end_s]``."""
    secs: set[int] = set()
    for a, b, *_ in intervals:
        a, b = max(a, start_s), min(b, end_s)
        if b < a:
            continue
        first = math.floor(a)
        last = max(first, math.ceil(b) - 1)
        secs.update(range(first, last + 1))
    return sorted(secs)


def gaps_of(t_s, limit_s: float) -> list[tuple[float, float]]:
    """``(start s, length s)`` of every interval of the sorted times ``t_s`` longer than
    ``limit_s``."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return []
    dt = np.diff(t)
    idx = np.nonzero(dt > limit_s)[0]
    return [(float(t[i]), float(dt[i])) for i in idx]


class FlightTiming:
    """Collects a flight's timing as it flies; :meth:`report` says what it amounted to.

    Args:
        asked_speed_factor: the ``--speed-factor`` given [flight s / wall s].
        period_s: the setpoint period [s of flight time] (``1 / rate_hz``).
        wall: the wall clock [s] (monotonic; a test passes its own).
    """

    def __init__(self, asked_speed_factor: float, period_s: float,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.asked = float(asked_speed_factor)
        self.period_s = float(period_s)
        self._wall = wall
        self.vehicle: list[tuple[float, float]] = []   # (flight s of a new timestamp, wall s)
        self.setpoints: list[float] = []               # flight s of each setpoint of the stream
        self.stream_from_s: float | None = None
        self.skipped = 0                               # ticks not sent (overdue after a stall)
        self.steps: list[tuple[float, float, float]] = []   # (flight s, old, new) of the vehicle
        self.behind_texts: list[tuple[float, float, float]] = []  # (flight s, achieved, factor)

    # ------------------------------------------------------------------ inputs
    def vehicle_time(self, flight_s: float, wall_s: float | None = None) -> None:
        """A new vehicle timestamp, as flight time [s], received at ``wall_s``."""
        self.vehicle.append((float(flight_s), self._wall() if wall_s is None else wall_s))

    def stream_started(self, flight_s: float) -> None:
        """Offboard is on: setpoint gaps count from here."""
        self.stream_from_s = float(flight_s)

    def setpoint(self, flight_s: float) -> None:
        if self.stream_from_s is not None:
            self.setpoints.append(float(flight_s))

    def skip(self, ticks: int) -> None:
        """``ticks`` setpoints of the schedule were not sent (already overdue)."""
        self.skipped += int(ticks)

    def vehicle_text(self, flight_s: float, text: str) -> tuple[str, float, float] | None:
        """A STATUSTEXT of the vehicle: one of the simulated vehicle's pace reports is kept
        and returned (:func:`sim.pacing.parse_text`); anything else gives None."""
        parsed = parse_text(text)
        if parsed is not None:
            kind, a, b = parsed
            (self.steps if kind == "step" else self.behind_texts).append((float(flight_s), a, b))
        return parsed

    # ------------------------------------------------------------------ analysis
    def factor_at(self, t_s: float) -> float:
        """The speed factor in force at flight time ``t_s``: the one asked, or the vehicle's
        last step before ``t_s``."""
        f = self.asked
        for t, _, new in self.steps:
            if t <= t_s:
                f = new
        return f

    def windows(self) -> list[tuple[float, float, float, float]]:
        """``(start s, end s, wall s, achieved speed factor)`` per window of WINDOW_WALL_S of
        wall time over the vehicle's timestamps."""
        if len(self.vehicle) < 2:
            return []
        v = np.array(self.vehicle)
        t, w = v[:, 0], v[:, 1]
        out = []
        i = 0
        while i < len(w) - 1:
            j = int(np.searchsorted(w, w[i] + WINDOW_WALL_S, side="left"))
            j = min(j, len(w) - 1)
            if j == i:
                break
            dw = w[j] - w[i]
            if dw > 0.0 and (j < len(w) - 1 or dw >= 0.5 * WINDOW_WALL_S):
                out.append((float(t[i]), float(t[j]), float(dw), float((t[j] - t[i]) / dw)))
            i = j
        return out

    def report(self, mission_t0_s: float | None, window: tuple[float, float] | None,
               telemetry_t_s=None, counted_s: float | None = None,
               vehicle_t0_s: float | None = None) -> dict:
        """The flight's timing (the ``timing`` field of ``fly --json``).

        Args:
            mission_t0_s: flight time at mission time 0 (None: the mission never started).
            window: the scoring window in flight time [s] (None: nothing scored).
            telemetry_t_s: flight times of the position estimates received (sorted).
            counted_s: the scored seconds the RMS counted (``error_stats``'s ``duration_s``).
            vehicle_t0_s: the vehicle's time at flight time 0 [s], if it sent timestamps.

        Returns a dict: ``asked_speed_factor``; ``achieved_speed_factor`` (the whole flight,
        timestamps over wall time); ``slowest_window`` ``{t_s, speed_factor, wall_s}``;
        ``longest_stall_wall_s``; ``vehicle_steps`` ``[[t_s, from, to]]`` and
        ``vehicle_behind`` ``[[t_s, achieved, factor]]`` (the simulated vehicle's reports);
        ``setpoint_gaps`` and ``telemetry_gaps`` ``{count, worst_s, worst_periods,
        limit_s, list: [[t_s, length_s]]}``; ``skipped_setpoints``; ``behind_windows``
        ``[[t_s, end_s, speed_factor]]``; ``mission_t0_s`` (the flight time of mission time
        0), ``vehicle_t0_s`` (the vehicle's time at flight time 0: its logs' times minus this
        are flight times); ``scored_s``, ``counted_s``; ``affected``
        ``[[start, end, why]]`` in mission time and ``affected_s`` (their length in the
        scoring window), ``affected_seconds`` (whole mission seconds); ``behind``: whether
        anything above fell short (the flight then says so in a WARNING).
        """
        limit = GAP_PERIODS * self.period_s
        windows = self.windows()
        slow = [(a, b, f) for a, b, _, f in windows if f < SLOW_FRACTION * self.factor_at(a)]
        slowest = min(windows, key=lambda x: x[3] / self.factor_at(x[0]), default=None)
        v = np.array(self.vehicle) if self.vehicle else np.empty((0, 2))
        achieved = None
        stall = 0.0
        if len(v) >= 2 and v[-1, 1] > v[0, 1]:
            achieved = float((v[-1, 0] - v[0, 0]) / (v[-1, 1] - v[0, 1]))
            stall = float(np.max(np.diff(v[:, 1])))
        sp_gaps = gaps_of(self.setpoints, limit)
        tel = np.asarray(telemetry_t_s if telemetry_t_s is not None else [], dtype=float)
        if window is not None and tel.size:
            tel = tel[(tel >= window[0] - limit) & (tel <= window[1] + limit)]
        tel_gaps = gaps_of(tel, limit)
        doc = {
            "asked_speed_factor": self.asked,
            "achieved_speed_factor": achieved,
            "slowest_window": None if slowest is None else {
                "t_s": slowest[0], "speed_factor": slowest[3], "wall_s": slowest[2]},
            "longest_stall_wall_s": stall,
            "vehicle_steps": [list(s) for s in self.steps],
            "vehicle_behind": [list(s) for s in self.behind_texts],
            "setpoint_gaps": _gap_doc(sp_gaps, limit, self.period_s),
            "telemetry_gaps": _gap_doc(tel_gaps, limit, self.period_s),
            "skipped_setpoints": self.skipped,
            "behind_windows": [[a, b, f] for a, b, f in slow],
            "mission_t0_s": mission_t0_s, "vehicle_t0_s": vehicle_t0_s,
            "scored_s": None if window is None else window[1] - window[0],
            "counted_s": counted_s,
            "affected": [], "affected_s": 0.0, "affected_seconds": [],
        }
        if window is not None and mission_t0_s is not None:
            spans = ([(t, t + g, f"setpoint gap {g:.2f} s") for t, g in sp_gaps]
                     + [(t, t + g, f"telemetry gap {g:.2f} s") for t, g in tel_gaps])
            inside = [(max(a, window[0]), min(b, window[1]), why) for a, b, why in spans
                      if b >= window[0] and a <= window[1]]
            merged = merge_intervals(inside)
            m0 = mission_t0_s
            start, end = window[0] - m0, window[1] - m0
            doc["affected"] = [[a - m0, b - m0, why] for a, b, why in merged[:MAX_LISTED]]
            doc["affected_s"] = float(sum(b - a for a, b, _ in merged))
            doc["affected_seconds"] = whole_seconds([(a - m0, b - m0) for a, b, _ in merged],
                                                    start, end)
        short = (counted_s is not None and doc["scored_s"]
                 and counted_s < 0.95 * doc["scored_s"])
        doc["behind"] = bool(sp_gaps or tel_gaps or slow or self.steps or self.behind_texts
                             or short)
        return doc


def _gap_doc(gaps: list[tuple[float, float]], limit_s: float, period_s: float) -> dict:
    worst = max((g for _, g in gaps), default=0.0)
    return {"count": len(gaps), "worst_s": worst, "worst_periods": worst / period_s,
            "limit_s": limit_s, "list": [[t, g] for t, g in gaps[:MAX_LISTED]]}


def warning_line(timing: dict) -> str | None:
    """The one WARNING line a flight that fell behind ends with (None if it did not)."""
    if not timing or not timing.get("behind"):
        return None
    parts = []
    asked = timing["asked_speed_factor"]
    ach = timing.get("achieved_speed_factor")
    if ach is not None:
        parts.append(f"x{ach:.3g} achieved of x{asked:g} asked")
    steps = [s for s in timing.get("vehicle_steps", []) if s[2] < s[1]]
    if steps:
        parts.append("the vehicle lowered its speed factor " + ", ".join(
            f"x{old:.3g} -> x{new:.3g} at {t:.1f} s of flight" for t, old, new in steps))
    slowest = timing.get("slowest_window")
    if slowest and timing.get("behind_windows"):
        parts.append(f"slowest second x{slowest['speed_factor']:.3g} at {slowest['t_s']:.1f} s "
                     "of flight")
    for key, what in (("setpoint_gaps", "setpoint gaps"), ("telemetry_gaps", "telemetry gaps")):
        g = timing.get(key) or {}
        if g.get("count"):
            what = what if g["count"] > 1 else what[:-1]
            parts.append(f"{g['count']} {what} over {GAP_PERIODS:g} periods (worst "
                         f"{g['worst_s']:.2f} s)")
    if timing.get("scored_s"):
        secs = _ranges(timing.get("affected_seconds", []))
        parts.append(f"scored mission seconds affected: {secs or 'none'} "
                     f"({timing['affected_s']:.1f} of {timing['scored_s']:g} s)")
        if timing.get("counted_s") is not None:
            parts.append(f"{timing['counted_s']:.1f} of the {timing['scored_s']:g} scored "
                         "seconds counted")
    return "WARNING the flight fell behind its clock: " + "; ".join(parts)


def _ranges(secs: list[int]) -> str:
    """``[3, 4, 5, 9]`` as ``"3-5, 9"`` (mission seconds)."""
    out, run = [], []
    for s in secs:
        if run and s == run[-1] + 1:
            run.append(s)
        else:
            if run:
                out.append(f"{run[0]}" if len(run) == 1 else f"{run[0]}-{run[-1]}")
            run = [s]
    if run:
        out.append(f"{run[0]}" if len(run) == 1 else f"{run[0]}-{run[-1]}")
    return ", ".join(out)

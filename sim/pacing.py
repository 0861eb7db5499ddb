"""How far a simulated vehicle falls behind its speed factor, and what it does about it.

The simulated vehicle (:mod:`sim.mavlink_vehicle`) runs ``speed_factor`` vehicle seconds per
wall second in frames of 10 ms of vehicle time, each with a wall-time deadline. On a busy
machine it cannot always keep that pace, and a flight then degrades in two ways:

- **the vehicle's own pace.** A frame that ends after its deadline is *late*; one late by
  more than ``catch_up_s`` of vehicle time re-bases the clock: vehicle time stands still for
  the wall time lost, as under PX4 SITL's lock-step, instead of racing the missed frames
  back-to-back (which a client flying on the vehicle's clock sees as a burst of seconds of
  vehicle time with no setpoint in it). The **achieved speed factor** of a window is its
  vehicle seconds over its wall seconds.
- **the setpoint stream on the vehicle's clock.** In offboard, the vehicle time between two
  setpoints received; one longer than ``gap_periods`` periods of the stream (its mean
  interval without the gaps, so that setpoints read in pairs in one frame still give the
  period: :func:`stream_period`) is a **gap**: the vehicle flew on a stale setpoint. An
  application held back by the machine for a tenth of a wall second leaves a second of
  vehicle time without setpoints at 10x.

Every ``window_wall_s`` of wall time closes a :class:`Window`. A window is **behind** when
its achieved speed factor is below ``slow_fraction`` of the factor set, or when it holds
``gaps_to_step`` gaps or more (one gap alone can be one hiccup of the application, e.g. its
recorder writing a chunk). While armed, a behind window lowers the speed factor (``adapt``):
halved, never below ``min_speed_factor`` (nor below the factor asked, if that is lower), and
never raised again before the next arming, which restores the factor asked. Each step is a
STATUSTEXT (:func:`step_text`, parsed back by :func:`parse_text`), so that the application
and the flight's log know; a behind window at the floor is said too (:func:`behind_text`,
at most once every ``behind_text_every`` windows). PX4 SITL sends nothing of the kind: an
application must measure on its side as well.

Units: vehicle time and wall time in seconds; speed factors in vehicle seconds per wall
second. Pure Python, no sockets: :class:`Pacing` is fed by the vehicle's loop.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import asdict, dataclass, field

WARNING = 4  # MAV_SEVERITY_WARNING
STATUSTEXT_CHARS = 50  # MAVLink STATUSTEXT.text
MAX_WINDOWS = 7200  # two hours of windows kept (a sim-vehicle left running)
MAX_GAPS = 200  # gaps kept one by one (all are counted)
_STEP = re.compile(r"^SIM speed x([0-9.]+) -> x([0-9.]+)")
_BEHIND = re.compile(r"^SIM behind: x([0-9.]+) of x([0-9.]+)")


@dataclass(frozen=True)
class PacingPolicy:
    """When the vehicle counts itself behind, and what it does then.

    Attributes:
        window_wall_s: length of a window [wall s].
        slow_fraction: a window whose achieved speed factor is below this fraction of the
            factor set is behind.
        gap_periods: a setpoint gap is longer than this many stream periods.
        gaps_to_step: a window with at least this many gaps is behind.
        catch_up_s: a frame late by more than this [vehicle s] re-bases the clock (the
            vehicle time lost is not raced back).
        adapt: lower the speed factor on a behind window while armed.
        min_speed_factor: never lower it below this (nor below the factor asked).
        behind_text_every: at the floor, say a behind window at most once per this many
            windows.
    """

    window_wall_s: float = 1.0
    slow_fraction: float = 0.8
    gap_periods: float = 5.0
    gaps_to_step: int = 2
    catch_up_s: float = 0.05
    adapt: bool = True
    min_speed_factor: float = 1.0
    behind_text_every: int = 10

    def __post_init__(self) -> None:
        if not (self.window_wall_s > 0.0 and 0.0 < self.slow_fraction <= 1.0
                and self.gap_periods > 1.0 and self.gaps_to_step >= 1
                and self.catch_up_s >= 0.0 and self.min_speed_factor > 0.0
                and self.behind_text_every >= 1):
            raise ValueError(f"pacing policy out of range: {self!r}")


@dataclass(frozen=True)
class Window:
    """One window of the vehicle's pace (vehicle time [s], wall time [s])."""

    start_s: float
    end_s: float
    wall_s: float
    speed_factor: float   # the factor set during the window
    achieved: float       # (end_s - start_s) / wall_s
    lost_wall_s: float    # wall time lost to re-bases
    worst_late_s: float   # the latest frame, in vehicle seconds behind its deadline
    setpoints: int
    gaps: int             # setpoint gaps longer than gap_periods periods
    worst_gap_s: float    # the longest interval between setpoints [vehicle s]
    armed: bool
    offboard: bool
    behind: bool


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def step_text(old: float, new: float, achieved: float, gaps: int) -> str:
    """The STATUSTEXT of a step down of the speed factor (at most 50 characters)."""
    return f"SIM speed x{_fmt(old)} -> x{_fmt(new)}: x{_fmt(achieved)}, {gaps} gaps"


def behind_text(achieved: float, speed: float, gaps: int) -> str:
    """The STATUSTEXT of a behind window that lowers nothing (at most 50 characters)."""
    return f"SIM behind: x{_fmt(achieved)} of x{_fmt(speed)}, {gaps} gaps"


def parse_text(text: str) -> tuple[str, float, float] | None:
    """``("step", old, new)`` or ``("behind", achieved, speed)`` from one of the texts above,
    else None (any other STATUSTEXT, e.g. PX4's own)."""
    m = _STEP.match(text.strip())
    if m:
        return "step", float(m.group(1)), float(m.group(2))
    m = _BEHIND.match(text.strip())
    if m:
        return "behind", float(m.group(1)), float(m.group(2))
    return None


def stream_period(intervals) -> float | None:
    """The setpoint stream's period [s] from recent intervals between setpoints [s]: the mean
    of those up to three times the median of the non-zero ones (so that two setpoints read
    in one frame and the next one two frames later still average one period, and gaps are
    left out); None with fewer than five intervals."""
    xs = [x for x in intervals if x >= 0.0]
    nonzero = sorted(x for x in xs if x > 0.0)
    if len(xs) < 5 or not nonzero:
        return None
    cutoff = 3.0 * nonzero[len(nonzero) // 2]
    kept = [x for x in xs if x <= cutoff]
    mean = sum(kept) / len(kept)
    return mean if mean > 0.0 else None


@dataclass
class _Accumulator:
    start_s: float
    start_wall: float
    lost_wall_s: float = 0.0
    worst_late_s: float = 0.0
    intervals: list = field(default_factory=list)
    armed: bool = False
    offboard: bool = False


class Pacing:
    """The vehicle's pace, its setpoint stream's gaps and its speed factor.

    Args:
        speed_factor: the factor asked [vehicle s / wall s].
        policy: thresholds and whether to adapt.

    Feed :meth:`setpoint` with the vehicle time of every offboard setpoint received and
    :meth:`frame` after every frame; :meth:`frame` returns the new speed factor when it
    lowers it. :meth:`arm` at every arming. ``texts`` holds the STATUSTEXTs to send
    ``(severity, text)``; :meth:`summary` the whole run's figures.
    """

    def __init__(self, speed_factor: float, policy: PacingPolicy | None = None) -> None:
        self.policy = policy or PacingPolicy()
        self.asked = self.speed = float(speed_factor)
        self.floor = min(self.policy.min_speed_factor, self.asked)
        self.windows: deque[Window] = deque(maxlen=MAX_WINDOWS)
        self.steps: list[tuple[float, float, float]] = []  # (vehicle s, old, new)
        self.texts: list[tuple[int, str]] = []
        self.gaps: list[tuple[float, float]] = []  # the first MAX_GAPS: (start s, length s)
        self.gap_count = 0
        self.worst_gap_s = 0.0
        self.frames = self.late_frames = self.rebases = 0
        self.lost_wall_s = 0.0
        self.worst_late_s = 0.0
        self._acc: _Accumulator | None = None
        self._last_setpoint_s: float | None = None
        self._recent: deque[float] = deque(maxlen=250)
        self._behind_said = -10**9
        self._window_count = 0

    # ------------------------------------------------------------------ inputs
    def setpoint(self, vehicle_s: float, offboard: bool) -> None:
        """An offboard setpoint was received at vehicle time ``vehicle_s`` [s]; intervals
        count while the vehicle is in offboard (before it, the stream is only starting)."""
        last = self._last_setpoint_s
        self._last_setpoint_s = vehicle_s
        if last is None or not offboard or self._acc is None:
            return
        interval = vehicle_s - last
        if interval >= 0.0:
            self._acc.intervals.append((last, interval))
            self._recent.append(interval)

    def frame(self, vehicle_s: float, wall_s: float, late_wall_s: float, rebased: bool,
              armed: bool, offboard: bool) -> float | None:
        """After a frame: the vehicle time now [s], the wall time now [s], how late the frame
        ended [wall s, > 0 late], whether the clock was re-based for it, and the vehicle's
        state. Returns the new speed factor if this lowered it, else None."""
        self.frames += 1
        late_s = max(0.0, late_wall_s) * self.speed
        if late_wall_s > 0.0:
            self.late_frames += 1
        if rebased:
            self.rebases += 1
            self.lost_wall_s += late_wall_s
        self.worst_late_s = max(self.worst_late_s, late_s)
        acc = self._acc
        if acc is None:
            self._acc = _Accumulator(vehicle_s, wall_s, armed=armed, offboard=offboard)
            return None
        acc.worst_late_s = max(acc.worst_late_s, late_s)
        acc.lost_wall_s += late_wall_s if rebased else 0.0
        acc.armed |= armed
        acc.offboard |= offboard
        if wall_s - acc.start_wall < self.policy.window_wall_s:
            return None
        return self._close(vehicle_s, wall_s, armed, offboard)

    def arm(self, vehicle_s: float) -> float | None:
        """A new flight: the factor asked again (a step down lasts one flight). Returns it if
        it changed, else None."""
        if self.speed == self.asked:
            return None
        self.texts.append((WARNING, f"SIM speed x{_fmt(self.speed)} -> x{_fmt(self.asked)}: "
                                    "new flight"))
        self.steps.append((vehicle_s, self.speed, self.asked))
        self.speed = self.asked
        self._restart()
        return self.speed

    # ------------------------------------------------------------------ windows
    def _restart(self) -> None:
        self._acc = None

    def _close(self, vehicle_s: float, wall_s: float, armed: bool, offboard: bool
               ) -> float | None:
        p, acc = self.policy, self._acc
        wall = wall_s - acc.start_wall
        achieved = (vehicle_s - acc.start_s) / wall
        period = stream_period(self._recent)
        limit = None if period is None else p.gap_periods * period
        gaps = [(t, g) for t, g in acc.intervals if limit is not None and g > limit]
        self.gaps.extend(gaps[: max(0, MAX_GAPS - len(self.gaps))])
        self.gap_count += len(gaps)
        self.worst_gap_s = max([self.worst_gap_s, *(g for _, g in gaps)])
        worst_gap = max((g for _, g in acc.intervals), default=0.0)
        behind = (achieved < p.slow_fraction * self.speed) or len(gaps) >= p.gaps_to_step
        w = Window(acc.start_s, vehicle_s, wall, self.speed, achieved, acc.lost_wall_s,
                   acc.worst_late_s, len(acc.intervals), len(gaps), worst_gap, acc.armed,
                   acc.offboard, behind)
        self.windows.append(w)
        self._window_count += 1
        self._acc = _Accumulator(vehicle_s, wall_s, armed=armed, offboard=offboard)
        if not (behind and w.armed):
            return None
        n = self._window_count
        if p.adapt and self.speed > self.floor:
            new = max(self.floor, self.speed / 2.0)
            self.texts.append((WARNING, step_text(self.speed, new, achieved, len(gaps))))
            self.steps.append((vehicle_s, self.speed, new))
            self.speed = new
            return new
        if n - self._behind_said >= p.behind_text_every:
            self.texts.append((WARNING, behind_text(achieved, self.speed, len(gaps))))
            self._behind_said = n
        return None

    def pop_texts(self) -> list[tuple[int, str]]:
        out, self.texts = self.texts, []
        return out

    # ------------------------------------------------------------------ report
    def summary(self) -> dict:
        """The run's pace: factor asked and set, achieved over the armed windows (None if
        none), the slowest armed window, frames late and re-based, wall time lost, the worst
        lateness [vehicle s], setpoint gaps (count, worst, the first MAX_GAPS as [start s,
        length s]), the steps, and the windows (the last MAX_WINDOWS)."""
        armed = [w for w in self.windows if w.armed]
        wall = sum(w.wall_s for w in armed)
        slowest = min(armed, key=lambda w: w.achieved / w.speed_factor, default=None)
        return {
            "asked_speed_factor": self.asked,
            "speed_factor": self.speed,
            "achieved_armed": (sum(w.end_s - w.start_s for w in armed) / wall) if wall else None,
            "slowest_window": None if slowest is None else asdict(slowest),
            "frames": self.frames, "late_frames": self.late_frames, "rebases": self.rebases,
            "lost_wall_s": self.lost_wall_s, "worst_late_s": self.worst_late_s,
            "setpoint_gaps": self.gap_count, "worst_setpoint_gap_s": self.worst_gap_s,
            "gaps": [list(g) for g in self.gaps],
            "steps": [list(s) for s in self.steps],
            "windows": [asdict(w) for w in self.windows],
        }

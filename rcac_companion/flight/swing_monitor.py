"""A swing of the companion's horizontal loops, detected and backed off (``fly
--learn-in-flight``).

CT-RCAC's cost in the outer loops is the position error, and on an airframe whose attitude
loop is slower than the one the gains were learned for (an inertia the profile does not have,
PX4's attitude gains mapped for another airframe) the outer loop closed over MAVLink loses
phase and swings, with a growing amplitude, at about 0.4 Hz (docs/flight.md). What steadies it
is less outer gain, which the adaptation, whose cost sees only the error, does not choose.
This monitor does, much as ArduPilot's slew-rate limiter (``ATC_RAT_*_SMAX``) lowers a
rate loop's gains while its output oscillates, except that here a back-off is kept for the
rest of the flight (the swing comes from the airframe, not from a passing gust): per
horizontal axis (north, east),

- the tracking error [m] is band-passed around the outer loop's crossover
  (``SwingLimits.band_hz``, a 2nd-order Butterworth band-pass designed with
  :func:`scipy.signal.butter` at the setpoint rate and run as biquads, one sample a
  setpoint period: a late tick that missed periods first fills them in, linearly from the
  last error, so that a loaded loop does not squeeze its time and read a swing faster than
  it is); the mission's own slow error (the helix's lag at 0.016 Hz) is outside the band;
- the swing is read from that signal's half cycles, between two of its zero crossings: the
  peak of each (|band-passed error| [m]) and its ratio to the one before. A transient
  that dies out (what is left of the transfer to the mission's start at its first seconds:
  ratios 0.5-0.6 on the x500) shrinks from one half cycle to the next; a loop without
  margin keeps or grows its swing (inertia x1.3: 1.03-1.1 a half cycle at 0.37 Hz);
- only half cycles that began in the mission count (the transfer's are dropped, and
  so is the history before them);
- when a half cycle peaks above ``amplitude_m``, the two before it peaked above half of
  that, and it and the one before it each are at least ``undamped_ratio`` of the one before
  them (a full period damped by less than that: 0.85 is a damping ratio of 5 %; a step, an
  estimator's reset or a damped transient after a quiet spell is not a swing), the axis'
  three outer gains are multiplied by ``step`` (its target), at most once per ``hold_s``
  (a swing must have time to decay), never below ``floor`` of the gains the adaptation
  gives. The applied factor slews to its target at ``rate_per_s``, so that no gain jumps.

Scaling an axis' k_p1, k_p2 and k_i by f keeps the shape of its loop and lowers its
crossover by about f; its position stiffness (k_p1 k_p2) and integral action (k_p1 k_i) fall
by about f^2. Against the supervisor (:mod:`rcac_companion.flight.learning_supervisor`,
default limits): the slew moves a gain at ``rate_per_s`` x the gain, 0.05/s, a fifth of the
gain-rate bound (25 % of the start a second) for a gain at its start, the rest left to the
adaptation; and the floor (0.6) keeps a gain at its start inside the gain bound (50 %), with
17 % of its start left for the adaptation's own moves down. Past either, the supervisor
ends the flight: Hold, land.

Pure: no I/O and no clock of its own; the flight calls :meth:`SwingMonitor.update` every
setpoint tick with the flight time and the error, and multiplies the axis' gains by
:attr:`SwingMonitor.factor`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcac_companion.errors import RcacError

AXES = ("x", "y")
MAX_FILLED_S = 1.0  # a late tick fills in at most this much of the filter's samples [s]


@dataclass(frozen=True)
class SwingLimits:
    """When and how far the monitor backs the horizontal gains off (module docstring).

    Attributes:
        amplitude_m: a half cycle's peak of the band-passed error that backs an axis off
            [m]; 0: never.
        band_hz: the band [Hz] (low, high) around the outer loop's crossover.
        undamped_ratio: the least ratio of a half cycle's peak to the one before that counts
            as not dying out.
        step: each back-off multiplies the axis' target factor by this (0 < step < 1).
        floor: the lowest factor (of the gains the adaptation gives; module docstring).
        hold_s: flight time between two back-offs of one axis [s].
        rate_per_s: the applied factor's slew to its target [1/s].
    """

    amplitude_m: float = 0.1
    band_hz: tuple[float, float] = (0.2, 1.5)
    undamped_ratio: float = 0.85
    step: float = 0.85
    floor: float = 0.6
    hold_s: float = 4.0
    rate_per_s: float = 0.05

    def __post_init__(self) -> None:
        lo, hi = self.band_hz
        checks = [
            (math.isfinite(self.amplitude_m) and self.amplitude_m >= 0.0,
             f"swing amplitude {self.amplitude_m:g} m must be >= 0"),
            (0.0 < lo < hi, f"swing band {lo:g}-{hi:g} Hz is not a band"),
            (0.0 < self.step < 1.0, f"swing back-off step {self.step:g} not in (0, 1)"),
            (0.0 < self.floor <= 1.0, f"swing floor {self.floor:g} not in (0, 1]"),
            (0.0 < self.undamped_ratio,
             f"swing ratio {self.undamped_ratio:g} must be > 0"),
            (self.hold_s >= 0.0 and self.rate_per_s > 0.0,
             "swing hold and rate must be positive"),
        ]
        for ok, why in checks:
            if not ok:
                raise RcacError(why)


def band_pass_sos(rate_hz: float, band_hz: tuple[float, float]) -> np.ndarray:
    """The 2nd-order Butterworth band-pass of ``band_hz`` at the sample rate ``rate_hz``
    [Hz], as second-order sections (:func:`scipy.signal.butter`, ``output="sos"``)."""
    from scipy.signal import butter

    lo, hi = band_hz
    if not hi < 0.5 * rate_hz:
        raise RcacError(f"swing band up to {hi:g} Hz needs a setpoint rate above {2 * hi:g} Hz")
    return butter(2, [lo, hi], btype="bandpass", fs=rate_hz, output="sos")


class SwingMonitor:
    """The swing of the north and east loops and the factor of their gains (module docstring).

    Args:
        rate_hz: the setpoint rate the band-pass is designed for [Hz].
        limits: :class:`SwingLimits`.
    """

    def __init__(self, rate_hz: float, limits: SwingLimits = SwingLimits()) -> None:
        self.limits = limits
        self.rate_hz = float(rate_hz)
        self.sos = band_pass_sos(rate_hz, limits.band_hz)
        self._last_error = None  # (north, east) [m] of the last tick
        self._state = np.zeros((len(AXES), self.sos.shape[0], 2))  # transposed direct form II
        self._sign = np.zeros(len(AXES))  # of the band-passed error in the running half cycle
        self._running = np.zeros(len(AXES))  # its peak so far [m]
        self._began_armed = np.zeros(len(AXES), dtype=bool)  # the running half cycle's start
        self.half_cycles: list[list[float]] = [[] for _ in AXES]  # the last three peaks [m]
        self.target = np.ones(len(AXES))
        self.factor = np.ones(len(AXES))
        self._last_backoff = [-math.inf] * len(AXES)
        self.backoffs: list[tuple[float, str, float, float]] = []  # (t, axis, amplitude, target)
        self.peak = np.zeros(len(AXES))  # the largest half cycle while armed [m]

    def summary(self) -> dict:
        """Plain data: the amplitude, the largest half cycle and the factor per axis, and
        every back-off (flight time [s], axis, half-cycle peak [m], new target)."""
        return {"amplitude_m": self.limits.amplitude_m,
                "peak_m": dict(zip(AXES, self.peak.tolist())),
                "factor": dict(zip(AXES, self.factor.tolist())),
                "backoffs": [{"t_s": t, "axis": a, "amplitude_m": amp, "target": f}
                             for t, a, amp, f in self.backoffs]}

    @property
    def amplitude(self) -> np.ndarray:
        """The last whole half cycle's peak per axis [m] (0 before the first)."""
        return np.array([h[-1] if h else 0.0 for h in self.half_cycles])

    def _filter(self, axis: int, x: float) -> float:
        for k, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            z = self._state[axis, k]
            y = b0 * x + z[0]
            z[0] = b1 * x - a1 * y + z[1]
            z[1] = b2 * x - a2 * y
            x = y
        return x

    def update(self, t_s: float, dt_s: float, error_m, armed: bool) -> list[str]:
        """One tick: ``error_m`` (north, east) tracking error [m] after ``dt_s`` [s] of flight
        time since the last tick; ``armed``: back-offs allowed (the mission; the transfer's
        own error is in the band). A ``dt_s`` of n setpoint periods runs the filter n times,
        the n - 1 missed samples on the line from the last tick's error (at most
        :data:`MAX_FILLED_S` of them). Returns what it did, one line per back-off (for the
        flight's events)."""
        lim, said = self.limits, []
        error = np.asarray(error_m, dtype=float)[:2]
        n = max(min(int(round(max(dt_s, 0.0) * self.rate_hz)),
                    int(MAX_FILLED_S * self.rate_hz)), 1)
        last = error if self._last_error is None else self._last_error
        self._last_error = error
        for k in range(1, n + 1):
            x = last + (error - last) * (k / n)
            t = t_s - (n - k) / self.rate_hz
            for i, axis in enumerate(AXES):
                said += self._sample(i, axis, float(x[i]), t, armed)
        step = lim.rate_per_s * max(dt_s, 0.0)
        self.factor += np.clip(self.target - self.factor, -step, step)
        return said

    def _sample(self, i: int, axis: str, x: float, t_s: float, armed: bool) -> list[str]:
        """One setpoint period's sample ``x`` [m] of axis ``i`` at flight time ``t_s``."""
        y, said = self._filter(i, x), []
        sign = math.copysign(1.0, y) if y != 0.0 else self._sign[i]
        if sign != self._sign[i] and self._sign[i] != 0.0:  # a half cycle ended
            if self._began_armed[i]:
                said = self._half_cycle(i, axis, float(self._running[i]), t_s)
            else:
                self.half_cycles[i].clear()
            self._running[i] = 0.0
            self._began_armed[i] = armed
        self._sign[i] = sign
        self._running[i] = max(self._running[i], abs(y))
        return said

    def _half_cycle(self, i: int, axis: str, peak: float, t_s: float) -> list[str]:
        """A half cycle that began armed ended at ``t_s`` with ``peak`` [m]."""
        lim, h = self.limits, self.half_cycles[i]
        h.append(peak)
        del h[:-3]
        self.peak[i] = max(self.peak[i], peak)
        undamped = (len(h) == 3 and min(h[:2]) > 0.5 * lim.amplitude_m
                    and all(h[k + 1] >= lim.undamped_ratio * h[k] for k in (0, 1)))
        if not (lim.amplitude_m > 0.0 and peak > lim.amplitude_m and undamped
                and t_s - self._last_backoff[i] >= lim.hold_s and self.target[i] > lim.floor):
            return []
        self.target[i] = max(self.target[i] * lim.step, lim.floor)
        self._last_backoff[i] = t_s
        self.backoffs.append((t_s, axis, peak, float(self.target[i])))
        return [f"swing {peak:.2f} m on {axis}, not dying out ({h[-1] / h[-2]:.2f} of the "
                f"half cycle before): its outer gains to x{self.target[i]:.2f}"]

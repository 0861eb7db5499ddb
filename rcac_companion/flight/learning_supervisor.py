"""The supervisor of in-flight learning: the limits that end a learning flight at once.

Pure (no I/O, no clock of its own): :class:`Supervisor` is given, at every setpoint tick of
the companion's outer loop, the flight time, the 9 outer gains about to be applied, the
measured tilt, the commanded normalized thrust, the position tracking error and the age of the
latest position estimate, and returns the reason of the first breach, or None. The flight
(:class:`rcac_companion.flight.inflight_learning.InFlightLearningFlight`) turns a reason into
a :class:`~rcac_companion.flight.offboard_flight.FlightAbort`: Hold at once, then land, as any
abort.

Limits (:class:`SupervisorLimits`), per tick:

- **gain bounds**, per gain: ``|theta - theta0| <= max(gain_rel * |theta0|, gain_abs)``
  (theta0 the start gains, in the law's SI units: k_p1 [1/s], k_p2 [N/(m/s)], k_i [N/m]);
  and k_p1, k_p2 keep their start's sign (a sign change of a P or damping term is never
  a tuning step);
- **gain rate**, per gain: ``|theta_k - theta_{k-1}| / dt <= max(rate_rel * |theta0|,
  rate_abs)`` [per s of flight time];
- **tilt**: the measured tilt (angle of body z from the vertical) [deg] at most
  ``max_tilt_deg``;
- **thrust**: the commanded normalized thrust within ``[thrust_min, thrust_max]`` (before the
  setpoint's own clipping: a law asking past them is out of its depth);
- **tracking**: ``|estimate - reference|`` [m] at most ``max_error_m`` (below the 2-m box the
  learning flight must stay in);
- **watchdog** on the setpoint loop: the flight time since the previous setpoint at most
  ``max_gap_s`` (late or skipped ticks: a machine or a link that holds the loop back), and
  the latest position estimate at most ``max_estimate_age_s`` old when a setpoint is computed
  (MAVLink latency or a stalled stream: the law would act on a stale state).

Non-finite inputs are breaches too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcac_companion.errors import RcacError

GAIN_LABELS = tuple(f"{loop}.{g}" for loop in ("x", "y", "z") for g in ("k_p1", "k_p2", "k_i"))


@dataclass(frozen=True)
class SupervisorLimits:
    """The supervisor's limits (module docstring); units in the names."""

    gain_rel: float = 0.5
    gain_abs: float = 1.0
    rate_rel: float = 0.25
    rate_abs: float = 0.25
    max_tilt_deg: float = 30.0
    thrust_min: float = 0.08
    thrust_max: float = 0.92
    max_error_m: float = 1.0
    max_gap_s: float = 0.3
    max_estimate_age_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("gain_rel", "gain_abs", "rate_rel", "rate_abs", "max_error_m",
                     "max_gap_s", "max_estimate_age_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise RcacError(f"supervisor {name} must be positive, got {v:g}")
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise RcacError(f"supervisor max_tilt_deg must be in (0, 90), got "
                            f"{self.max_tilt_deg:g}")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise RcacError(f"supervisor thrust bounds must satisfy 0 <= min < max <= 1, got "
                            f"[{self.thrust_min:g}, {self.thrust_max:g}]")

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class Supervisor:
    """Checks every tick against :class:`SupervisorLimits` around the start gains.

    Args:
        start_gains: the 9 outer gains the flight started from, (3, 3) rows x, y, z,
            columns [k_p1, k_p2, k_i] (SI).
        limits: the limits.
    """

    def __init__(self, start_gains, limits: SupervisorLimits = SupervisorLimits()) -> None:
        self.theta0 = np.asarray(start_gains, dtype=float).reshape(9).copy()
        if not np.all(np.isfinite(self.theta0)):
            raise RcacError("supervisor: the start gains must be finite")
        self.limits = limits
        a0 = np.abs(self.theta0)
        self.bound = np.maximum(limits.gain_rel * a0, limits.gain_abs)
        self.rate_bound = np.maximum(limits.rate_rel * a0, limits.rate_abs)
        self.sign_kept = np.array([j < 2 and self.theta0[i] != 0.0
                                   for i, j in ((k // 3, k % 3) for k in range(9))])
        self._prev: tuple[float, np.ndarray] | None = None
        self.last_setpoint_t: float | None = None
        self.ticks = 0
        self.max_gap_seen_s = 0.0
        self.gaps_s: list[float] = []  # flight time between setpoints
        self.ages_s: list[float] = []  # the estimate's age at each setpoint
        self.max_rate_fraction = 0.0  # the largest |rate| / rate bound seen, over all gains
        self.breach: str | None = None

    def gains(self, t_s: float, theta) -> str | None:
        """The gains about to be applied at flight time ``t_s`` [s] (9, SI); a breach reason
        or None. The first call only sets the reference for the rate."""
        th = np.asarray(theta, dtype=float).reshape(9)
        if not np.all(np.isfinite(th)):
            return self._say("gains not finite: " + ", ".join(
                GAIN_LABELS[i] for i in np.nonzero(~np.isfinite(th))[0]))
        dev = np.abs(th - self.theta0)
        over = np.nonzero(dev > self.bound)[0]
        if over.size:
            i = int(over[0])
            return self._say(f"gain {GAIN_LABELS[i]} = {th[i]:.4g} left its bound "
                             f"{self.theta0[i]:.4g} +- {self.bound[i]:.3g}")
        flipped = np.nonzero(self.sign_kept & (th * self.theta0 <= 0.0))[0]
        if flipped.size:
            i = int(flipped[0])
            return self._say(f"gain {GAIN_LABELS[i]} = {th[i]:.4g} changed sign (start "
                             f"{self.theta0[i]:.4g})")
        if self._prev is not None:
            dt = t_s - self._prev[0]
            if dt > 0.0:
                rate = np.abs(th - self._prev[1]) / dt
                self.max_rate_fraction = max(self.max_rate_fraction,
                                             float(np.max(rate / self.rate_bound)))
                fast = np.nonzero(rate > self.rate_bound)[0]
                if fast.size:
                    i = int(fast[0])
                    return self._say(f"gain {GAIN_LABELS[i]} changing at {rate[i]:.3g}/s, "
                                     f"above its rate bound {self.rate_bound[i]:.3g}/s")
        self._prev = (t_s, th.copy())
        return None

    def tick(self, t_s: float, tilt_deg: float, thrust: float, error_m: float,
             estimate_age_s: float) -> str | None:
        """A setpoint about to be sent at ``t_s`` [s]: measured tilt [deg], commanded
        normalized thrust, tracking error [m], age of the latest position estimate [s]; a
        breach reason or None."""
        lim = self.limits
        if self.last_setpoint_t is not None:
            gap = t_s - self.last_setpoint_t
            self.max_gap_seen_s = max(self.max_gap_seen_s, gap)
            self.gaps_s.append(gap)
            if gap > lim.max_gap_s:
                return self._say(f"watchdog: {gap:.3f} s since the last setpoint (limit "
                                 f"{lim.max_gap_s:g} s): the setpoint loop is late")
        self.last_setpoint_t = t_s
        self.ticks += 1
        self.ages_s.append(estimate_age_s)
        if not math.isfinite(estimate_age_s) or estimate_age_s > lim.max_estimate_age_s:
            return self._say(f"watchdog: the position estimate is {estimate_age_s:.3f} s old "
                             f"(limit {lim.max_estimate_age_s:g} s)")
        for name, v in (("tilt", tilt_deg), ("thrust", thrust), ("tracking error", error_m)):
            if not math.isfinite(v):
                return self._say(f"{name} not finite")
        if tilt_deg > lim.max_tilt_deg:
            return self._say(f"tilt {tilt_deg:.1f} deg above {lim.max_tilt_deg:g} deg")
        if not lim.thrust_min <= thrust <= lim.thrust_max:
            return self._say(f"thrust {thrust:.3f} outside [{lim.thrust_min:g}, "
                             f"{lim.thrust_max:g}]")
        if error_m > lim.max_error_m:
            return self._say(f"tracking error {error_m:.2f} m above {lim.max_error_m:g} m")
        return None

    def timing(self) -> dict:
        """p50 / p99 / max of the setpoint period and of the estimate's age at each setpoint
        [s of flight time] (the companion's side of the delay from an estimate to the
        setpoint it caused: its arrival here to the setpoint sent)."""
        out = {}
        for name, values in (("setpoint_period", self.gaps_s), ("estimate_age", self.ages_s)):
            if values:
                a = np.asarray(values)
                out[name] = {"p50_s": float(np.percentile(a, 50)),
                             "p99_s": float(np.percentile(a, 99)), "max_s": float(a.max())}
        return out

    def _say(self, reason: str) -> str:
        if self.breach is None:
            self.breach = reason
        return reason

"""The ringing watch: the attitude watched while flying, so that gains that ring end the flight.

Why: the tracking-error abort does not see ringing. On real PX4 v1.15.2 SITL a vehicle with
slower motors and more inertia than the profile the gains were mapped for flew the learned
helix gains with roll std 33.7 deg, pitch std 29.4 deg and tilt up to 64 deg, while the
position error never passed ``--max-error`` and ``fly`` said "completed" (PX4's defaults on the
same vehicle: roll std 1.7 deg). A loop without phase margin oscillates in attitude about the
path; the position barely shows it. So the watch looks at the attitude itself.

Input, on flight time [s]: roll and pitch [rad] (3-2-1 Euler angles of the attitude estimate,
body FRD -> NED) and the body rates p, q [rad/s] (FRD), one sample per position estimate (the
samples the recording stores in ``/samples/state``: :func:`watch_samples` runs a watch over
a recording's arrays).

Two limits:

1. **Tilt**: the angle between body z and the vertical, ``acos(cos(roll) cos(pitch))``,
   above ``max_tilt_deg`` in any sample. 35 deg by default: the paper's helix (1 m radius at
   0.1 rad/s) needs atan(r w^2 / g) = 0.06 deg, and a mission whose reference needs more
   than ``max_tilt_deg - TILT_MARGIN_DEG`` is refused before take-off
   (:func:`mission_tilt_deg`); PX4's own limit, MPC_TILTMAX_AIR, is 45 deg.
2. **Oscillation**, per axis (roll, pitch), over the last ``window_s`` of samples:
   the angle's standard deviation ``sigma`` [deg], the rate's RMS about its window mean
   ``rho`` [rad/s] and the number of swings ``n``: sign changes of the rate about its mean
   past +-h, with h half the rate limit (a Schmitt trigger: noise inside +-h counts
   nothing). The axis rings when all three are at or above their limits and the
   oscillation is sustained:

       sigma >= clip(growth * sigma_baseline, std_floor_deg, std_ceiling_deg)
       rho   >= clip(growth * rho_baseline, rate_floor_rad_s, rate_ceiling_rad_s)
       n     >= min_swings
       sustain_ratio >= sustain

   The baseline is the same two figures over ``baseline_s`` from :meth:`RingingWatch.
   baseline_from` (the flight calls it at the hold before the mission: the vehicle holding
   its start point, asked to do nothing); until the baseline is complete the ceilings
   apply. A calm vehicle's limits sit at the floors; a noisier one's are raised, never past
   the ceilings, so that a vehicle already ringing in its first seconds is still caught.
   The three together, and ``sustain``, tell ringing from a manoeuvre: a waypoint step
   swings the attitude once or twice (n < min_swings); a lightly damped transient swings
   more but decays (the mean rate peak of the window's last two complete half-cycles under
   ``sustain`` times its largest); a slow large manoeuvre has little rate; vibration or
   estimator noise has rate without angle. For a sinusoid of amplitude A [rad] at f [Hz],
   sigma = A / sqrt(2), rho = 2 pi f A / sqrt(2), n = 2 f window_s: the ringing frequency
   is reported as rho / (2 pi sigma).

Detection time, closed form, for an oscillation of amplitude A [deg] at f [Hz] starting on a
calm vehicle (the window then holds a fraction tau / window_s of it): the largest of
``window_s * 2 (sigma_lim / A)^2`` (the angle), ``window_s * 2 (rho_lim / B)^2`` (the rate,
B = 2 pi f A in rad/s) and ``(acos(-h / B) + (min_swings - 1) pi) / (2 pi f)`` (the swings),
plus up to ``check_interval_s``. With the defaults (a calm baseline: the floors) and a 3-Hz,
20-deg oscillation: 0.75 s (the swings' term; the angle's is 0.72 s); at 9 deg, 3.56 s (the
angle's). Oscillations are judged on whole windows only (95 % of ``window_s``): one present
from the start is caught at 3.8 s.

Not watched: yaw (roll and pitch are what rang; the yaw error is in the tracking score), the
position (the tracking error's own abort), vibration above the sample rate's Nyquist
frequency (25 Hz at 50 Hz), a small fast ring under the floors (PX4's defaults with motors 6x
slower than the x500's rang at 2.4 Hz with 5.4 deg std and 1.4 rad/s: let through).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from rcac_companion.errors import RcacError

AXES = ("roll", "pitch")
TILT_MARGIN_DEG = 10.0
"""A mission's reference may need at most ``max_tilt_deg`` minus this (see module docstring)."""
FULL_WINDOW = 0.95  # the oscillation check waits for this fraction of a window of samples


@dataclass(frozen=True)
class RingingLimits:
    """What the watch calls ringing (see the module docstring); angles in degrees.

    Attributes:
        max_tilt_deg: tilt limit [deg]; 0 turns the tilt check off.
        window_s: the sliding window of the oscillation check [s, flight time].
        baseline_s: length of the baseline [s].
        growth: limits are this many times the baseline, between floor and ceiling.
        std_floor_deg, std_ceiling_deg: bounds of the angle's standard-deviation limit [deg].
        rate_floor_rad_s, rate_ceiling_rad_s: bounds of the rate-RMS limit [rad/s].
        min_swings: rate sign changes in the window that make it an oscillation.
        sustain: the mean rate peak of the window's last two complete half-cycles must be at
            least this fraction of its largest (:func:`sustain_ratio`: a decaying transient,
            a step response, is not ringing).
        check_interval_s: the oscillation check runs this often [s, flight time].
        abort: end the flight on ringing (True), or only say so (False).
    """

    max_tilt_deg: float = 35.0
    window_s: float = 4.0
    baseline_s: float = 3.0
    growth: float = 3.0
    std_floor_deg: float = 6.0
    std_ceiling_deg: float = 10.0
    rate_floor_rad_s: float = 0.6
    rate_ceiling_rad_s: float = 1.0
    min_swings: int = 5
    sustain: float = 0.7
    check_interval_s: float = 0.1
    abort: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_tilt_deg) and 0.0 <= self.max_tilt_deg < 90.0):
            raise RcacError(f"tilt limit must be in [0, 90) deg (0: off), got "
                            f"{self.max_tilt_deg:g}")
        if not (0.5 <= self.window_s <= 30.0 and 0.5 <= self.baseline_s <= 60.0):
            raise RcacError(f"ringing window and baseline must be in [0.5, 30] and [0.5, 60] s, "
                            f"got {self.window_s:g}, {self.baseline_s:g}")
        if not (0.0 < self.std_floor_deg <= self.std_ceiling_deg < 90.0):
            raise RcacError(f"attitude std limits must be 0 < floor <= ceiling < 90 deg, got "
                            f"{self.std_floor_deg:g}, {self.std_ceiling_deg:g}")
        if not (0.0 < self.rate_floor_rad_s <= self.rate_ceiling_rad_s):
            raise RcacError(f"rate RMS limits must be 0 < floor <= ceiling, got "
                            f"{self.rate_floor_rad_s:g}, {self.rate_ceiling_rad_s:g} rad/s")
        if not (self.growth >= 1.0 and self.min_swings >= 1 and self.check_interval_s > 0.0
                and 0.0 <= self.sustain <= 1.0):
            raise RcacError("ringing growth must be >= 1, swings >= 1, sustain in [0, 1], "
                            "check interval > 0")


@dataclass(frozen=True)
class RingingVerdict:
    """Why the watch tripped, with the figures.

    Attributes:
        kind: "tilt" or "oscillation".
        t_s: flight time of the sample that tripped it [s].
        axis: roll or pitch (oscillation), "" for tilt.
        tilt_deg: the tilt of that sample; tilt_max_deg: the largest since the watch started.
        std_deg, rate_rms_rad_s, swings, frequency_hz: the axis's window (oscillation).
        std_limit_deg, rate_limit_rad_s: the limits it crossed.
        window_s: the window's length of samples [s].
        baseline: per axis (std_deg, rate_rms_rad_s) of the baseline, or None if not
            complete.
    """

    kind: str
    t_s: float
    axis: str
    tilt_deg: float
    tilt_max_deg: float
    std_deg: float
    rate_rms_rad_s: float
    swings: int
    frequency_hz: float
    std_limit_deg: float
    rate_limit_rad_s: float
    window_s: float
    baseline: dict | None

    def describe(self) -> str:
        """One line, with the figures."""
        if self.kind == "tilt":
            return (f"tilt {self.tilt_deg:.1f} deg above the limit {self.std_limit_deg:g} deg "
                    "(--max-tilt)")
        base = ""
        if self.baseline is not None:
            b = self.baseline[self.axis]
            base = f"; hold baseline {b[0]:.1f} deg, {b[1]:.2f} rad/s"
        return (f"{self.axis} rings at {self.frequency_hz:.1f} Hz: {self.axis} std "
                f"{self.std_deg:.1f} deg (limit {self.std_limit_deg:.1f}), {self.axis} rate RMS "
                f"{self.rate_rms_rad_s:.2f} rad/s (limit {self.rate_limit_rad_s:.2f}), "
                f"{self.swings} swings in {self.window_s:.1f} s; tilt max "
                f"{self.tilt_max_deg:.1f} deg{base}")

    def as_json(self) -> dict:
        return asdict(self)


def roll_pitch(w: float, x: float, y: float, z: float) -> tuple[float, float]:
    """3-2-1 roll and pitch [rad] of a quaternion (w, x, y, z) body FRD -> NED (normalized
    here), as :func:`rcac_companion.records.attitude.quaternion_to_euler321`."""
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z))))
    return roll, pitch


def tilt_deg(roll_rad: float, pitch_rad: float) -> float:
    """Angle between body z and the vertical [deg] from 3-2-1 roll and pitch [rad]."""
    c = math.cos(roll_rad) * math.cos(pitch_rad)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _sides(rate: np.ndarray, h: float) -> np.ndarray:
    """The side of +-h each sample last passed (1, -1; 0 before the first)."""
    side = np.where(rate > h, 1, np.where(rate < -h, -1, 0))
    idx = np.maximum.accumulate(np.where(side != 0, np.arange(side.size), 0))
    state = side[idx]
    state[: int(np.argmax(side != 0)) if np.any(side != 0) else side.size] = 0
    return state


def swings(rate: np.ndarray, h: float) -> int:
    """Sign changes of ``rate`` past +-``h`` (a Schmitt trigger: values inside count as the
    last side passed)."""
    side = np.where(rate > h, 1, np.where(rate < -h, -1, 0))
    side = side[side != 0]
    return int(np.count_nonzero(np.diff(side))) if side.size > 1 else 0


def sustain_ratio(rate: np.ndarray, h: float) -> float:
    """How sustained an oscillation is: the mean peak |rate| of the last two complete
    half-cycles (runs between swings past +-h) over the largest complete one's (1 for a
    steady or growing oscillation, the decay over the window for a transient; 0 with
    fewer than two complete half-cycles)."""
    state = _sides(rate, h)
    starts = np.flatnonzero(np.diff(state) != 0) + 1
    if state.size and state[0] != 0:
        starts = np.concatenate(([0], starts))
    if starts.size < 3:
        return 0.0
    peaks = np.maximum.reduceat(np.abs(rate), starts)[:-1]  # the last one is not complete
    peaks = peaks[state[starts[:-1]] != 0]
    if peaks.size < 2:
        return 0.0
    return float(np.mean(peaks[-2:]) / np.max(peaks))


def window_figures(angle_rad: np.ndarray, rate_rad_s: np.ndarray, h: float
                   ) -> tuple[float, float, int, float]:
    """(std [deg], rate RMS about its mean [rad/s], swings past +-h, :func:`sustain_ratio`)
    of one window."""
    std = math.degrees(float(np.std(angle_rad)))
    r = rate_rad_s - float(np.mean(rate_rad_s))
    rms = math.sqrt(float(np.dot(r, r)) / r.size)
    if not math.isfinite(h):
        return std, rms, 0, 0.0
    return std, rms, swings(r, h), sustain_ratio(r, h)


class RingingWatch:
    """The watch over one flight (see the module docstring).

    :meth:`feed` every sample (from :meth:`start` on), :meth:`baseline_from` once; the
    first time a limit is crossed :attr:`verdict` is set (and stays). :meth:`report` gives
    the figures of the whole watch.
    """

    def __init__(self, limits: RingingLimits | None = None) -> None:
        self.limits = limits or RingingLimits()
        self.verdict: RingingVerdict | None = None
        self.started_s: float | None = None
        self._baseline_t0: float | None = None
        self.baseline: dict | None = None
        self._base: list[tuple[float, float, float, float]] = []
        self._buf = np.empty((1024, 5))  # rows t, roll, pitch, p, q; the window is [_lo, _n)
        self._lo = self._n = 0
        self._next_check = -math.inf
        self.tilt_max_deg = 0.0
        self.samples = 0
        self.worst = {a: {"std_deg": 0.0, "rate_rms_rad_s": 0.0, "swings": 0} for a in AXES}
        self.last_t: float | None = None

    # ------------------------------------------------------------------ limits
    def limit(self, axis: str) -> tuple[float, float]:
        """(std limit [deg], rate-RMS limit [rad/s]) of an axis now."""
        lim = self.limits
        if self.baseline is None:
            return lim.std_ceiling_deg, lim.rate_ceiling_rad_s
        b_std, b_rate = self.baseline[axis]
        return (min(max(lim.growth * b_std, lim.std_floor_deg), lim.std_ceiling_deg),
                min(max(lim.growth * b_rate, lim.rate_floor_rad_s), lim.rate_ceiling_rad_s))

    # ------------------------------------------------------------------ input
    def start(self, t_s: float) -> None:
        """Watch from flight time ``t_s`` on (samples before it are ignored)."""
        if self.started_s is None:
            self.started_s = t_s

    def baseline_from(self, t_s: float) -> None:
        """Take the baseline over [t_s, t_s + baseline_s) (once; later calls are ignored)."""
        if self._baseline_t0 is None:
            self._baseline_t0 = t_s
            self.start(t_s)

    def feed(self, t_s: float, roll_rad: float, pitch_rad: float, p_rad_s: float,
             q_rad_s: float) -> RingingVerdict | None:
        """One sample; returns the verdict if this sample trips the watch (only once)."""
        if self.started_s is None or t_s < self.started_s or not all(
                math.isfinite(v) for v in (roll_rad, pitch_rad, p_rad_s, q_rad_s)):
            return None
        if self.last_t is not None and t_s <= self.last_t:
            return None  # the same sample again
        self.last_t = t_s
        self.samples += 1
        lim = self.limits
        tilt = tilt_deg(roll_rad, pitch_rad)
        self.tilt_max_deg = max(self.tilt_max_deg, tilt)
        self._append((t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s), t_s - lim.window_s)
        self._take_baseline(t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s)
        if self.verdict is not None:
            self._check(t_s, tilt, record_only=True)
            return None
        if lim.max_tilt_deg > 0.0 and tilt >= lim.max_tilt_deg:
            self.verdict = RingingVerdict("tilt", t_s, "", tilt, self.tilt_max_deg, 0.0, 0.0,
                                          0, 0.0, lim.max_tilt_deg, 0.0, 0.0, self.baseline)
            return self.verdict
        return self._check(t_s, tilt)

    def _append(self, row: tuple, oldest_s: float) -> None:
        if self._n == len(self._buf):  # full: move the window to the front (or grow)
            keep = self._buf[self._lo:self._n].copy()
            if len(keep) > len(self._buf) // 2:
                self._buf = np.empty((2 * len(self._buf), 5))
            self._buf[:len(keep)] = keep
            self._lo, self._n = 0, len(keep)
        self._buf[self._n] = row
        self._n += 1
        while self._buf[self._lo, 0] <= oldest_s:
            self._lo += 1

    @property
    def window(self) -> np.ndarray:
        """(k, 5) the samples of the window: t [s], roll, pitch [rad], p, q [rad/s]."""
        return self._buf[self._lo:self._n]

    def _take_baseline(self, t_s, roll, pitch, p, q) -> None:
        t0 = self._baseline_t0
        if t0 is None or self.baseline is not None or t_s < t0:
            return
        if t_s < t0 + self.limits.baseline_s:
            self._base.append((roll, pitch, p, q))
            return
        if len(self._base) < 5:
            return
        a = np.asarray(self._base)
        self.baseline = {}
        for i, axis in enumerate(AXES):
            std, rms, _, _ = window_figures(a[:, i], a[:, 2 + i], math.inf)
            self.baseline[axis] = (std, rms)
        self._base = []

    def _check(self, t_s: float, tilt: float, record_only: bool = False
               ) -> RingingVerdict | None:
        lim = self.limits
        if t_s < self._next_check:
            return None
        self._next_check = t_s + lim.check_interval_s
        w = self.window
        span = float(w[-1, 0] - w[0, 0])
        if span < FULL_WINDOW * lim.window_s:
            return None  # judged on whole windows only (a partial one is a transient's)
        for i, axis in enumerate(AXES):
            std_lim, rate_lim = self.limit(axis)
            std, rms, n, ratio = window_figures(w[:, 1 + i], w[:, 3 + i], 0.5 * rate_lim)
            worst = self.worst[axis]
            worst["std_deg"] = max(worst["std_deg"], std)
            worst["rate_rms_rad_s"] = max(worst["rate_rms_rad_s"], rms)
            worst["swings"] = max(worst["swings"], n)
            if record_only or self.verdict is not None:
                continue
            if (std >= std_lim and rms >= rate_lim and n >= lim.min_swings
                    and ratio >= lim.sustain):
                freq = rms / (2.0 * math.pi * math.radians(std)) if std > 0 else 0.0
                self.verdict = RingingVerdict("oscillation", t_s, axis, tilt, self.tilt_max_deg,
                                              std, rms, n, freq, std_lim, rate_lim, span,
                                              self.baseline)
        return None if record_only else self.verdict

    # ------------------------------------------------------------------ output
    def calm(self, seconds: float = 1.0, max_tilt_deg: float = 10.0) -> bool:
        """Whether the last ``seconds`` of samples are calm enough to land: tilt under
        ``max_tilt_deg`` and both angles' std under the floor (used after an abort; the
        rates are not asked: PX4's defaults on a vehicle with slow motors kept a small fast
        roll oscillation, 1 rad/s at under 7 deg of tilt, for seconds after the restore)."""
        if self.last_t is None:
            return False
        w = self.window[self.window[:, 0] > self.last_t - seconds]
        if len(w) < 3:
            return False
        if max(tilt_deg(r, p) for r, p in w[:, 1:3]) >= max_tilt_deg:
            return False
        return bool(np.all(np.degrees(np.std(w[:, 1:3], axis=0)) < self.limits.std_floor_deg))

    def report(self) -> dict:
        """The watch's figures (the ``ringing`` of ``fly --json``)."""
        lim = self.limits
        return {
            "limits": asdict(lim),
            "verdict": None if self.verdict is None else self.verdict.as_json(),
            "reason": None if self.verdict is None else self.verdict.describe(),
            "samples": self.samples,
            "tilt_max_deg": round(self.tilt_max_deg, 3),
            "worst_window": {a: {k: round(v, 4) if isinstance(v, float) else v
                                 for k, v in self.worst[a].items()} for a in AXES},
            "baseline": None if self.baseline is None else {
                a: {"std_deg": round(s, 4), "rate_rms_rad_s": round(r, 4)}
                for a, (s, r) in self.baseline.items()},
            "limits_now": {a: dict(zip(("std_deg", "rate_rms_rad_s"), self.limit(a),
                                       strict=True)) for a in AXES},
        }


def mission_tilt_deg(reference, duration_s: float, gravity_m_s2: float = 9.80665,
                     step_s: float = 0.05) -> float:
    """The tilt a mission's reference asks for [deg]: atan(|a_xy| / (g - a_z)) at its
    largest, with the reference acceleration from differences of the reference velocity
    (``reference(t) -> (position, velocity)``, NED). A waypoint step (velocity zero) asks
    for none: how hard PX4 flies a step is its own gains' and limits' business."""
    ts = np.arange(0.0, duration_s + step_s, step_s)
    vel = np.array([reference(float(t))[1] for t in ts])
    if len(ts) < 3:
        return 0.0
    acc = np.gradient(vel, step_s, axis=0)
    horizontal = np.hypot(acc[:, 0], acc[:, 1])
    vertical = np.maximum(gravity_m_s2 - acc[:, 2], 1e-3)  # NED: z down, thrust holds g - a_z
    return float(np.degrees(np.max(np.arctan2(horizontal, vertical))))


def watch_samples(t_s: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray,
                  p_rad_s: np.ndarray, q_rad_s: np.ndarray, baseline_from_s: float,
                  start_s: float | None = None, limits: RingingLimits | None = None
                  ) -> RingingWatch:
    """Run a watch over arrays (a recording, a synthetic signal); returns it."""
    watch = RingingWatch(limits)
    watch.start(baseline_from_s if start_s is None else start_s)
    watch.baseline_from(baseline_from_s)
    for row in zip(t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s, strict=True):
        watch.feed(*(float(v) for v in row))
    return watch


def check_mission_tilt(reference, duration_s: float, limits: RingingLimits | None,
                       name: str) -> float:
    """Refuse, before take-off, a mission whose reference needs a tilt within TILT_MARGIN_DEG
    of the tilt limit (:func:`mission_tilt_deg`); returns the tilt it needs [deg]."""
    need = mission_tilt_deg(reference, duration_s)
    if limits is not None and limits.max_tilt_deg > 0.0 and \
            need > limits.max_tilt_deg - TILT_MARGIN_DEG:
        raise RcacError(f"mission {name!r} needs {need:.1f} deg of tilt, less than "
                        f"{TILT_MARGIN_DEG:g} deg under the tilt limit {limits.max_tilt_deg:g} "
                        "deg: raise --max-tilt or slow the mission; refused before take-off")
    return need

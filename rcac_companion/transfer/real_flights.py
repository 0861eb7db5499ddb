"""Predicting real flights: a real flight's setpoints and parameters flown in the target
model, scored the way the real flight is scored.

For each real flight (a PX4 ULog, ``.ulg.gz``, an ``.npz`` extract of one, or the app's own
MCAP recording):

1. **The mission and its start** (:func:`find_mission_start`). The app's recordings carry
   both: the mission file (attachment ``mission.toml``) and the log time at which ``fly``
   started it (its event ``mission NAME starts``), and the window ``fly`` scored. A ULog
   carries neither: the recorded setpoint stream (trajectory_setpoint, while in Offboard) is
   aligned with the mission's reference by least squares over the start time, the offset of
   the mission's origin and the ratio of the log's clock to the sender's, over the scored
   span of mission time (0-60 s); the start then moves to the setpoint stream's own edge
   nearest the fit (within :data:`SNAP_S`): the end of the hold for a mission that moves from
   its start (the helix), the arrival at the first point for one that holds still there (a
   waypoint). A fit whose residual is above :data:`FIT_TOLERANCE_M` is refused.
2. **The flight**: the estimate (vehicle_local_position) and the setpoint sent (held onto the
   estimate's times), read by :func:`rcac_companion.records.read_log.read_flight_log`; the
   score is the horizontal, x, y, z and yaw RMS of estimate minus setpoint over mission time
   [settle_s, settle_s + score_s] (10-60 s; an app recording: the window ``fly`` scored),
   time-weighted (:func:`records.metrics.error_stats`). Attitude: roll and pitch standard
   deviation, the largest tilt, roll- and pitch-rate RMS over the same window.
3. **The prediction**: the target model (:func:`rcac_companion.transfer.target.fly_target`)
   hovering at the setpoint of the hold before the mission (or at its first setpoint when
   there is none), flying the recorded setpoint stream from there
   (:func:`rcac_companion.missions.sampled_mission`, position only, as the flights were
   flown), with the PX4 parameters the flight flew (the log's parameters at the start of the
   hold), on the given vehicle profile and environment; scored on the model's *estimate*
   (what its controller saw) over the same window, mean over seeds.

Nothing of the real flight but its setpoints, its parameters and its start enters the
prediction: the model's numbers are set beforehand (vehicle profile, sensors, estimator,
command delay). Times are the log's seconds, positions local NED [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rcac_companion.errors import RcacError
from sim.px4_parameters import CONTROL_PARAMETERS

if TYPE_CHECKING:
    from rcac_companion.missions import Mission
    from rcac_companion.records.flight_log import FlightLog

AXES = ("horizontal", "x", "y", "z", "yaw")
ATTITUDE = ("roll_std_deg", "pitch_std_deg", "tilt_max_deg", "roll_rate_rms", "pitch_rate_rms")
MOVING_M = 1e-4  # a setpoint change smaller than this between samples is no motion [m]
MIN_HOLD_S = 0.5  # a setpoint still for this long is a hold (or an arrival) [s]
FIT_TOLERANCE_M = 0.05  # the largest RMS of setpoint minus fitted mission accepted [m]
FIT_MIN_S = 10.0  # the shortest span of mission time a start is fitted over [s]
FIT_STEP_S = 0.05  # the mission's reference is sampled this often over the span [s]
COARSE_STEP_S = 0.1  # first pass: starts this far apart [s], at each of COARSE_RATIOS
COARSE_RATIOS = (1.0, 0.975, 1.025, 0.95, 1.05)
FINE_HALF_S = 1.0  # second pass: every clock ratio, starts within this of the first's [s]
MID_STEP_S = 0.05  # ... this far apart [s]
FINE_STEP_S = 0.01  # third pass: starts this far apart around the second's best [s]
CLOCK_RATIOS = np.round(np.arange(0.95, 1.05 + 1e-9, 0.0025), 6)  # log s per mission s tried
STEP_TOLERANCE_M = 0.5  # a waypoint's step flown this close to the mission's (take-off error) [m]
FIT_COVER = 0.9  # a fitted span needs a setpoint at this share of its samples
TIE_M = 1e-5  # fits this close to the best are equally good [m]
SNAP_S = 0.5  # the fitted start moves to the setpoints' own edge within this [s]
SEARCH_ORDER = ("helix", "waypoint")  # tried in turn when neither log nor user names one


@dataclass
class RealFlight:
    """A real flight prepared for the comparison (times in the log's seconds).

    Attributes:
        path, label: the file and its name in tables (the file's stem).
        hold_start_s, mission_start_s: start of the hold at the mission's start point and of
            the mission itself.
        window: the scored interval (mission time settle_s .. settle_s + score_s).
        parameters: the PX4 control parameters flown (name -> value).
        setpoint_t, setpoint: the setpoint stream from the hold on (n,), (n, 3) NED [m].
        yaw_setpoint: the median yaw setpoint from the hold on [rad].
        real: RMS per axis (:data:`AXES`) and attitude figures (:data:`ATTITUDE`).
        estimator_error: the flight's own estimate minus truth, when its log has the truth.
        start: the mission and how its start was found (:class:`MissionStart`).
    """

    path: Path
    label: str
    hold_start_s: float
    mission_start_s: float
    window: tuple[float, float]
    parameters: dict[str, float]
    setpoint_t: np.ndarray
    setpoint: np.ndarray
    yaw_setpoint: float
    real: dict[str, float | None] = field(default_factory=dict)
    estimator_error: tuple[np.ndarray, np.ndarray] | None = None
    start: MissionStart | None = None


def recorded_estimator_error(path: Path, log) -> tuple[np.ndarray, np.ndarray] | None:
    """The flight's own estimator error, when the log has the simulator's ground truth
    (vehicle_local_position_groundtruth, as PX4 SITL logs it): ``(t_s (m,), error (m, 6))``,
    estimate minus truth (position, velocity; NED) on the log's time, the constant offset
    between the two local origins removed (the mean over the airborne part). None without
    ground truth."""
    ulog = _open_raw(path)
    if ulog is None:
        return None
    try:
        truth = ulog.get_dataset("vehicle_local_position_groundtruth").data
        est = ulog.get_dataset("vehicle_local_position").data
    except (IndexError, KeyError, ValueError):
        return None
    te = (np.asarray(est["timestamp"], dtype=np.int64) - ulog.start_timestamp) / 1e6
    tt = (np.asarray(truth["timestamp"], dtype=np.int64) - ulog.start_timestamp) / 1e6
    cols = ("x", "y", "z", "vx", "vy", "vz")
    err = np.column_stack([np.asarray(est[c], dtype=float) - np.interp(te, tt, truth[c])
                           for c in cols])
    airborne = np.zeros(te.size, dtype=bool)
    for a, b in log.airborne_intervals:
        airborne |= (te >= a) & (te <= b)
    if airborne.sum() < 10:
        return None
    err[:, :3] -= np.nanmean(err[airborne, :3], axis=0)
    ok = np.all(np.isfinite(err), axis=1)
    return te[ok], err[ok]


def _open_raw(path: Path):
    """The log's topics (pyulog's ULog, or an .npz extract read like one); None if the
    file is neither."""
    from rcac_companion.records.ulog_extract import UlogExtract

    if path.suffix == ".npz":
        return UlogExtract(path)
    import gzip
    import tempfile

    from pyulog import ULog

    topics = ["vehicle_local_position", "vehicle_local_position_groundtruth"]
    try:
        if path.name.endswith(".gz"):
            with tempfile.NamedTemporaryFile(suffix=".ulg") as tmp:
                with gzip.open(path, "rb") as src:
                    tmp.write(src.read())
                tmp.flush()
                return ULog(tmp.name, message_name_filter_list=topics)
        return ULog(str(path), message_name_filter_list=topics)
    except Exception:  # noqa: BLE001 - the flight itself was read; no truth, no replay
        return None


# -- the mission and its start ---------------------------------------------------------------


@dataclass(frozen=True)
class MissionStart:
    """Where a flight's mission starts in its log, and how sure that is (times: the log's
    seconds; positions local NED [m]).

    Attributes:
        mission: the mission flown (its reference r(t), local NED from the mission's origin).
        start_s: log time of mission time 0.
        hold_start_s: start of the last hold (a still setpoint for at least
            :data:`MIN_HOLD_S`) before the mission: at its start point (the helix) or at the
            point before a step; ``start_s`` when the setpoint moved up to the start (the app's
            waypoint flights arrive along a line).
        method: ``"recorded"`` (the app's recording says where ``fly`` started the mission) or
            ``"fitted"`` (the setpoints aligned with the mission's reference).
        residual_m: RMS over the fitted span of setpoint minus (reference + offset) [m]; for a
            recorded start the same, at the recorded start, as a check.
        offset_ned_m: the mission's origin in the log's local frame (NED [m]).
        clock_ratio: log seconds per mission second of the fit (1 for a recorded start).
        fitted_start_s: the least-squares start before it moved to the setpoint stream's own
            edge (None for a recorded start).
        ambiguous_s: later starts, up to this much later, fit as well [s] (a reference that
            holds still over the span, as a waypoint's does, cannot place its start within
            the hold: the earliest is taken).
        span_s: mission time the residual is taken over [s].
        window: the scored window the recording carries (log s), else None.
        step_error_m: a fitted reference that holds still from its start (a waypoint): how
            far the setpoint's own step to it (from the last hold before it, in any mode, or
            from the log's first setpoint) is from the mission's step r(0) - r(0-) [m]; a
            hover that never stepped there is no waypoint flight. None otherwise.
    """

    mission: Mission
    start_s: float
    hold_start_s: float
    method: str
    residual_m: float
    offset_ned_m: tuple[float, float, float]
    clock_ratio: float = 1.0
    fitted_start_s: float | None = None
    ambiguous_s: float = 0.0
    span_s: float = 0.0
    window: tuple[float, float] | None = None
    step_error_m: float | None = None

    @property
    def fits(self) -> bool:
        """The fit is accepted: residual within :data:`FIT_TOLERANCE_M` and, for a still
        reference, the step within :data:`STEP_TOLERANCE_M` (a recorded start always)."""
        if self.method == "recorded":
            return True
        return self.residual_m <= FIT_TOLERANCE_M and (
            self.step_error_m is None or self.step_error_m <= STEP_TOLERANCE_M)

    def misfit(self) -> str:
        """Why the fit is refused, for an error line."""
        if self.residual_m > FIT_TOLERANCE_M:
            return (f"{self.residual_m:.3f} m RMS off at best over {self.span_s:.0f} s of it; "
                    f"at most {FIT_TOLERANCE_M:g} m")
        return (f"it holds still there, but got there by a step {self.step_error_m:.2f} m off "
                f"the mission's; at most {STEP_TOLERANCE_M:g} m")

    def as_json(self) -> dict:
        """Plain data for ``validate --against --json``."""
        return {"mission": self.mission.name, "method": self.method, "start_s": self.start_s,
                "hold_start_s": self.hold_start_s, "residual_m": self.residual_m,
                "offset_ned_m": list(self.offset_ned_m), "clock_ratio": self.clock_ratio,
                "fitted_start_s": self.fitted_start_s, "ambiguous_s": self.ambiguous_s,
                "span_s": self.span_s, "step_error_m": self.step_error_m,
                "recorded_window_s": list(self.window) if self.window else None}

    def describe(self) -> str:
        """One line for people: the mission, how its start was found and how well it fits."""
        if self.method == "recorded":
            text = (f"{self.mission.name}, start recorded by fly at {self.start_s:.2f} s "
                    f"(setpoints {self.residual_m:.3f} m RMS off the mission over "
                    f"{self.span_s:.0f} s)")
        else:
            text = (f"{self.mission.name}, start fitted at {self.start_s:.2f} s (setpoints "
                    f"{self.residual_m:.3f} m RMS off the mission over {self.span_s:.0f} s, "
                    f"clock x{self.clock_ratio:.4g}")
            if self.fitted_start_s is not None and abs(self.fitted_start_s - self.start_s) >= 0.005:
                text += (f"; least squares {self.fitted_start_s:.3f} s, moved to the "
                         "setpoints' own edge")
            if self.step_error_m is not None:
                text += f"; stepped there {self.step_error_m:.2f} m off the mission's step"
            text += ")"
        if self.ambiguous_s > 0.0:
            text += (f"; the reference holds still: starts up to {self.ambiguous_s:.1f} s "
                     "later fit as well, the earliest is taken")
        return text


def find_mission_start(log: FlightLog, mission: Mission | None = None, settle_s: float = 10.0,
                       score_s: float = 50.0) -> MissionStart:
    """The mission of ``log`` and where it starts (see the module docstring).

    ``mission``: the mission flown (``--mission``); None: the app's recording's own, else
    each of :data:`SEARCH_ORDER` in turn, the first that fits. The fit spans mission time
    [0, settle_s + score_s] [s].

    Raises:
        RcacError: one line: the recording flew another mission than ``mission``; no Offboard
            stretch long enough; the setpoints fit no mission tried.
    """
    recorded = _recorded_mission(log)
    if recorded is not None:
        flown, start = recorded
        if mission is not None and mission.name != flown.name:
            raise RcacError(f"{log.source}: the recording flew the {flown.name} mission, not "
                            f"{mission.name} (leave --mission out: the app's recordings carry "
                            "their mission)")
        if start is not None:
            return _recorded_start(log, flown, start, settle_s + score_s)
        mission = flown  # a recording without the start event: fitted, on its own mission
    span = settle_s + score_s
    if mission is not None:
        fit = _fit_start(log, mission, span)
        if not fit.fits:
            raise RcacError(f"{log.source}: the setpoints do not fit the {mission.name} "
                            f"mission ({fit.misfit()}): give the mission flown with --mission")
        return fit
    from rcac_companion.missions import load_mission

    tried = []
    for name in SEARCH_ORDER:
        try:
            fit = _fit_start(log, load_mission(name), span)
        except RcacError as exc:  # e.g. too short for one mission's span: try the next
            tried.append(f"the {name} mission ({str(exc).split(': ', 1)[-1]})")
            continue
        if fit.fits:
            return fit
        tried.append(f"the {name} mission ({fit.misfit()})")
    raise RcacError(f"{log.source}: the setpoints fit neither {' nor '.join(tried)}; "
                    "--mission FILE names the mission flown")


def _recorded_mission(log: FlightLog) -> tuple[Mission, float | None] | None:
    """(mission, start or None) of the app's own recording: the mission from its
    ``mission.toml`` attachment (or the built-in of the recorded name), the start from the
    ``mission NAME starts`` event ``fly`` logs at mission time 0. None for any other log."""
    name = log.metadata.get("mission_name") if log.kind == "mcap" else None
    if not name:
        return None
    mission = _attached_mission(log.source, name)
    if mission is None:
        from rcac_companion.missions import BUILTIN_MISSIONS, load_mission

        if name not in BUILTIN_MISSIONS:
            return None
        mission = load_mission(name)
    starts = [t for t, _, text in log.events if text.startswith(f"mission {name} starts")]
    return mission, (float(starts[0]) if starts else None)


def _attached_mission(path: Path, name: str) -> Mission | None:
    """The mission file attached to an MCAP recording (``mission.toml``), named ``name`` as
    the recording names it (a file without a name is named by its stem), or None."""
    import dataclasses
    import tempfile

    from rcac_companion.missions import load_mission
    from rcac_companion.records.mcap_scan import scan_mcap

    try:
        attachments = scan_mcap(path, frozenset()).attachments
    except RcacError:  # e.g. a gzipped recording: read unpacked, not here
        return None
    attached = [a for a in attachments if a.name == "mission.toml"]
    if not attached:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "mission.toml"
        file.write_bytes(attached[0].data)
        try:
            mission = load_mission(str(file))
        except RcacError:
            return None
    return dataclasses.replace(mission, name=name, source=f"{path} (attachment mission.toml)")


def _recorded_start(log: FlightLog, mission: Mission, start: float, span: float
                    ) -> MissionStart:
    """The app's recorded start, with the residual of its setpoints against the mission
    (offset fitted) over the recorded window (or ``span`` s) as a check."""
    end = log.scoring_window[1] if log.scoring_window else start + span
    sel = (log.t >= start) & (log.t <= end) & np.all(np.isfinite(log.position_setpoint), axis=1)
    residual, offset = math.nan, (math.nan,) * 3
    if sel.sum() >= 2:
        x = log.position_setpoint[sel] - mission.reference(log.t[sel] - start)[0]
        off = x.mean(axis=0)
        residual = float(np.sqrt(np.mean(np.sum((x - off) ** 2, axis=1))))
        offset = tuple(float(v) for v in off)
    spans = _offboard_spans(log)
    a, b = next(((a, b) for a, b in spans if a <= start <= b), (log.t[0], log.t[-1]))
    return MissionStart(mission=mission, start_s=start,
                        hold_start_s=_hold_start(_still_runs(log, a, b), start),
                        method="recorded", residual_m=residual, offset_ned_m=offset,
                        span_s=float(end - start), window=log.scoring_window)


def _offboard_spans(log: FlightLog) -> list[tuple[float, float]]:
    """(start, end) [log s] of each Offboard stretch; the whole log if it has no modes."""
    last = float(log.t[-1])
    spans = [(float(s.start_s), min(float(s.end_s), last)) for s in log.modes
             if s.name.lower() == "offboard"]
    return spans or [(float(log.t[0]), last)]


def _still_runs(log: FlightLog, a: float, b: float) -> list[tuple[float, float]]:
    """(first, last) sample times [s] of each stretch in [a, b] during which the setpoint did
    not move (steps under :data:`MOVING_M`) for at least :data:`MIN_HOLD_S`."""
    t, sp = log.t, log.position_setpoint
    sel = np.flatnonzero((t >= a) & (t <= b) & np.all(np.isfinite(sp), axis=1))
    if sel.size < 3:
        return []
    still = np.linalg.norm(np.diff(sp[sel], axis=0), axis=1) < MOVING_M
    edges = np.diff(np.concatenate(([0], still.astype(np.int8), [0])))
    runs = zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))
    out = [(float(t[sel[i]]), float(t[sel[j]])) for i, j in runs]
    return [(t0, t1) for t0, t1 in out if t1 - t0 >= MIN_HOLD_S]


def _hold_start(runs: list[tuple[float, float]], start: float) -> float:
    """Start of the last hold that began before ``start`` (it may go on past it: a mission
    that holds still at its start point); ``start`` if there is none."""
    before = [t0 for t0, _ in runs if t0 < start - 1e-9]
    return before[-1] if before else start


def _fit_residuals(t: np.ndarray, sp: np.ndarray, taus: np.ndarray, ratio: float,
                   s: np.ndarray, ref: np.ndarray, end: float) -> tuple[np.ndarray, np.ndarray]:
    """RMS residual (n,) [m] and offset (n, 3) [m] of the held setpoint ``sp`` (on ``t``) at
    log times ``tau + ratio * s`` against ``ref`` (m, 3) plus the best offset, over the
    samples that have a setpoint; inf where the span leaves [t[0], end] or has a setpoint at
    fewer than :data:`FIT_COVER` of its samples (a stream with gaps still fits)."""
    res = np.full(taus.size, np.inf)
    off = np.full((taus.size, 3), np.nan)
    for k in range(0, taus.size, 128):  # blocks of (128, m, 3): a few MB
        q = taus[k:k + 128, None] + ratio * s[None, :]
        idx = np.searchsorted(t, q, side="right") - 1
        x = sp[np.clip(idx, 0, None)] - ref[None]
        have = np.isfinite(x).all(axis=2)
        count = have.sum(axis=1)
        x = np.where(have[..., None], x, 0.0)
        o = x.sum(axis=1) / np.maximum(count, 1)[:, None]
        sq = np.where(have, np.sum((x - o[:, None]) ** 2, axis=2), 0.0)
        r = np.sqrt(sq.sum(axis=1) / np.maximum(count, 1))
        ok = ~((idx < 0) | (q > end + 1e-6)).any(axis=1) & (count >= FIT_COVER * s.size)
        res[k:k + 128] = np.where(ok, r, np.inf)
        off[k:k + 128] = o
    return res, off


def _best(res: np.ndarray, taus: np.ndarray, ratios: np.ndarray) -> int:
    """Index of the best fit: the least residual; fits within :data:`TIE_M` of it are equal,
    and of those the clock ratio nearest 1, then the earliest start, wins."""
    ties = np.flatnonzero(res <= res.min() + TIE_M)
    return int(min(ties, key=lambda i: (round(abs(ratios[i] - 1.0), 9), taus[i])))


def _fit_start(log: FlightLog, mission: Mission, span: float) -> MissionStart:
    """Least-squares start of ``mission`` in the setpoints of ``log`` (start, offset, clock
    ratio), over ``span`` s of mission time, then moved to the setpoints' own edge within
    :data:`SNAP_S`: the end of a hold for a reference that moves from its start, the start of
    one (the arrival) for a reference that holds still there. ``residual_m`` says how well it
    fits. When no Offboard stretch is ``span`` long (a flight cut short) shorter spans are
    tried, down to :data:`FIT_MIN_S`, the first that fits kept (else the best)."""
    spans = _offboard_spans(log)
    longest = max(b - a for a, b in spans)
    if longest < FIT_MIN_S:
        raise RcacError(f"{log.source}: no Offboard stretch of at least {FIT_MIN_S:g} s to find "
                        f"the {mission.name} mission in (the longest: {longest:.1f} s)")
    if longest >= span:
        return _fit_over(log, mission, spans, span)
    tries = [x for x in (longest, 0.75 * longest, 0.5 * longest, 0.25 * longest)
             if x >= FIT_MIN_S]
    fits = []
    for x in tries:
        fits.append(_fit_over(log, mission, spans, x))
        if fits[-1].fits:
            break
    return min(fits, key=lambda f: (not f.fits, f.residual_m))


def _fit_over(log: FlightLog, mission: Mission, spans: list[tuple[float, float]],
              span: float) -> MissionStart:
    """:func:`_fit_start` over one ``span`` [s] of mission time, in the Offboard ``spans``."""
    t, sp = log.t, log.position_setpoint
    s = np.arange(0.0, span + 1e-9, FIT_STEP_S)
    ref = mission.reference(s)[0]
    # a reference that holds still over the span has no clock to fit: the log's is taken
    still_ref = bool(np.ptp(ref, axis=0).max() < MOVING_M)
    coarse_ratios, clock_ratios = ((1.0,), np.array([1.0])) if still_ref else (COARSE_RATIOS,
                                                                                 CLOCK_RATIOS)
    coarse = []  # (taus, ratios, residuals, Offboard stretch) per stretch and ratio
    for a, b in spans:
        for ratio in coarse_ratios:
            if b - a >= ratio * span:
                taus = np.arange(a, b - ratio * span + 1e-6, COARSE_STEP_S)
                res, _ = _fit_residuals(t, sp, taus, float(ratio), s, ref, b)
                coarse.append((taus, np.full(taus.size, ratio), res, (a, b)))
    taus, ratios, res = (np.concatenate([c[n] for c in coarse]) for n in range(3))
    if not np.isfinite(res).any():
        raise RcacError(f"{log.source}: no setpoints over {span:.0f} s of Offboard to find the "
                        f"{mission.name} mission in")
    i = _best(res, taus, ratios)
    block = np.concatenate([np.full(c[0].size, k) for k, c in enumerate(coarse)])
    c_taus, _, c_res, (a, b) = coarse[block[i]]  # the stretch and ratio of the best
    j = tied = i - int(np.flatnonzero(block == block[i])[0])
    while tied + 1 < c_res.size and c_res[tied + 1] <= res[i] + TIE_M:
        tied += 1
    ambiguous = float(c_taus[tied] - c_taus[j])
    # fine: the clock ratio and the start to MID_STEP_S within FINE_HALF_S of the coarse
    # best, then the start to FINE_STEP_S beside the best ratio and its neighbours
    rows = []
    grids = [(clock_ratios, taus[i], FINE_HALF_S, MID_STEP_S)]
    for ratios, centre, half, step in grids:
        for ratio in ratios:
            lo, hi = max(a, centre - half), min(b - ratio * span + 1e-6, centre + half)
            f_taus = np.arange(lo, hi + 1e-9, step)
            if f_taus.size:
                rows.append((f_taus, np.full(f_taus.size, ratio),
                             *_fit_residuals(t, sp, f_taus, float(ratio), s, ref, b)))
        if len(grids) == 1:
            f_taus, f_ratio, f_res, _ = (np.concatenate([r[n] for r in rows]) for n in range(4))
            m = _best(f_res, f_taus, f_ratio)
            near = clock_ratios[np.abs(clock_ratios - f_ratio[m]) < 0.003]
            grids.append((near, float(f_taus[m]), MID_STEP_S, FINE_STEP_S))
    f_taus, f_ratio, f_res, f_off = (np.concatenate([r[n] for r in rows]) for n in range(4))
    m = _best(f_res, f_taus, f_ratio)
    fitted, ratio, residual = float(f_taus[m]), float(f_ratio[m]), float(f_res[m])
    runs = _still_runs(log, a, b)
    moves = bool(np.linalg.norm(ref[1] - ref[0]) > MOVING_M)
    edges = [t1 for _, t1 in runs] if moves else [t0 for t0, _ in runs]
    near = [e for e in edges if abs(e - fitted) <= SNAP_S]
    start = min(near, key=lambda e: abs(e - fitted)) if near else fitted
    step_error = None
    if not moves:  # held still from its start: it must have got there by the mission's step
        # from the last hold before it (in any mode: PX4's Hold after the take-off publishes
        # its setpoint too), or the log's first setpoint
        left = [t1 for _, t1 in _still_runs(log, float(t[0]), start) if t1 < start - 1e-9]
        came_from = _setpoint_at(log, left[-1] if left else float(t[0]))
        step = mission.reference(0.0)[0][0] - mission.reference(-FIT_STEP_S)[0][0]
        step_error = float(np.linalg.norm(_setpoint_at(log, start) - came_from - step))
    return MissionStart(mission=mission, start_s=start, hold_start_s=_hold_start(runs, start),
                        method="fitted", residual_m=residual,
                        offset_ned_m=tuple(float(v) for v in f_off[m]), clock_ratio=ratio,
                        fitted_start_s=fitted, ambiguous_s=ambiguous, span_s=float(span),
                        step_error_m=step_error)


def _setpoint_at(log: FlightLog, t: float) -> np.ndarray:
    """The first finite (held) setpoint at or after log time ``t`` [s], NED [m]."""
    sp = log.position_setpoint
    ok = np.flatnonzero((log.t >= t - 1e-9) & np.all(np.isfinite(sp), axis=1))
    return sp[ok[0]] if ok.size else np.full(3, np.nan)


def _attitude_figures(t, euler, rates, window) -> dict[str, float | None]:
    if euler is None or rates is None:
        return dict.fromkeys(ATTITUDE)
    sel = (t >= window[0]) & (t <= window[1])
    if sel.sum() < 3:
        return dict.fromkeys(ATTITUDE)
    roll, pitch = euler[sel, 0], euler[sel, 1]
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
    w = rates[sel]
    return {"roll_std_deg": float(np.degrees(np.std(roll))),
            "pitch_std_deg": float(np.degrees(np.std(pitch))),
            "tilt_max_deg": float(tilt.max()),
            "roll_rate_rms": float(np.sqrt(np.mean(w[:, 0] ** 2))),
            "pitch_rate_rms": float(np.sqrt(np.mean(w[:, 1] ** 2)))}


def load_real_flight(path: Path, settle_s: float = 10.0, score_s: float = 50.0,
                     mission: Mission | None = None) -> RealFlight:
    """Read a real flight, find its mission's start (:func:`find_mission_start`; ``mission``
    as there) and score it over mission time [settle_s, settle_s + score_s] [s] (an app
    recording: the window ``fly`` scored); see the module docstring."""
    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    path = Path(path)
    log = read_flight_log(path)
    found = find_mission_start(log, mission, settle_s, score_s)
    hold_start, start = found.hold_start_s, found.start_s
    window = found.window or (start + settle_s, start + settle_s + score_s)
    if log.t[-1] < window[1]:
        raise RcacError(f"{path}: the flight ends {window[1] - log.t[-1]:.1f} s before the "
                        f"end of the scored window ({found.describe()})")
    err = np.column_stack((log.position - log.position_setpoint,
                           log.yaw - log.yaw_setpoint))
    stats = error_stats(log.t, err, window)
    real = {a: stats["rms"][a] for a in AXES}
    att = log.attitude
    rates = log.rates
    rates_on_att = None
    if att is not None and rates is not None:
        rates_on_att = np.column_stack([np.interp(att.t, rates.t, rates.value[:, i])
                                        for i in range(3)])
    real |= _attitude_figures(att.t if att is not None else None,
                              att.value if att is not None else None, rates_on_att, window)
    params = dict(log.parameters)
    for t, name, value in log.parameter_changes:
        if t <= hold_start:
            params[name] = value
    flown = {n: params[n] for n in CONTROL_PARAMETERS if n in params}
    keep = (log.t >= hold_start) & np.all(np.isfinite(log.position_setpoint), axis=1)
    yaw_sp = log.yaw_setpoint[keep]
    return RealFlight(path=path, label=path.name.split(".")[0], hold_start_s=hold_start,
                      mission_start_s=start, window=window, parameters=flown,
                      setpoint_t=log.t[keep], setpoint=log.position_setpoint[keep],
                      yaw_setpoint=float(np.nanmedian(yaw_sp)) if yaw_sp.size else 0.0,
                      real=real, estimator_error=recorded_estimator_error(path, log),
                      start=found)


def predict(flight: RealFlight, vehicle, environment, seeds: int = 3,
            estimator: str = "drawn") -> dict:
    """The target model's figures for ``flight`` (mean over seeds 0..seeds-1); keys as
    ``flight.real``, plus ``"unstable"`` (messages) when a seed was unstable.

    ``estimator``: ``"drawn"``, the environment's estimator error, a new draw per seed (a
    prediction); ``"recorded"``, the flight's own estimator error where its log has the
    simulator's truth (a hindcast: what the model does with the error the flight had)."""
    from rcac_companion.missions import sampled_mission
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from sim.px4_parameters import px4_defaults

    t0 = flight.hold_start_s
    mission = sampled_mission(flight.label, flight.setpoint_t - t0, flight.setpoint,
                              yaw_rad=flight.yaw_setpoint, source=str(flight.path))
    duration = flight.window[1] - t0
    scenario = TargetScenario(mission, vehicle, environment, duration_s=duration,
                              feedforward=False, settle_s=flight.window[0] - t0,
                              start_ned_m=tuple(float(v) for v in flight.setpoint[0]))
    params = px4_defaults(vehicle.px4_airframe) | flight.parameters
    ctrl = TargetController(flight.label, ControllerKind.PX4, params)
    replay = None
    if estimator == "recorded":
        if flight.estimator_error is None:
            raise RcacError(f"{flight.path}: no ground truth in the log: its estimator error "
                            "cannot be replayed (use the drawn one)")
        t_err, err = flight.estimator_error
        replay = (t_err - t0, err)
    rows, unstable = [], []
    for seed in range(seeds):
        run = fly_target(scenario, ctrl, seed, estimate_error=replay)
        if not run.stable:
            unstable.append(f"seed {seed}: {run.message}")
            continue
        m = run.metrics(of="estimate")
        row = {a: m[a] for a in AXES}
        row |= _attitude_figures(run.t, run.euler, run.rates,
                                 (scenario.settle_s, scenario.duration_s))
        rows.append(row)
    out: dict = {k: (float(np.mean([r[k] for r in rows])) if rows else None)
                 for k in (*AXES, *ATTITUDE)}
    if unstable:
        out["unstable"] = unstable
    return out


def compare_flights(paths, vehicle, environment, seeds: int = 3, progress=None,
                    estimator: str = "drawn", mission: Mission | None = None) -> dict:
    """``{"flights": [{"file", "label", "mission", "kind", "start", "real", "predicted",
    "ratio"}], "ratios_to_baseline": {...}}`` for the real flights at ``paths``; ratios to the
    mean of the flights whose label starts with ``baseline`` when there are any. ``mission``:
    the mission flown (None: each recording's own, or the first of :data:`SEARCH_ORDER` that
    fits). A recording of attitude setpoints (``fly identify``; kind ``"attitude"``) is
    predicted by :mod:`rcac_companion.transfer.attitude_flights` (attitude figures and the
    time-history fit) unless a ``mission`` is named."""
    from rcac_companion.transfer.attitude_flights import (
        load_attitude_flight,
        predict_attitude_flight,
    )

    flights = []
    for i, p in enumerate(paths):
        att = load_attitude_flight(Path(p)) if mission is None else None
        if att is not None:  # an identification flight: its attitude response predicted
            pred = predict_attitude_flight(att, vehicle, environment, seeds)
            ratio = {a: (pred[a] / att.real[a] if pred.get(a) and att.real.get(a) else None)
                     for a in att.real}
            text = (f"{len(att.spans)} spans of attitude setpoints, {att.duration_s:.1f} s, "
                    "replayed from the flight's state at each span's start")
            flights.append({"file": str(p), "label": att.label, "mission": "attitude setpoints",
                            "kind": "attitude", "start": {"text": text},
                            "real": att.real, "predicted": pred, "ratio": ratio,
                            "spans_s": [list(s) for s in att.spans]})
            if progress is not None:
                progress((i + 1) / len(paths))
            continue
        f = load_real_flight(Path(p), mission=mission)
        pred = predict(f, vehicle, environment, seeds, estimator)
        ratio = {a: (pred[a] / f.real[a] if pred.get(a) and f.real.get(a) else None)
                 for a in (*AXES, *ATTITUDE)}
        flights.append({"file": str(p), "label": f.label, "mission": f.start.mission.name,
                        "kind": "mission",
                        "start": f.start.as_json() | {"text": f.start.describe()},
                        "real": f.real, "predicted": pred, "ratio": ratio,
                        "window_s": list(f.window), "mission_start_s": f.mission_start_s})
        if progress is not None:
            progress((i + 1) / len(paths))
    return {"flights": flights, "ratios_to_baseline": _ratios_to_baseline(flights),
            "vehicle": vehicle.name, "seeds": seeds, "estimator": estimator,
            "mission": mission.name if mission is not None else None}


def _group(label: str) -> str:
    """``baseline_2`` -> ``baseline``: flights of one parameter set."""
    head, _, tail = label.rpartition("_")
    return head if tail.isdigit() and head else label


def _ratios_to_baseline(flights: list[dict]) -> dict:
    groups: dict[str, list[dict]] = {}
    for f in flights:
        groups.setdefault(_group(f["label"]), []).append(f)
    if "baseline" not in groups:
        return {}

    def mean(fs, which):
        vals = [f[which]["horizontal"] for f in fs if f[which].get("horizontal")]
        return float(np.mean(vals)) if vals else math.nan

    base_real, base_pred = mean(groups["baseline"], "real"), mean(groups["baseline"],
                                                                    "predicted")
    return {g: {"real": mean(fs, "real") / base_real,
                "predicted": mean(fs, "predicted") / base_pred}
            for g, fs in groups.items() if g != "baseline"}

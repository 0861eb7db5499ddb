"""Read a flight recording (MCAP) into a :class:`FlightLog`.

Format: MCAP with the topics of :mod:`rcac_companion.records.mcap_format`, read by
:func:`mcap_scan.scan_mcap` (which recovers every complete chunk of an unfinished or cut
file); any MCAP with those topics and JSON messages reads. The full-rate ``/samples/...``
channels are the record; without them, the per-sample ``/estimate/pose``, ``/setpoint/pose``,
``/estimate/velocity`` and ``/tracking_error`` messages are used instead (their log times
from the recording's start become ``t``).

Not covered: protobuf, ROS or CDR messages (not read), attitude setpoints (our recordings
have none).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rcac_companion.records import mcap_format as fmt
from rcac_companion.records.attitude import quaternion_to_euler321
from rcac_companion.records.flight_log import (
    FlightLog,
    FlightLogError,
    Recovery,
    Track,
    hold,
    intervals_from_flags,
    segments_from_steps,
)
from rcac_companion.records.mcap_scan import McapScan, recovery_of, scan_mcap

KNOWN_TOPICS = frozenset(fmt.SAMPLE_CHANNELS) | frozenset(fmt.VIEW_CHANNELS) | frozenset(
    fmt.EVENT_CHANNELS)
# view channel -> the sample channel that holds the same data at full rate (None: never read)
VIEW_SOURCES = {"/estimate/pose": "/samples/state", "/estimate/velocity": "/samples/state",
                "/setpoint/pose": "/samples/setpoint", "/tracking_error": "/samples/tracking_error",
                "/tf": None}
_LEVEL_NAMES = {v: k for k, v in fmt.LOG_LEVELS.items()}


# -- decoding --------------------------------------------------------------------------------


def _decode_all(payloads: list[bytes]) -> list:
    """JSON documents of the payloads; undecodable ones are dropped."""
    if not payloads:
        return []
    try:
        return json.loads(b"[" + b",".join(payloads) + b"]")
    except (ValueError, UnicodeDecodeError):
        docs = []
        for p in payloads:
            try:
                docs.append(json.loads(p))
            except (ValueError, UnicodeDecodeError):
                continue
        return docs


def sample_columns(scan: McapScan, topic: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns of a sample channel (:func:`mcap_format.decode_columns`), its batches
    concatenated and sorted by ``t_s``."""
    parts = [c for c in (fmt.decode_columns(d, keys)
                         for d in _decode_all([p for _, p in scan.messages.get(topic, [])]))
             if c is not None]
    out = {k: np.concatenate([c[k] for c in parts]) if parts else np.empty(0) for k in keys}
    t = out[keys[0]]
    if t.size and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        out = {k: v[order] for k, v in out.items()}
    return out


def _view_docs(scan: McapScan, topic: str) -> list[tuple[int, dict]]:
    """(log time, JSON object) of each message of a per-message channel, in log-time order;
    messages that are not JSON objects are dropped."""
    raw = scan.messages.get(topic, [])
    docs = _decode_all([p for _, p in raw])
    if len(docs) == len(raw):
        pairs = [(lt, d) for (lt, _), d in zip(raw, docs)]
    else:  # some dropped: decode one by one to keep log times aligned
        pairs = []
        for lt, p in raw:
            try:
                pairs.append((lt, json.loads(p)))
            except (ValueError, UnicodeDecodeError):
                continue
    return sorted(((lt, d) for lt, d in pairs if isinstance(d, dict)), key=lambda x: x[0])


def _num(value) -> float:
    """A JSON number as float; anything else (null, text) as NaN."""
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else math.nan


def _event_time(doc: dict, log_time: int, origin: int) -> float:
    t = doc.get("t_s") if isinstance(doc, dict) else None
    return float(t) if isinstance(t, int | float) else (log_time - origin) / 1e9


@dataclass
class _State:
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    rates: np.ndarray


def _state_from_samples(scan: McapScan) -> _State | None:
    cols = sample_columns(scan, "/samples/state", tuple(k for k, _ in fmt.STATE_COLUMNS))
    if not cols["t_s"].size:
        return None

    def stack(*names):
        return np.column_stack([cols[n] for n in names])

    return _State(cols["t_s"], stack("x_m", "y_m", "z_m"), stack("vx_m_s", "vy_m_s", "vz_m_s"),
                  stack("qw", "qx", "qy", "qz"), stack("p_rad_s", "q_rad_s", "r_rad_s"))


def _pose_rows(docs: list[tuple[int, dict]], origin: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, (m, 7) x y z qw qx qy qz) of foxglove.PoseInFrame messages."""
    t, rows = [], []
    for lt, d in docs:
        try:
            p, o = d["pose"]["position"], d["pose"]["orientation"]
            rows.append(tuple(_num(v) for v in (p["x"], p["y"], p["z"], o["w"], o["x"], o["y"],
                                                o["z"])))
        except (KeyError, TypeError):
            continue
        t.append((lt - origin) / 1e9)
    return np.array(t, dtype=float), np.array(rows, dtype=float).reshape(-1, 7)


def _state_from_views(scan: McapScan, origin: int) -> _State | None:
    t, rows = _pose_rows(_view_docs(scan, "/estimate/pose"), origin)
    if not t.size:
        return None
    vel = np.full((t.size, 3), np.nan)
    vdocs = _view_docs(scan, "/estimate/velocity")
    if vdocs:
        vt = np.array([(lt - origin) / 1e9 for lt, _ in vdocs])
        vv = np.array([[_num((d.get("linear") if isinstance(d.get("linear"), dict) else {})
                             .get(k)) for k in "xyz"] for _, d in vdocs], dtype=float)
        vel = hold(vt, vv, t)
    return _State(t, rows[:, :3], vel, rows[:, 3:], np.full((t.size, 3), np.nan))


def _setpoint(scan: McapScan, t: np.ndarray, origin: int):
    """(position setpoint (n,3), yaw setpoint (n,), source) held onto t."""
    cols = sample_columns(scan, "/samples/setpoint", tuple(k for k, _ in fmt.SETPOINT_COLUMNS))
    if cols["t_s"].size:
        sp = np.column_stack((cols["x_m"], cols["y_m"], cols["z_m"], cols["yaw_rad"]))
        held = hold(cols["t_s"], sp, t)
        return held[:, :3], held[:, 3], "/samples/setpoint"
    st, rows = _pose_rows(_view_docs(scan, "/setpoint/pose"), origin)
    if st.size:
        yaw = quaternion_to_euler321(rows[:, 3:])[:, 2]
        held = hold(st, np.column_stack((rows[:, :3], yaw)), t)
        return held[:, :3], held[:, 3], "/setpoint/pose"
    return np.full((t.size, 3), np.nan), np.full(t.size, np.nan), ""


def _tracking(scan: McapScan, origin: int) -> Track | None:
    keys = tuple(k for k, _ in fmt.ERROR_COLUMNS)
    cols = sample_columns(scan, "/samples/tracking_error", keys)
    if cols["t_s"].size:
        t = cols["t_s"]
        value = np.column_stack([cols[k] for k in keys[1:]])
    else:
        docs = _view_docs(scan, "/tracking_error")
        if not docs:
            return None
        t = np.array([_event_time(d, lt, origin) for lt, d in docs])
        value = np.array([[_num(d.get(k)) for k in ("x", "y", "z", "yaw")] for _, d in docs],
                         dtype=float).reshape(-1, 4)
    return Track(t, value, None, ("x", "y", "z", "yaw"), ("m", "m", "m", "rad"))


def _actuation(scan: McapScan) -> tuple[Track | None, Track | None]:
    keys = tuple(k for k, _ in fmt.ACTUATION_COLUMNS)
    cols = sample_columns(scan, "/samples/actuation", keys)
    if not cols["t_s"].size:
        return None, None
    t = cols["t_s"]
    thrust = Track(t, cols["thrust_n"][:, None], None, ("thrust",), ("N",))
    torque = Track(t, np.column_stack((cols["tau_x_n_m"], cols["tau_y_n_m"], cols["tau_z_n_m"])),
                   None, ("tau_x", "tau_y", "tau_z"), ("N m",) * 3)
    return thrust, torque


def _modes(scan: McapScan, origin: int, end_s: float):
    docs = [(lt, d) for lt, d in _view_docs(scan, "/flight_mode") if isinstance(d, dict)]
    if not docs:
        return None, []
    t = np.array([_event_time(d, lt, origin) for lt, d in docs])
    order = np.argsort(t, kind="stable")
    t = t[order]
    docs = [docs[i] for i in order]
    in_air = np.array([bool(d.get("in_air")) for _, d in docs])
    names = [str(d.get("mode", "unknown")) for _, d in docs]
    return intervals_from_flags(t, in_air), segments_from_steps(t, names, end_s)


def _parameters(scan: McapScan, origin: int):
    sets = []
    for lt, d in _view_docs(scan, "/parameters"):
        if isinstance(d, dict) and isinstance(d.get("values"), dict):
            values = {str(k): (float(v) if isinstance(v, int | float) else float("nan"))
                      for k, v in d["values"].items()}
            sets.append((_event_time(d, lt, origin), str(d.get("role", "")), values))
    sets.sort(key=lambda s: s[0])
    flown = [s for s in sets if s[1] == "flown"]
    initial = dict(flown[0][2]) if flown else {}
    changes, current = [], dict(initial)
    for t, _, values in flown[1:]:
        for name, value in values.items():
            if current.get(name) != value:
                changes.append((t, name, value))
                current[name] = value
    return initial, changes, sets


def _events(scan: McapScan, origin: int) -> list[tuple[float, str, str]]:
    out = []
    for lt, d in _view_docs(scan, "/log"):
        level = d.get("level")
        name = _LEVEL_NAMES.get(level, "unknown") if isinstance(level, int) else "unknown"
        out.append(((lt - origin) / 1e9, name, str(d.get("message", ""))))
    return out


def _scoring_window(meta: dict[str, dict[str, str]]) -> tuple[float, float] | None:
    window = meta.get("scoring")
    try:
        return (float(window["start_s"]), float(window["end_s"])) if window else None
    except (KeyError, ValueError):
        return None


def read_mcap(path: Path) -> FlightLog:
    """Read a flight recording (finished or not) into a :class:`FlightLog`.

    Raises:
        FlightLogError: not an MCAP file, or no state estimate in what could be recovered.
    """
    path = Path(path)
    scan = scan_mcap(path, KNOWN_TOPICS, VIEW_SOURCES)
    flight = scan.metadata.get("flight", {})
    try:
        start_ns = int(flight["start_time_ns"])
    except (KeyError, ValueError):
        start_ns = None
    recovery = recovery_of(scan, start_ns)
    origin = start_ns if start_ns is not None else (scan.first_log_time or 0)
    state = _state_from_samples(scan) or _state_from_views(scan, origin)
    if state is None:
        what = recovery.note if not scan.complete else "the file"
        raise FlightLogError(f"{path}: no state estimate (/samples/state or /estimate/pose) in "
                             f"{what}")
    return _flight_log(path, scan, state, recovery, origin, flight)


def _flight_log(path: Path, scan: McapScan, state: _State, recovery: Recovery, origin: int,
                flight: dict[str, str]) -> FlightLog:
    t = state.t
    end_s = float(t[-1])
    position_sp, yaw_sp, source = _setpoint(scan, t, origin)
    euler = quaternion_to_euler321(state.quaternion)
    unavailable: dict[str, str] = {}
    intervals, modes = _modes(scan, origin, end_s)
    if intervals is None:
        intervals = [(-math.inf, math.inf)]
        unavailable["airborne"] = "no /flight_mode channel: every sample counted as airborne"
    if not source:
        unavailable["setpoint"] = "no setpoint channel (/samples/setpoint or /setpoint/pose)"
    attitude = Track(t, euler, None, ("roll", "pitch", "yaw"), ("rad",) * 3, angular=True)
    unavailable["attitude_setpoint"] = "the recording carries no attitude setpoint"
    rates = None
    if np.isfinite(state.rates).any():
        rates = Track(t, state.rates, None, ("p", "q", "r"), ("rad/s",) * 3)
    else:
        unavailable["rates"] = "no body rates recorded"
    thrust, torque = _actuation(scan)
    if thrust is None:
        unavailable["thrust"] = unavailable["torque"] = "no /samples/actuation channel"
    tracking = _tracking(scan, origin)
    initial, changes, sets = _parameters(scan, origin)
    metadata = {k: v for k, v in flight.items()}
    if scan.header is not None:
        metadata.setdefault("library", scan.header.library)
    result = scan.metadata.get("result", {})
    metadata["result"] = result.get("result", "not closed (no result record: the writer "
                                    "stopped before close)")
    return FlightLog(
        source=path, kind="mcap", t=t, position=state.position, velocity=state.velocity,
        position_setpoint=position_sp, yaw=euler[:, 2], yaw_setpoint=yaw_sp,
        airborne_intervals=intervals, attitude=attitude, quaternion=state.quaternion,
        rates=rates, thrust=thrust, torque=torque, tracking=tracking, modes=modes,
        parameters=initial, parameter_changes=changes, parameter_sets=sets,
        events=_events(scan, origin), metadata=metadata,
        attachments=[(a.name, a.media_type, len(a.data)) for a in scan.attachments],
        scoring_window=_scoring_window(scan.metadata), setpoint_source=source,
        unavailable=unavailable, recovery=recovery)

"""The flight recorder: every flight to one MCAP file, crash-safe.

Format: MCAP (https://mcap.dev/spec), written with the ``mcap`` library; the topics, frames
and schemas are those of :mod:`rcac_companion.records.mcap_format` (and docs/records.md).
Message log times are ``start_time_ns + t_s * 1e9`` where ``t_s`` is vehicle time since the
recorder started [s] (simulated time under a simulator's speed factor); ``t_s`` itself is
stored in every sample and event, exactly.

Crash safety: the file is written as ``<final>.partial``; about every ``flush_interval_s`` of
wall time the pending sample batches are written and ``Writer.flush()`` closes the current
chunk, so a killed process loses at most that much; also after every ``flush_messages``
messages, so that closing a chunk (its index is written message by message) never holds
the flight back for long: a flight's second of wall time at 10x is about 2500 messages, 2.4
ms to flush on an idle machine, and flights on a busy one had setpoint gaps of 0.10-0.12 s
of vehicle time every 10 s; :meth:`FlightRecorder.close` writes the summary
(``finish()``) and renames the file to its final name. A ``.partial`` file is still read by
replay (the reader recovers every complete chunk).

Cost: a few microseconds per call; samples are buffered as rows and written in batches of at
most ``batch_size`` (benchmarks/bench_replay.py measures the recorder at 250 Hz).

Not covered: recording from several threads at once (call from the flight loop's thread),
fsync on flush (a power cut may lose what the OS had not written), images.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.records import mcap_format as fmt

if TYPE_CHECKING:
    from rcac_companion.transfer.target import TargetRun

Vector = Sequence[float] | np.ndarray  # three (or four, for a quaternion) floats

# the identification channels (``fly identify``; read by rcac_companion.identification.data),
# registered when first written so that other recordings do not carry them empty
IMU_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("gx_rad_s", "body rate about x (forward) [rad/s]"), ("gy_rad_s", "about y (right)"),
    ("gz_rad_s", "about z (down)"),
    ("ax_m_s2", "specific force along body x [m/s^2]"), ("ay_m_s2", "along y"),
    ("az_m_s2", "along z (about -g in hover)"),
)
ATTITUDE_SP_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("qw", "attitude setpoint body FRD -> NED, w"), ("qx", "x"), ("qy", "y"), ("qz", "z"),
    ("roll_rate_rad_s", "body rate setpoint about x [rad/s], null if not set"),
    ("pitch_rate_rad_s", "about y"), ("yaw_rate_rad_s", "about z"),
    ("thrust", "normalized collective thrust setpoint [0, 1]"),
)
LAZY_SCHEMAS = {"/samples/imu": "rcac.ImuSamples",
                "/samples/attitude_setpoint": "rcac.AttitudeSetpointSamples"}


class RecorderError(RcacError):
    """The recording cannot be started or written."""


class _SampleChannel:
    """Rows of one sample channel, written as column batches."""

    def __init__(self, channel_id: int, keys: tuple[str, ...]):
        self.channel_id = channel_id
        self.keys = keys
        self.rows: list[tuple] = []
        self.count = 0


class FlightRecorder:
    """Write one flight to ``path`` (MCAP); a context manager (``close`` on exit).

    Args:
        path: the final file name (written as ``path + ".partial"`` until closed).
        mission_name: recorded in the ``flight`` metadata.
        metadata: more strings about the flight (values are converted with ``str``; dicts and
            lists as JSON).
        flush_interval_s: wall time between chunk flushes [s].
        flush_messages: a chunk is flushed after at most this many messages too.
        start_time_ns: log time of ``t_s = 0`` [ns since the Unix epoch] (default: now).
        view_hz: highest rate of the per-sample Foxglove view channels [Hz] (None: every
            sample); the sample channels always keep every sample.
        batch_size: samples per sample-channel message.
        chunk_size: MCAP chunk size before compression [bytes].
        overwrite: replace an existing file at ``path`` (default: refuse).
    """

    def __init__(self, path: Path, *, mission_name: str, metadata: dict,
                 flush_interval_s: float = 1.0, flush_messages: int = 500,
                 start_time_ns: int | None = None,
                 view_hz: float | None = 50.0, batch_size: int = 250,
                 chunk_size: int = 1 << 20, overwrite: bool = False):
        from mcap.writer import CompressionType, Writer

        from rcac_companion import __version__

        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        if self.path.exists() and not overwrite:
            raise RecorderError(f"{self.path}: a recording of that name exists")
        if not (flush_interval_s > 0 and batch_size >= 1 and flush_messages >= 1):
            raise ValueError("flush_interval_s must be > 0, batch_size and flush_messages >= 1")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.partial_path, "wb")  # closed by close()
        except OSError as exc:
            raise RecorderError(f"{self.partial_path}: cannot write "
                                f"({exc.strerror or exc})") from None
        self.start_time_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self.flush_interval_s = float(flush_interval_s)
        self.flush_messages = int(flush_messages)
        self._unflushed = 0  # messages since the last flush
        self._view_period = 0.0 if not view_hz else 1.0 / float(view_hz)
        self._batch_size = int(batch_size)
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"rcac-companion {__version__}")
        self._channels = self._register_channels()
        self._samples = {topic: _SampleChannel(self._channels[topic], tuple(k for k, _ in cols))
                         for topic, (_, cols) in fmt.SAMPLE_CHANNELS.items()}
        self._next_view: dict[str, float] = {}
        self._next_flush = time.monotonic() + self.flush_interval_s
        self._closed: Path | None = None
        x, y, z, w = fmt.NED_IN_MAP_XYZW
        self._view("/tf", 0.0, {"parent_frame_id": fmt.DISPLAY_FRAME,
                                "child_frame_id": fmt.WORLD_FRAME,
                                "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                                "rotation": {"x": x, "y": y, "z": z, "w": w}})
        self._writer.add_metadata("flight", {
            "mission_name": str(mission_name), "start_time_ns": str(self.start_time_ns),
            "format_version": fmt.FORMAT_VERSION, "software": f"rcac-companion {__version__}",
            "world_frame": fmt.WORLD_FRAME, "body_frame": fmt.BODY_FRAME,
            **{str(k): _metadata_value(v) for k, v in metadata.items()},
        })

    def _register_channels(self) -> dict[str, int]:
        schema_ids = {name: self._writer.register_schema(
            name, "jsonschema", json.dumps(schema).encode())
            for name, schema in fmt.json_schemas().items()}
        topics = {topic: name for topic, (name, _) in fmt.SAMPLE_CHANNELS.items()}
        topics |= fmt.VIEW_CHANNELS | fmt.EVENT_CHANNELS
        return {topic: self._writer.register_channel(topic, "json", schema_ids[name])
                for topic, name in topics.items()}

    # -- samples ---------------------------------------------------------------------------

    def setpoint(self, t_s: float, position_ned_m: Vector, velocity_ned_m_s: Vector | None,
                 yaw_rad: float) -> None:
        """The setpoint sent at vehicle time ``t_s`` [s]: position NED [m], velocity NED [m/s]
        (None for position-only setpoints) and yaw [rad]."""
        x, y, z = (float(v) for v in position_ned_m)
        vx, vy, vz = _triple_or_nan(velocity_ned_m_s)
        yaw = float(yaw_rad)
        t = self._time(t_s)
        self._add("/samples/setpoint", (t, x, y, z, vx, vy, vz, yaw))
        if self._due("/setpoint/pose", t):
            half = 0.5 * yaw
            self._view("/setpoint/pose", t, {
                "frame_id": fmt.WORLD_FRAME,
                "pose": {"position": {"x": x, "y": y, "z": z},
                         "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half),
                                         "w": math.cos(half)}}})
        self._tick()

    def state(self, t_s: float, position_ned_m: Vector, velocity_ned_m_s: Vector,
              quaternion_wxyz: Vector, angular_velocity_frd_rad_s: Vector | None = None) -> None:
        """The state estimate at ``t_s`` [s]: position NED [m], velocity NED [m/s], attitude
        quaternion (w, x, y, z) body FRD -> NED, body rates FRD [rad/s] (optional)."""
        x, y, z = (float(v) for v in position_ned_m)
        vx, vy, vz = (float(v) for v in velocity_ned_m_s)
        qw, qx, qy, qz = (float(v) for v in quaternion_wxyz)
        p, q, r = _triple_or_nan(angular_velocity_frd_rad_s)
        t = self._time(t_s)
        self._add("/samples/state", (t, x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r))
        if self._due("/estimate/pose", t):
            position = {"x": x, "y": y, "z": z}
            orientation = {"x": qx, "y": qy, "z": qz, "w": qw}
            self._view("/estimate/pose", t, {"frame_id": fmt.WORLD_FRAME,
                                             "pose": {"position": position,
                                                      "orientation": orientation}})
            self._view("/tf", t, {"parent_frame_id": fmt.WORLD_FRAME,
                                  "child_frame_id": fmt.BODY_FRAME,
                                  "translation": position, "rotation": orientation})
            self._view("/estimate/velocity", t, {"linear": {"x": vx, "y": vy, "z": vz},
                                                 "angular": {"x": p, "y": q, "z": r}})
        self._tick()

    def tracking_error(self, t_s: float, error_ned_m: Vector, yaw_error_rad: float) -> None:
        """The tracking error at ``t_s`` [s] as the flight scores it: estimate minus reference,
        NED [m], and yaw [rad]."""
        ex, ey, ez = (float(v) for v in error_ned_m)
        eyaw = float(yaw_error_rad)
        t = self._time(t_s)
        self._add("/samples/tracking_error", (t, ex, ey, ez, eyaw))
        if self._due("/tracking_error", t):
            self._view("/tracking_error", t, {"t_s": t, "x": ex, "y": ey, "z": ez,
                                              "yaw": eyaw})
        self._tick()

    def actuation(self, t_s: float, thrust_n: float, torque_frd_n_m: Vector) -> None:
        """Collective thrust [N] and torque FRD [N m] produced or commanded at ``t_s`` [s]
        (optional channel; the report's thrust and torque RMS come from it)."""
        tx, ty, tz = (float(v) for v in torque_frd_n_m)
        self._add("/samples/actuation", (self._time(t_s), float(thrust_n), tx, ty, tz))
        self._tick()

    # -- identification channels (registered on first use) ---------------------------------

    def imu(self, t_s: float, gyro_frd_rad_s: Vector, accel_frd_m_s2: Vector) -> None:
        """The IMU at vehicle time ``t_s`` [s] (``/samples/imu``): body rates FRD [rad/s] and
        specific force FRD [m/s^2] (about (0, 0, -g) in hover), as the autopilot sent them
        (HIGHRES_IMU)."""
        gx, gy, gz = (float(v) for v in gyro_frd_rad_s)
        ax, ay, az = (float(v) for v in accel_frd_m_s2)
        self._add_lazy("/samples/imu", IMU_COLUMNS, (self._time(t_s), gx, gy, gz, ax, ay, az))

    def motors(self, t_s: float, commands: Vector) -> None:
        """Motor commands [0, 1] in PX4's motor order at ``t_s`` [s] (``/samples/motors``,
        columns u0..u{n-1}; n fixed by the first call)."""
        u = tuple(float(v) for v in commands)
        topic = "/samples/motors"
        if topic not in self._samples:
            cols = (("t_s", "vehicle time since the recorder started [s]"),
                    *((f"u{i}", f"motor {i} command, normalized [0, 1]")
                      for i in range(len(u))))
            self._register_samples(topic, "rcac.MotorSamples", cols)
        if len(u) != len(self._samples[topic].keys) - 1:
            raise ValueError(f"{topic}: {len(self._samples[topic].keys) - 1} motors, got "
                             f"{len(u)}")
        self._add(topic, (self._time(t_s), *u))
        self._tick()

    def attitude_setpoint(self, t_s: float, quaternion_wxyz: Vector,
                          body_rates_frd_rad_s: Vector | None, thrust: float) -> None:
        """An attitude setpoint sent at ``t_s`` [s] (``/samples/attitude_setpoint``):
        quaternion (w, x, y, z) body FRD -> NED, body rates FRD [rad/s] (None: not set,
        NaN), normalized collective thrust [0, 1]."""
        qw, qx, qy, qz = (float(v) for v in quaternion_wxyz)
        p, q, r = _triple_or_nan(body_rates_frd_rad_s)
        self._add_lazy("/samples/attitude_setpoint", ATTITUDE_SP_COLUMNS,
                       (self._time(t_s), qw, qx, qy, qz, p, q, r, float(thrust)))

    def _add_lazy(self, topic: str, columns: tuple, row: tuple) -> None:
        if topic not in self._samples:
            self._register_samples(topic, LAZY_SCHEMAS[topic], columns)
        self._add(topic, row)
        self._tick()

    def _register_samples(self, topic: str, schema: str, columns: tuple) -> None:
        sid = self._writer.register_schema(schema, "jsonschema", json.dumps(
            fmt._samples_schema(schema, columns)).encode())
        cid = self._writer.register_channel(topic, "json", sid)
        self._samples[topic] = _SampleChannel(cid, tuple(k for k, _ in columns))

    # -- events ----------------------------------------------------------------------------

    def flight_mode(self, t_s: float, mode: str, armed: bool, in_air: bool) -> None:
        """Flight mode and state from ``t_s`` [s] on (replay scores in-air samples only)."""
        t = self._time(t_s)
        self._event("/flight_mode", t, {"t_s": t, "mode": str(mode), "armed": bool(armed),
                                        "in_air": bool(in_air)})

    def event(self, t_s: float, level: str, text: str) -> None:
        """A line of the flight's log; ``level`` is debug, info, warning, error or fatal."""
        if level not in fmt.LOG_LEVELS:
            raise ValueError(f"level must be one of {', '.join(fmt.LOG_LEVELS)}, got {level!r}")
        t = self._time(t_s)
        self._event("/log", t, {"level": fmt.LOG_LEVELS[level], "message": str(text),
                                "name": "rcac-companion", "file": "", "line": 0})

    def parameters(self, t_s: float, role: str, values: dict[str, float]) -> None:
        """A PX4 parameter set at ``t_s`` [s]: ``backup`` (the vehicle's before upload),
        ``flown`` (what the flight used) or ``restored``."""
        if role not in fmt.PARAMETER_ROLES:
            raise ValueError(f"role must be one of {', '.join(fmt.PARAMETER_ROLES)}, "
                             f"got {role!r}")
        t = self._time(t_s)
        clean = {str(k): (float(v) if math.isfinite(float(v)) else None)
                 for k, v in values.items()}
        self._event("/parameters", t, {"t_s": t, "role": role, "values": clean})

    def attachment(self, name: str, data: bytes, media_type: str) -> None:
        """Attach a file (mission, gains file, parameter backup) to the recording."""
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=str(name),
                                    media_type=str(media_type), data=bytes(data))

    def timing(self, report: dict, windows=()) -> None:
        """How well the flight kept time (:meth:`rcac_companion.flight.flight_timing.
        FlightTiming.report`): the ``timing`` metadata (each field as JSON text; a string as
        itself) and one ``/timing`` message per window ``(start s, end s, wall s, achieved)`` in
        ``windows``, per gap, per behind window and per report of the simulated vehicle."""
        self._writer.add_metadata("timing", {str(k): v if isinstance(v, str) else json.dumps(v)
                                             for k, v in report.items()})
        rows: list[tuple[float, str, float, float | None, str]] = []
        for a, b, wall, f in windows:
            rows.append((a, "pace", b, f, f"x{f:.3g} over {wall:.2f} wall s"))
        for key, kind in (("setpoint_gaps", "setpoint_gap"), ("telemetry_gaps", "telemetry_gap")):
            for t, g in (report.get(key) or {}).get("list", []):
                rows.append((t, kind, t + g, None, f"{g:.3f} s without a new "
                             f"{'setpoint' if kind == 'setpoint_gap' else 'position estimate'}"))
        for a, b, f in report.get("behind_windows", []):
            rows.append((a, "behind", b, f, f"x{f:.3g} achieved"))
        for t, old, new in report.get("vehicle_steps", []):
            rows.append((t, "vehicle_step", t, new, f"the vehicle's speed factor x{old:.3g} -> "
                         f"x{new:.3g}"))
        for t, achieved, factor in report.get("vehicle_behind", []):
            rows.append((t, "vehicle_behind", t, achieved,
                         f"the vehicle said x{achieved:.3g} of x{factor:.3g}"))
        for t, kind, end, f, text in rows:
            if not (math.isfinite(t) and math.isfinite(end)):
                continue
            t = self._time(t)
            self._event("/timing", t, {"t_s": t, "kind": kind, "end_s": float(end),
                                       "speed_factor": (None if f is None or not math.isfinite(f)
                                                        else float(f)),
                                       "text": str(text)})

    def scoring(self, start_s: float, end_s: float) -> None:
        """The window [start_s, end_s] of vehicle time [s] the flight's RMS was computed over
        (replay then reports the same numbers)."""
        self._writer.add_metadata("scoring", {"start_s": repr(float(start_s)),
                                              "end_s": repr(float(end_s))})

    # -- in-flight learning (fly --learn-in-flight) ----------------------------------------

    OUTER_GAINS_COLUMNS = (
        ("t_s", "vehicle time since the recorder started [s]"),
        *((f"{loop}_{g}", f"outer loop {loop} gain {g} applied (SI: k_p1 1/s, k_p2 N/(m/s), "
           f"k_i N/m)") for loop in ("x", "y", "z") for g in ("k_p1", "k_p2", "k_i")),
    )

    def outer_gains(self, t_s: float, gains: Vector) -> None:
        """The 9 outer gains [x, y, z] x [k_p1, k_p2, k_i] applied at ``t_s`` [s]
        (``/samples/outer_gains``, registered on first use: other recordings do not carry
        it)."""
        topic = "/samples/outer_gains"
        if topic not in self._samples:
            name = "rcac.OuterGainSamples"
            sid = self._writer.register_schema(name, "jsonschema", json.dumps(
                fmt._samples_schema(name, self.OUTER_GAINS_COLUMNS)).encode())
            self._samples[topic] = _SampleChannel(
                self._writer.register_channel(topic, "json", sid),
                tuple(k for k, _ in self.OUTER_GAINS_COLUMNS))
        g = tuple(float(v) for v in gains)
        if len(g) != 9:
            raise ValueError(f"{topic}: 9 gains, got {len(g)}")
        self._add(topic, (self._time(t_s), *g))
        self._tick()

    # -- life cycle ------------------------------------------------------------------------

    def flush(self) -> None:
        """Write pending batches and close the current chunk (done about every
        ``flush_interval_s`` or ``flush_messages`` on its own)."""
        for topic in self._samples:
            self._emit(topic)
        self._writer.flush()
        self._next_flush = time.monotonic() + self.flush_interval_s
        self._unflushed = 0

    def close(self, result: str = "completed") -> Path:
        """Finish the file (summary and index), rename it to its final name and return that;
        ``result`` says how the flight ended. A second call returns the same path."""
        if self._closed is not None:
            return self._closed
        for topic in self._samples:
            self._emit(topic)
        self._writer.add_metadata("result", {
            "result": str(result),
            **{f"{topic.rsplit('/', 1)[1]}_samples": str(ch.count)
               for topic, ch in self._samples.items()}})
        self._writer.finish()
        self._file.close()
        os.replace(self.partial_path, self.path)
        self._closed = self.path
        return self.path

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close("completed" if exc_type is None else f"aborted ({exc_type.__name__})")

    # -- internals -------------------------------------------------------------------------

    def _time(self, t_s: float) -> float:
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self._closed is not None:
            raise RecorderError(f"{self.path}: the recording is closed")
        return t

    def _log_time(self, t: float) -> int:
        return self.start_time_ns + int(round(t * 1e9))

    def _add(self, topic: str, row: tuple) -> None:
        ch = self._samples[topic]
        ch.rows.append(row)
        if len(ch.rows) >= self._batch_size:
            self._emit(topic)

    def _emit(self, topic: str) -> None:
        ch = self._samples[topic]
        if not ch.rows:
            return
        log_time = self._log_time(ch.rows[0][0])
        self._writer.add_message(ch.channel_id, log_time, fmt.encode_columns(ch.keys, ch.rows),
                                 log_time)
        self._unflushed += 1
        ch.count += len(ch.rows)
        ch.rows = []

    def _due(self, topic: str, t: float) -> bool:
        """Whether a view message is due: on a grid of ``1 / view_hz`` (restarted after a
        gap), so the views average ``view_hz`` whatever the sample timing."""
        due = self._next_view.get(topic)
        if due is not None and t < due:
            return False
        late = due is None or t - due >= self._view_period
        self._next_view[topic] = t + self._view_period if late else due + self._view_period
        return True

    def _view(self, topic: str, t: float, message: dict) -> None:
        log_time = self._log_time(t)
        message = {"timestamp": fmt.foxglove_time(log_time), **message}
        self._writer.add_message(self._channels[topic], log_time, fmt.encode_numbers(message),
                                 log_time)
        self._unflushed += 1

    def _event(self, topic: str, t: float, message: dict) -> None:
        log_time = self._log_time(t)
        message = {"timestamp": fmt.foxglove_time(log_time), **message}
        self._writer.add_message(self._channels[topic], log_time, fmt.encode_text(message),
                                 log_time)
        self._unflushed += 1
        self._tick()

    def _tick(self) -> None:
        if self._unflushed >= self.flush_messages or time.monotonic() >= self._next_flush:
            self.flush()


def _triple_or_nan(values) -> tuple[float, float, float]:
    if values is None:
        return math.nan, math.nan, math.nan
    a, b, c = values
    return float(a), float(b), float(c)


def _metadata_value(value) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, dict | list | tuple):
        return json.dumps(value, default=str)
    return str(value)


def record_target_run(run: TargetRun, path: Path, *, mission_name: str,
                      metadata: dict) -> Path:
    """Record a simulated flight of ``validate`` (a
    :class:`rcac_companion.transfer.target.TargetRun`:
    true state at 100 Hz, NED, 3-2-1 Euler angles, thrust [N], torque [N m] FRD) in the flight
    recording format, with its tracking error and scoring window ``[settle_s, end]``, so that
    replay gives the RMS of ``run.metrics()``. An existing file of that name is replaced (a
    re-run of validate into the same folder). Returns the final path."""
    from rcac_companion.records.attitude import euler321_to_quaternion, wrap_angle

    t = np.asarray(run.t, dtype=float)
    quat = euler321_to_quaternion(run.euler)
    error = np.asarray(run.position) - np.asarray(run.reference)
    yaw_error = wrap_angle(np.asarray(run.euler)[:, 2] - np.asarray(run.yaw_reference))
    info = {"source": "validate (simulated target plant, true state)", "label": run.label,
            "seed": run.seed, "stable": run.stable, "message": run.message,
            "settle_s": run.settle_s, **metadata}
    with FlightRecorder(path, mission_name=mission_name, metadata=info, overwrite=True,
                        batch_size=500) as rec:
        rec.flight_mode(float(t[0]) if t.size else 0.0, "offboard", armed=True, in_air=True)
        rows = zip(t.tolist(), run.position.tolist(), run.velocity.tolist(), quat.tolist(),
                   run.reference.tolist(), run.yaw_reference.tolist(), error.tolist(),
                   yaw_error.tolist(), run.thrust.tolist(), run.torque.tolist())
        for ti, pos, vel, q, ref, yaw_ref, err, eyaw, thrust, torque in rows:
            rec.setpoint(ti, ref, None, yaw_ref)
            rec.state(ti, pos, vel, q)
            rec.tracking_error(ti, err, eyaw)
            rec.actuation(ti, thrust, torque)
        if t.size:
            rec.scoring(float(run.settle_s), float(t[-1]))
        if not run.stable:
            rec.event(float(t[-1]) if t.size else 0.0, "error", run.message)
    return Path(path)

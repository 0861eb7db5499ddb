"""The flight recording's MCAP layout: topics, frames, schemas and the JSON encoding.

Every channel uses message encoding ``json`` with a ``jsonschema`` schema. Where Foxglove has a
well-known schema it is used under its own name, so Foxglove's 3D, plot and log panels pick
the channel up; the schema text is foxglove-sdk's ``schemas/jsonschema/<Name>.json`` (MIT)
without the optional ``message_id`` / ``lineage`` fields. Times in Foxglove messages are
``{"sec", "nsec"}`` of the message's log time. Frames: world ``ned`` (north, east, down [m]),
body ``base_link_frd`` (forward, right, down); quaternions body -> NED (Foxglove spells them
x, y, z, w; the sample channels w, x, y, z). ``/tf`` also holds, once at the start, the static
transform ``map`` (east, north, up) -> ``ned``, so Foxglove's 3D panel, which draws z up, shows
the flight upright with display frame ``map``.

Three kinds of channels:

- samples (``/samples/...``): the full-rate record that replay and report read. Each message
  holds a batch of consecutive samples as columns: ``{"count": n, "t_s": "...", "x_m": "...",
  ...}``, each column the base64 text of n little-endian float64 values (JSON schema
  ``"contentEncoding": "base64"``, which Foxglove shows as bytes). Values read back bit for bit,
  NaN included; ``t_s`` is vehicle time since the recorder started [s]. Batches of binary
  columns keep a 10-minute 250 Hz flight readable in a fraction of a second: one JSON object
  per sample, or JSON number arrays, take seconds in Python (docs/records.md has the figures).
- views (``/estimate/pose``, ``/setpoint/pose``, ``/tf``, ``/estimate/velocity``,
  ``/tracking_error``): one message per sample for Foxglove, at most ``view_hz`` (default
  50 Hz) of the samples.
- events (``/flight_mode``, ``/log``, ``/parameters``): one message each, as they happen;
  ``/timing`` (``rcac.Timing``), written when the flight ends: how well it kept time, one
  message per window of wall time (``pace``: the achieved speed factor), per setpoint or
  telemetry gap, per window the vehicle was behind and per step of the simulated vehicle's
  speed factor (:mod:`rcac_companion.flight.flight_timing`).

File-level records: metadata ``flight`` (mission, start time, software, the caller's
metadata), ``scoring`` (the scoring window), ``timing`` (the flight's timing summary, each
field as JSON text) and ``result`` (written by close: how the flight
ended); attachments (mission file, gains file, parameter backup) under their own names.

Not covered: protobuf encoding (see docs/records.md for the measurement behind the choice),
ROS message types, images or point clouds.
"""

from __future__ import annotations

import base64
import binascii
import json
import math

import numpy as np

FORMAT_VERSION = "1"
WORLD_FRAME = "ned"
BODY_FRAME = "base_link_frd"
DISPLAY_FRAME = "map"  # east, north, up: Foxglove draws z up; /tf holds map -> ned once
NED_IN_MAP_XYZW = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)  # v_map = (v_e, v_n, -v_d)

# sample channels: topic -> (schema name, columns as (key, meaning with unit))
STATE_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("x_m", "estimated position north [m]"), ("y_m", "east [m]"), ("z_m", "down [m]"),
    ("vx_m_s", "estimated velocity north [m/s]"), ("vy_m_s", "east [m/s]"),
    ("vz_m_s", "down [m/s]"),
    ("qw", "attitude quaternion body FRD -> NED, w"), ("qx", "x"), ("qy", "y"), ("qz", "z"),
    ("p_rad_s", "body rate about x (forward) [rad/s], null if not given"),
    ("q_rad_s", "body rate about y (right) [rad/s]"), ("r_rad_s", "body rate about z (down)"),
)
SETPOINT_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("x_m", "position setpoint north [m]"), ("y_m", "east [m]"), ("z_m", "down [m]"),
    ("vx_m_s", "velocity setpoint north [m/s], null for position-only setpoints"),
    ("vy_m_s", "east [m/s]"), ("vz_m_s", "down [m/s]"),
    ("yaw_rad", "yaw setpoint [rad]"),
)
ERROR_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("x_m", "tracking error north, estimate minus reference [m]"), ("y_m", "east [m]"),
    ("z_m", "down [m]"), ("yaw_rad", "yaw error, estimate minus reference [rad]"),
)
ACTUATION_COLUMNS = (
    ("t_s", "vehicle time since the recorder started [s]"),
    ("thrust_n", "collective thrust [N]"),
    ("tau_x_n_m", "torque about body x (FRD) [N m]"), ("tau_y_n_m", "about y [N m]"),
    ("tau_z_n_m", "about z [N m]"),
)
SAMPLE_CHANNELS = {
    "/samples/state": ("rcac.StateSamples", STATE_COLUMNS),
    "/samples/setpoint": ("rcac.SetpointSamples", SETPOINT_COLUMNS),
    "/samples/tracking_error": ("rcac.TrackingErrorSamples", ERROR_COLUMNS),
    "/samples/actuation": ("rcac.ActuationSamples", ACTUATION_COLUMNS),
}

# view and event channels: topic -> schema name
VIEW_CHANNELS = {
    "/estimate/pose": "foxglove.PoseInFrame",
    "/setpoint/pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/estimate/velocity": "rcac.Velocity",
    "/tracking_error": "rcac.TrackingError",
}
EVENT_CHANNELS = {
    "/flight_mode": "rcac.FlightMode",
    "/log": "foxglove.Log",
    "/parameters": "rcac.Parameters",
    "/timing": "rcac.Timing",
}
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
PARAMETER_ROLES = ("backup", "flown", "restored")
TIMING_KINDS = ("pace", "setpoint_gap", "telemetry_gap", "behind", "vehicle_step",
                "vehicle_behind")


def _time(description: str) -> dict:
    return {"type": "object", "title": "time", "description": description,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _numbers(keys: str, title: str, description: str, nullable: bool = False) -> dict:
    kind = ["number", "null"] if nullable else "number"
    return {"title": title, "description": description, "type": "object",
            "properties": {k: {"type": kind} for k in keys}, "required": list(keys)}


def _vector3(description: str) -> dict:
    return _numbers("xyz", "foxglove.Vector3", description)


def _quaternion(description: str) -> dict:
    return _numbers("xyzw", "foxglove.Quaternion", description)


def _object(title: str, description: str, properties: dict, required=None) -> dict:
    return {"title": title, "description": description, "type": "object",
            "properties": properties, "required": list(required or properties)}


def _samples_schema(name: str, columns: tuple) -> dict:
    props = {"count": {"type": "integer", "minimum": 0, "description": "samples in each column"}}
    props |= {key: {"type": "string", "contentEncoding": "base64",
                    "description": f"little-endian float64 x count: {text}"}
              for key, text in columns}
    return _object(name, "consecutive samples as columns of equal length", props)


def json_schemas() -> dict[str, dict]:
    """Schema name -> JSON schema of every channel of a recording."""
    pose = _object("foxglove.Pose", "Pose in 3D space",
                   {"position": _vector3("Point denoting position in 3D space"),
                    "orientation": _quaternion("Quaternion denoting orientation in 3D space")})
    level = {"title": "foxglove.LogLevel", "description": "Log level",
             "oneOf": [{"title": t, "const": c} for t, c in
                       (("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3),
                        ("ERROR", 4), ("FATAL", 5))]}
    stamp = {"timestamp": _time("log time of the sample"),
             "t_s": {"type": "number", "description": "vehicle time since start [s]"}}
    schemas = {
        "foxglove.PoseInFrame": _object(
            "foxglove.PoseInFrame", "A timestamped pose for an object or reference frame in 3D "
            "space", {"timestamp": _time("Timestamp of pose"),
                      "frame_id": {"type": "string"}, "pose": pose}),
        "foxglove.FrameTransform": _object(
            "foxglove.FrameTransform", "A transform between two reference frames in 3D space",
            {"timestamp": _time("Timestamp of transform"),
             "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
             "translation": _vector3("position of the child frame's origin in the parent"),
             "rotation": _quaternion("orientation of the child frame in the parent")}),
        "foxglove.Log": _object(
            "foxglove.Log", "A log message",
            {"timestamp": _time("Timestamp of log message"), "level": level,
             "message": {"type": "string"}, "name": {"type": "string"},
             "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}}),
        "rcac.Velocity": _object(
            "rcac.Velocity", "estimated velocity NED [m/s] and body rates FRD [rad/s]",
            {"timestamp": _time("log time"), "linear": _vector3("velocity NED [m/s]"),
             "angular": _numbers("xyz", "rcac.NullableVector3",
                                 "body rates FRD [rad/s], null if not given", nullable=True)}),
        "rcac.TrackingError": _object(
            "rcac.TrackingError", "estimate minus reference, NED [m] and yaw [rad]",
            {**stamp, **{k: {"type": "number"} for k in ("x", "y", "z", "yaw")}}),
        "rcac.FlightMode": _object(
            "rcac.FlightMode", "flight mode and state",
            {**stamp, "mode": {"type": "string"}, "armed": {"type": "boolean"},
             "in_air": {"type": "boolean"}}),
        "rcac.Parameters": _object(
            "rcac.Parameters", "a PX4 parameter set: backup (before upload), flown, restored",
            {**stamp, "role": {"enum": list(PARAMETER_ROLES)},
             "values": {"type": "object", "additionalProperties": {"type": ["number", "null"]}}}),
        "rcac.Timing": _object(
            "rcac.Timing", "how well the flight kept time: pace (achieved speed factor of a "
            "window of wall time), setpoint_gap, telemetry_gap, behind (a window below the "
            "speed factor in force), vehicle_step (the simulated vehicle changed its speed "
            "factor), vehicle_behind (it said it was behind)",
            {**stamp, "kind": {"enum": list(TIMING_KINDS)},
             "end_s": {"type": "number", "description": "end, vehicle time since start [s]"},
             "speed_factor": {"type": ["number", "null"],
                              "description": "achieved (pace, behind, vehicle_behind) or "
                              "new (vehicle_step) speed factor [vehicle s / wall s]"},
             "text": {"type": "string"}}),
    }
    for name, columns in SAMPLE_CHANNELS.values():
        schemas[name] = _samples_schema(name, columns)
    return schemas


def encode_numbers(obj: dict) -> bytes:
    """JSON bytes of a message whose only strings are keys and fixed names: floats in shortest
    round-trip form, NaN and infinities as ``null`` (JSON has no NaN)."""
    text = json.dumps(obj, separators=(",", ":"))
    if "NaN" in text or "Infinity" in text:
        text = text.replace("-Infinity", "null").replace("Infinity", "null").replace(
            "NaN", "null")
    return text.encode()


def encode_text(obj: dict) -> bytes:
    """JSON bytes of a message with free text (log lines, names); numbers must be finite."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def foxglove_time(log_time_ns: int) -> dict:
    """``{"sec", "nsec"}`` of a log time [ns] (clamped at 0)."""
    ns = max(0, int(log_time_ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def encode_columns(keys: tuple[str, ...], rows: list[tuple]) -> bytes:
    """JSON bytes of a sample batch: ``rows`` of floats, one tuple per sample in ``keys``
    order, as base64 columns of little-endian float64."""
    a = np.array(rows, dtype="<f8").reshape(len(rows), len(keys))
    doc = {"count": len(rows)}
    for i, key in enumerate(keys):
        doc[key] = base64.b64encode(a[:, i].tobytes()).decode("ascii")
    return json.dumps(doc, separators=(",", ":")).encode()


def decode_columns(doc: dict, keys: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """Columns of one decoded sample batch (a column it lacks, or of the wrong length, reads
    as NaN); None if the message is not a sample batch."""
    n = doc.get("count") if isinstance(doc, dict) else None
    if not isinstance(n, int) or n < 0:
        return None
    out = {}
    for key in keys:
        try:
            col = np.frombuffer(binascii.a2b_base64(doc[key]), dtype="<f8")
        except (KeyError, TypeError, ValueError):
            col = None
        out[key] = col if col is not None and col.size == n else np.full(n, np.nan)
    return out

"""What a flight looks like in Rerun: the entity layout, the blueprint, and sending samples.

Entity layout (world NED: x north, y east, z down; body FRD; SI units):

    world                 ViewCoordinates FRD, static: x forward (north), y right (east),
                          z down; rerun 0.41 has no NED name, and its RIGHT_HAND_Z_DOWN
                          is x right, y back, z down (not NED)
    world/reference_path  LineStrips3D, static: the mission's path [m]
    world/flown_path      LineStrips3D, one 2-point segment per sample (previous -> current
                          position) [m]; the blueprint shows all segments up to the cursor
    world/vehicle         Transform3D per sample (translation = position [m], rotation = the
                          body FRD -> NED quaternion), with a static Boxes3D and TransformAxes3D
    world/setpoint        Points3D per sample: the position setpoint [m]
    errors/x, /y, /z      Scalars per sample: position tracking error, position - setpoint [m]
    errors/yaw            Scalars per sample: yaw tracking error [rad]
    events                TextLog: mode changes, aborts, ...

All of it is on the ``flight_time`` timeline (a duration, seconds since the flight's start);
:func:`default_blueprint` puts the 3D view next to the error plots and the event log.
Quaternions are (w, x, y, z) body -> NED in this project and (x, y, z, w) in Rerun; the one
conversion is :func:`quaternion_wxyz_to_rerun_xyzw`. Non-finite values are not sent: each
entity gets a row only where its values are finite (:func:`send_samples` returns the row
counts). The functions take the ``rerun`` module (``rr``, or its blueprint module ``rrb``)
as an argument: nothing here imports it.
"""

from __future__ import annotations

import numpy as np

TIMELINE = "flight_time"
WORLD = "world"
REFERENCE_PATH = "world/reference_path"
FLOWN_PATH = "world/flown_path"
VEHICLE = "world/vehicle"
SETPOINT = "world/setpoint"
ERRORS = {"x": "errors/x", "y": "errors/y", "z": "errors/z", "yaw": "errors/yaw"}
EVENTS = "events"
GAINS = tuple(f"gains/{loop}/{g}" for loop in "xyz" for g in ("k_p1", "k_p2", "k_i"))
"""The 9 outer gains of a learning flight (``fly --learn-in-flight``), SI, x/y/z rows."""


def quaternion_wxyz_to_rerun_xyzw(quaternion_wxyz: np.ndarray) -> np.ndarray:
    """Body FRD -> NED quaternions, (..., 4) scalar first, as Rerun's (x, y, z, w)."""
    q = np.asarray(quaternion_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def default_blueprint(rrb, gains: bool = False):
    """The layout: the NED world on the left; position errors, yaw error, events right; with
    ``gains`` the outer gains over time too (a learning flight)."""
    trail = rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.cursor_relative())])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=f"/{WORLD}", name="world (NED)",
                              overrides={f"/{FLOWN_PATH}": trail}),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/errors", name="position error [m]",
                                   contents=[f"/{ERRORS[a]}" for a in "xyz"]),
                rrb.TimeSeriesView(origin="/errors", name="yaw error [rad]",
                                   contents=[f"/{ERRORS['yaw']}"]),
                *([rrb.TimeSeriesView(origin="/gains", name="outer gains (SI)")]
                  if gains else []),
                rrb.TextLogView(origin=f"/{EVENTS}", name="events"),
                row_shares=[3, 2, 2, 1] if gains else [3, 2, 1]),
            column_shares=[3, 2]),
        collapse_panels=True)


def log_static(rec, rr, reference_path_ned_m: np.ndarray | None) -> None:
    """World frame, reference path, vehicle shape and series styles (static)."""
    rec.log(WORLD, rr.ViewCoordinates.FRD, static=True)
    if reference_path_ned_m is not None:
        path = np.asarray(reference_path_ned_m, dtype=float).reshape(-1, 3)
        path = path[np.isfinite(path).all(axis=1)]
        if len(path) >= 2:
            rec.log(REFERENCE_PATH, rr.LineStrips3D([path], colors=[[150, 150, 150]],
                                                    radii=0.015), static=True)
    rec.log(FLOWN_PATH, rr.LineStrips3D.from_fields(colors=[[255, 140, 0]], radii=0.02),
            static=True)
    rec.log(VEHICLE, rr.Boxes3D(half_sizes=[[0.25, 0.25, 0.05]], colors=[[60, 120, 220]]),
            rr.TransformAxes3D(0.5), static=True)
    rec.log(SETPOINT, rr.Points3D.from_fields(colors=[[220, 40, 40]], radii=0.06), static=True)
    styles = {"x": ([230, 60, 60], "x error [m]"), "y": ([60, 170, 60], "y error [m]"),
              "z": ([60, 100, 230], "z error [m]"), "yaw": ([230, 150, 30], "yaw error [rad]")}
    for axis, (color, label) in styles.items():
        rec.log(ERRORS[axis], rr.SeriesLines(colors=[color], names=[label]), static=True)


def send_samples(rec, rr, t_s: np.ndarray, position_ned_m: np.ndarray,
                  quaternion_wxyz: np.ndarray | None, setpoint_ned_m: np.ndarray,
                  error_ned_m: np.ndarray, yaw_error_rad: np.ndarray,
                  previous_position: np.ndarray | None) -> tuple[dict, np.ndarray | None]:
    """Send n samples (arrays: t (n,) [s], positions (n, 3) [m] NED, quaternions (n, 4)
    w, x, y, z body -> NED or None, errors (n, 3) [m] and (n,) [rad]) as columns.

    Returns the rows sent per entity and the last finite position (the start of the next
    flown-path segment).
    """
    rows: dict[str, int] = {}

    def send(entity: str, mask: np.ndarray, columns_of) -> None:
        count = int(mask.sum())
        if count:
            time_column = rr.TimeColumn(TIMELINE, duration=t_s[mask])
            rec.send_columns(entity, indexes=[time_column], columns=columns_of(mask))
        rows[entity] = count

    finite_position = np.isfinite(position_ned_m).all(axis=1)
    points = position_ned_m[finite_position]
    if len(points):
        start = points[0] if previous_position is None else previous_position
        segments = np.stack((np.vstack((start, points[:-1])), points), axis=1)
        send(FLOWN_PATH, finite_position,
             lambda m: rr.LineStrips3D.columns(strips=segments))  # (k, 2, 3)
        previous_position = points[-1]
    else:
        rows[FLOWN_PATH] = 0
    if quaternion_wxyz is None:
        send(VEHICLE, finite_position,
             lambda m: rr.Transform3D.columns(translation=position_ned_m[m]))
    else:
        pose = finite_position & np.isfinite(quaternion_wxyz).all(axis=1)
        send(VEHICLE, pose, lambda m: rr.Transform3D.columns(
            translation=position_ned_m[m],
            quaternion=quaternion_wxyz_to_rerun_xyzw(quaternion_wxyz[m])))
    send(SETPOINT, np.isfinite(setpoint_ned_m).all(axis=1),
         lambda m: rr.Points3D.columns(positions=setpoint_ned_m[m]).partition([1] * int(m.sum())))
    for i, axis in enumerate("xyz"):
        send(ERRORS[axis], np.isfinite(error_ned_m[:, i]),
             lambda m, i=i: rr.Scalars.columns(scalars=error_ned_m[m, i]))
    send(ERRORS["yaw"], np.isfinite(yaw_error_rad),
         lambda m: rr.Scalars.columns(scalars=yaw_error_rad[m]))
    return rows, previous_position

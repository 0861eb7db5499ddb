"""Mission files and the reference trajectories r(t), r'(t), yaw(t) they define.

A mission file (TOML) speaks in the ``local_ned`` frame: metres north, east and down from the
point where the mission starts (in flight, the vehicle hovering at ``start_altitude_m`` above
home; in learning, the model's initial position). Down is positive, so a climb is a negative z.

    name = "helix"
    frame = "local_ned"
    yaw_rad = 0.0              # reference yaw [rad], held constant
    start_altitude_m = 2.0     # flight only: take-off height above home before the mission [m]
    duration_s = 100.0         # default length of a run [s]

    [trajectory]
    kind = "helix"             # or "waypoints"
    ...

Trajectory kinds:

- ``waypoints``: ``points_m = [[n, e, d], ...]`` and ``times_s = [t0, t1, ...]``
  (non-decreasing, default all at 0: the last one wins). The reference is a step to each
  point at its time (the origin before the first); no velocity command, as in the paper.
- ``helix``: ``center_m``, ``radius_m``, ``omega_rad_s``, ``climb_m_s`` (altitude rate, up
  positive) and ``phase_rad``:
  ``r = center + (R cos(w t + phase), R sin(w t + phase), -climb t)``.

A third kind has no file form: ``samples``, a recorded setpoint stream (time, position,
velocity) held between samples (:func:`sampled_mission`), which is how a real flight's
setpoints are replayed into the target model.

The built-in missions ``waypoint`` and ``helix`` live in the project's ``missions/`` folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path

import numpy as np

from rcac_companion.errors import MissionError
from sim.aot import njit
from sim.toml_fields import REQUIRED, Fields, read_toml

FRAMES = ("local_ned",)


class TrajectoryKind(IntEnum):
    """Reference trajectory families (the integer is what the compiled loops see)."""

    WAYPOINTS = 0
    HELIX = 1
    SAMPLES = 2


@njit(cache=True)
def reference(kind, params, t):
    """Reference at time t [s]: ``(n, e, d, vn, ve, vd)`` in local NED [m, m/s].

    ``params`` is :attr:`Mission.params` for ``kind``.
    """
    if kind == 2:  # samples [n, t_0, n_0, e_0, d_0, vn_0, ve_0, vd_0, t_1, ...], held
        n = int(params[0])
        lo, hi = 0, n - 1
        if t <= params[1]:
            hi = 0
        while lo < hi:  # the last sample at or before t
            mid = (lo + hi + 1) // 2
            if params[1 + 7 * mid] <= t:
                lo = mid
            else:
                hi = mid - 1
        b = 1 + 7 * hi
        return (params[b + 1], params[b + 2], params[b + 3], params[b + 4], params[b + 5],
                params[b + 6])
    if kind == 0:
        count = int(params[0])
        rn = re = rd = 0.0
        for i in range(count):
            base = 1 + 4 * i
            if t >= params[base]:
                rn, re, rd = params[base + 1], params[base + 2], params[base + 3]
        return rn, re, rd, 0.0, 0.0, 0.0
    cn, ce, cd, radius, omega, climb, phase = (
        params[0], params[1], params[2], params[3], params[4], params[5], params[6]
    )
    a = omega * t + phase
    ca, sa = math.cos(a), math.sin(a)
    return (
        cn + radius * ca, ce + radius * sa, cd - climb * t,
        -radius * omega * sa, radius * omega * ca, -climb,
    )


reference_python = reference.py_func
""":func:`reference` run as plain Python, for callers outside the compiled loops (the flight
app at its setpoint rate, log fits): numba is never imported there (on a companion computer
its import and start cost seconds), and the numbers are the same (tests/test_missions.py)."""


@dataclass(frozen=True)
class Mission:
    """A validated mission.

    Attributes:
        name: mission name.
        source: the file it came from.
        kind: trajectory family.
        params: trajectory parameters as the compiled loops take them.
        yaw_rad: reference yaw [rad].
        start_altitude_m: flight take-off height above home [m].
        duration_s: default run length [s].
        frame: always ``local_ned``.
    """

    name: str
    source: str
    kind: TrajectoryKind
    params: np.ndarray
    yaw_rad: float
    start_altitude_m: float
    duration_s: float
    frame: str = "local_ned"

    def reference(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] references (local NED), each of shape (len(t), 3)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        kind = int(self.kind)
        out = np.array([reference_python(kind, self.params, float(ti)) for ti in t])
        return out[:, :3], out[:, 3:]

    def as_dict(self) -> dict:
        """Plain data for a gains file's provenance."""
        return {
            "name": self.name,
            "source": self.source,
            "kind": self.kind.name.lower(),
            "params": self.params.tolist(),
            "yaw_rad": self.yaw_rad,
            "start_altitude_m": self.start_altitude_m,
            "duration_s": self.duration_s,
            "frame": self.frame,
        }


def sampled_mission(name: str, t_s, position_ned_m, velocity_ned_m_s=None, yaw_rad: float = 0.0,
                    source: str = "") -> Mission:
    """A mission that replays a setpoint stream: at time t the last sample at or before t
    (the first one before it). ``t_s`` (n,) non-decreasing [s], positions (n, 3) local NED
    [m], velocities (n, 3) [m/s] or None (zero); NaN velocity counts as zero."""
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(position_ned_m, dtype=float).reshape(-1, 3)
    vel = (np.zeros_like(pos) if velocity_ned_m_s is None
           else np.nan_to_num(np.asarray(velocity_ned_m_s, dtype=float).reshape(-1, 3)))
    if t.size == 0 or t.size != pos.shape[0] or pos.shape != vel.shape:
        raise MissionError(f"{name}: need as many times as positions and velocities")
    if np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)) or not np.all(np.isfinite(pos)):
        raise MissionError(f"{name}: sample times must be finite and non-decreasing, "
                           "positions finite")
    params = np.concatenate([[float(t.size)], np.column_stack([t, pos, vel]).ravel()])
    return Mission(name=name, source=source, kind=TrajectoryKind.SAMPLES, params=params,
                   yaw_rad=float(yaw_rad), start_altitude_m=0.0, duration_s=float(t[-1]))


BUILTIN_MISSIONS = ("waypoint", "helix")


def builtin_mission_path(name: str) -> Path:
    """Where the built-in mission ``name`` lives: the checkout's ``missions/`` folder, or the
    copy packaged into the wheel."""
    checkout = Path(__file__).resolve().parent.parent / "missions" / f"{name}.toml"
    if checkout.is_file():
        return checkout
    return Path(str(resources.files("rcac_companion") / "builtin_missions" / f"{name}.toml"))


def resolve_mission(name_or_path: str) -> Path:
    """A built-in mission name or a path to a mission file."""
    if name_or_path in BUILTIN_MISSIONS:
        return builtin_mission_path(name_or_path)
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in name_or_path:
        return path
    raise MissionError(
        f"unknown mission {name_or_path!r}: give one of {', '.join(BUILTIN_MISSIONS)} "
        "or the path of a mission .toml file"
    )


def load_mission(name_or_path: str) -> Mission:
    """Load and validate a mission by built-in name or path; raises :class:`MissionError`."""
    path = resolve_mission(name_or_path)
    top = Fields(read_toml(path, MissionError), str(path), MissionError)
    name = top.string("name", path.stem)
    top.string("frame", "local_ned", choices=FRAMES)
    yaw = top.number("yaw_rad", 0.0)
    start_alt = top.number("start_altitude_m", 2.0, positive=True)
    duration = top.number("duration_s", 100.0, positive=True)
    top.string("description", "")
    traj = top.table_of("trajectory", REQUIRED)
    top.finish()
    kind_name = traj.string("kind", REQUIRED, choices=("waypoints", "helix"))
    if kind_name == "waypoints":
        kind = TrajectoryKind.WAYPOINTS
        points = traj.raw("points_m", REQUIRED)
        if not isinstance(points, list) or not points:
            raise traj.fail("points_m", "expected a non-empty list of [n, e, d] points")
        rows = []
        for i, p in enumerate(points):
            rows.append(Fields({"p": p}, f"{traj.where} points_m[{i}]", MissionError)
                        .numbers("p", length=3))
        times = traj.numbers("times_s", [0.0] * len(rows), length=len(rows))
        if any(b < a for a, b in zip(times, times[1:])) or times[0] < 0.0:
            raise traj.fail("times_s", f"must be non-negative and non-decreasing, found {times}")
        params = [float(len(rows))]
        for t, p in zip(times, rows):
            params += [t, *p]
    else:
        kind = TrajectoryKind.HELIX
        params = [
            *traj.numbers("center_m", [0.0, 0.0, 0.0], length=3),
            traj.number("radius_m", REQUIRED, minimum=0.0),
            traj.number("omega_rad_s", REQUIRED),
            traj.number("climb_m_s", 0.0),
            traj.number("phase_rad", 0.0),
        ]
    traj.finish()
    return Mission(
        name=name, source=str(path), kind=kind, params=np.array(params, dtype=np.float64),
        yaw_rad=yaw, start_altitude_m=start_alt, duration_s=duration,
    )

"""The live view of a flight in Rerun, and the same view of a recorded flight.

A flight is streamed to a Rerun viewer (rerun-sdk >= 0.41, the optional ``rerun`` extra,
imported only inside the functions that need it) through one of four sinks, chosen by a
``--rerun`` spec (:func:`parse_rerun_spec`):

    spawn            start a local viewer (rerun's default port 9876) and stream to it
    serve[:PORT]     serve the stream over gRPC (default port 9876) for a viewer elsewhere,
                     e.g. a ground station: ``rerun --connect rerun+http://HOST:PORT/proxy``
    connect:URL      stream to a running viewer, e.g. connect:rerun+http://127.0.0.1:9876/proxy
    save:FILE.rrd    write a recording file (no viewer; ``rerun FILE.rrd`` opens it later)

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
a default blueprint puts the 3D view next to the error plots and the event log. Quaternions
are (w, x, y, z) body -> NED in this project and (x, y, z, w) in Rerun; the one conversion is
:func:`quaternion_wxyz_to_rerun_xyzw`. Non-finite values are not sent: each entity gets a row
only where its values are finite (the row counts are reported).

:class:`LiveView` never blocks and never raises into the flight: ``sample()`` puts a tuple
on a bounded queue (when it is full the sample is dropped and counted), and one worker
thread per view owns its own ``rr.RecordingStream`` (never the global one) and sends the
queue in batches with ``send_columns`` every ``batch_period_s``. A viewer that is not
reachable is probed (TCP, 0.3 s) before rerun's gRPC client is started, because that client
blocks for 5 s when it cannot connect and again for 5 s at shutdown; until a probe succeeds
(every second) samples are dropped and counted. ``close()`` returns within ``timeout_s``
whatever the sink does; a worker still inside a rerun call then finishes in the background,
and an exit handler waits for it (at most a few seconds) so the process exits cleanly.

:func:`log_recorded_flight` sends a whole recorded flight at once (``replay --rerun``).

Not done: the viewer's data is not acknowledged, so ``sent`` counts samples handed to the
Rerun SDK; a viewer that goes away mid-flight loses what was sent after it went (the error
is listed).
"""

from __future__ import annotations

import atexit
import enum
import importlib
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from rcac_companion.errors import RcacError

APPLICATION_ID = "rcac_companion"
TIMELINE = "flight_time"
DEFAULT_PORT = 9876  # Rerun's default gRPC port (viewer and server)
SPEC_CHOICES = "spawn, serve, serve:PORT, connect:URL or save:FILE.rrd"
INSTALL_HINT = "the Rerun view needs rerun-sdk: pip install 'rcac-companion[rerun]'"

WORLD = "world"
REFERENCE_PATH = "world/reference_path"
FLOWN_PATH = "world/flown_path"
VEHICLE = "world/vehicle"
SETPOINT = "world/setpoint"
ERRORS = {"x": "errors/x", "y": "errors/y", "z": "errors/z", "yaw": "errors/yaw"}
EVENTS = "events"

_SAMPLE_WIDTH = 15  # t, position 3, quaternion 4, setpoint 3, error 3, yaw error
_PROBE_TIMEOUT_S = 0.3
_PROBE_INTERVAL_S = 1.0
_MAX_ERRORS = 10


class RerunSpecError(RcacError, ValueError):
    """A ``--rerun`` spec is not one of the sink forms, or names a bad port, URL or file."""


class RerunUnavailableError(RcacError):
    """rerun-sdk (the ``rerun`` extra) is not installed or too old."""


class SinkKind(enum.Enum):
    """Where a Rerun stream goes."""

    SPAWN = "spawn"
    SERVE = "serve"
    CONNECT = "connect"
    SAVE = "save"


@dataclass(frozen=True)
class RerunSink:
    """A parsed ``--rerun`` spec.

    Attributes:
        kind: the sink.
        port: TCP port of ``serve`` (and of the viewer ``spawn`` starts).
        url: the viewer's URL for ``connect`` (``rerun+http://HOST:PORT/proxy``).
        path: the ``.rrd`` file of ``save``.
    """

    kind: SinkKind
    port: int | None = None
    url: str | None = None
    path: Path | None = None

    @property
    def target(self) -> str:
        """Where the stream goes, for messages (a viewer URL or a file)."""
        if self.kind is SinkKind.SAVE:
            return str(self.path)
        if self.kind is SinkKind.CONNECT:
            return str(self.url)
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    def probe_address(self) -> tuple[str, int] | None:
        """(host, port) to probe before connecting, or None for sinks that need no viewer."""
        if self.kind is SinkKind.SPAWN:
            return ("127.0.0.1", int(self.port or DEFAULT_PORT))
        if self.kind is SinkKind.CONNECT:
            parts = urlsplit(str(self.url))
            default = DEFAULT_PORT if parts.scheme == "rerun+http" else 443
            return (str(parts.hostname), parts.port or default)
        return None


def parse_rerun_spec(spec: str) -> RerunSink:
    """Parse ``spawn | serve | serve:PORT | connect:URL | save:FILE.rrd``.

    ``connect`` alone means the local viewer, ``rerun+http://127.0.0.1:9876/proxy``. A URL
    has the scheme rerun+http, rerun+https or rerun, a host and the path /proxy. A save file
    ends in .rrd and its folder exists.

    Raises:
        RerunSpecError: anything else, with a message naming the choices.
    """
    text = str(spec).strip()
    kind_text, sep, arg = text.partition(":")
    choices = f"expected {SPEC_CHOICES}"
    try:
        kind = SinkKind(kind_text.lower())
    except ValueError:
        raise RerunSpecError(f"--rerun {text!r}: {choices}") from None
    if kind is SinkKind.SPAWN:
        if sep:
            raise RerunSpecError(f"--rerun {text!r}: spawn takes no argument; {choices}")
        return RerunSink(kind, port=DEFAULT_PORT)
    if kind is SinkKind.SERVE:
        return RerunSink(kind, port=_port(arg, text) if sep else DEFAULT_PORT)
    if kind is SinkKind.CONNECT:
        url = arg.strip() if sep else f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
        return RerunSink(kind, url=_viewer_url(url, text))
    if not arg.strip():
        raise RerunSpecError(f"--rerun {text!r}: save needs a file, save:FILE.rrd")
    path = Path(arg.strip()).expanduser()
    if path.suffix != ".rrd":
        raise RerunSpecError(f"--rerun {text!r}: the file must end in .rrd ({path.name})")
    if not path.parent.is_dir():
        raise RerunSpecError(f"--rerun {text!r}: folder {path.parent} does not exist")
    if path.is_dir():
        raise RerunSpecError(f"--rerun {text!r}: {path} is a folder")
    return RerunSink(kind, path=path)


def _port(text: str, spec: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise RerunSpecError(f"--rerun {spec!r}: port {text!r} is not an integer in 1..65535")
    return port


def _viewer_url(url: str, spec: str) -> str:
    parts = urlsplit(url)
    if parts.scheme not in ("rerun+http", "rerun+https", "rerun"):
        raise RerunSpecError(f"--rerun {spec!r}: the URL must start with rerun+http://, "
                             "rerun+https:// or rerun://, e.g. "
                             f"connect:rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy")
    try:
        port = parts.port
    except ValueError:
        port = -1
    if not parts.hostname or (port is not None and not 1 <= port <= 65535):
        raise RerunSpecError(f"--rerun {spec!r}: the URL needs a host and a port in 1..65535")
    if parts.path != "/proxy":
        raise RerunSpecError(f"--rerun {spec!r}: the URL's path must be /proxy")
    return url


def import_rerun():
    """The ``rerun`` module, or :class:`RerunUnavailableError` with the install hint."""
    try:
        rr = importlib.import_module("rerun")
    except ImportError:
        raise RerunUnavailableError(INSTALL_HINT) from None
    if not hasattr(rr, "Scalars") or not hasattr(rr, "TransformAxes3D"):
        version = getattr(rr, "__version__", "?")
        raise RerunUnavailableError(f"rerun-sdk {version} is too old; {INSTALL_HINT}")
    return rr


def quaternion_wxyz_to_rerun_xyzw(quaternion_wxyz: np.ndarray) -> np.ndarray:
    """Body FRD -> NED quaternions, (..., 4) scalar first, as Rerun's (x, y, z, w)."""
    q = np.asarray(quaternion_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def default_blueprint(rrb):
    """The layout: the NED world on the left; position errors, yaw error, events right."""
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
                rrb.TextLogView(origin=f"/{EVENTS}", name="events"),
                row_shares=[3, 2, 1]),
            column_shares=[3, 2]),
        collapse_panels=True)


def _log_static(rec, rr, reference_path_ned_m: np.ndarray | None) -> None:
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


def _send_samples(rec, rr, t_s: np.ndarray, position_ned_m: np.ndarray,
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


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:240]


def _viewer_reachable(address: tuple[str, int]) -> bool:
    try:
        with socket.create_connection(address, timeout=_PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def _start_sink(rec, rr, sink: RerunSink, blueprint, *, probe: bool) -> tuple[bool, str]:
    """Attach ``sink`` to ``rec``; returns (ready, target). ``probe``: for viewer sinks,
    first check that the viewer's port answers (rerun's client blocks 5 s when it does not)."""
    if sink.kind is SinkKind.SAVE:
        rec.save(sink.path, default_blueprint=blueprint)
        return True, str(sink.path)
    if sink.kind is SinkKind.SERVE:
        url = rec.serve_grpc(grpc_port=sink.port, default_blueprint=blueprint,
                             server_memory_limit="512MiB")
        return True, url or sink.target
    address = sink.probe_address()
    if probe and address is not None and not _viewer_reachable(address):
        return False, sink.target
    url = sink.target if sink.kind is SinkKind.SPAWN else str(sink.url)
    rec.connect_grpc(url, default_blueprint=blueprint)
    return True, url


def _spawn_viewer(rr, rec, sink: RerunSink) -> None:
    """Start a local viewer (the binary shipped in the rerun-sdk wheel when found)."""
    executable = None
    try:
        cli = importlib.import_module("rerun_cli")
        candidate = Path(cli.__file__).with_name("rerun")
        executable = str(candidate) if candidate.exists() else None
    except ImportError:
        pass
    rr.spawn(port=int(sink.port or DEFAULT_PORT), connect=False, recording=rec,
             executable_path=executable, hide_welcome_screen=True)


_OPEN_VIEWS: set[LiveView] = set()
_EXIT_HANDLER: list[bool] = []


def _close_views_at_exit(wait_s: float = 6.0) -> None:
    """Close views left open and wait (bounded) for their workers, so that no worker is
    inside a rerun call while the interpreter finalizes (that aborts the process)."""
    deadline = time.monotonic() + wait_s
    for view in list(_OPEN_VIEWS):
        view.close()
    for view in list(_OPEN_VIEWS):
        view._thread.join(max(0.0, deadline - time.monotonic()))


class LiveView:
    """A flight streamed to Rerun while it flies; see the module docstring.

    Open with :meth:`open`; call :meth:`sample` from the flight loop (one thread) and
    :meth:`close` at the end (or use the view as a context manager).
    """

    def __init__(self, sink: RerunSink, *, name: str,
                 reference_path_ned_m: np.ndarray | None = None, queue_size: int = 4096,
                 batch_period_s: float = 0.05, batch_max: int = 1024) -> None:
        """Use :meth:`open`. ``queue_size`` [samples] bounds what waits for the worker;
        ``batch_period_s`` [s] is how long the worker gathers samples before sending."""
        self._rr = import_rerun()
        self.sink = sink
        self.name = str(name)
        self.target = sink.target
        self._reference = reference_path_ned_m
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self._batch_period_s = float(batch_period_s)
        self._batch_max = max(1, int(batch_max))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._drain_deadline = float("inf")
        self._abandoned = False
        self._closed = False
        self._report: dict | None = None
        self._samples = 0
        self._events = 0
        self._sent = 0
        self._events_sent = 0
        self._rows: dict[str, int] = {}
        self._errors: list[str] = []
        self._more_errors = 0
        if not _EXIT_HANDLER:
            atexit.register(_close_views_at_exit)
            _EXIT_HANDLER.append(True)
        self._thread = threading.Thread(target=self._run, name=f"rerun-live-{self.name}",
                                        daemon=True)
        _OPEN_VIEWS.add(self)
        self._thread.start()

    @classmethod
    def open(cls, spec: str, *, name: str,
             reference_path_ned_m: np.ndarray | None = None, **options) -> LiveView:
        """Start a view for ``spec`` (see :func:`parse_rerun_spec`) named ``name``, with the
        mission's path ``reference_path_ned_m`` ((N, 3) [m] NED) drawn if given.

        Returns at once: the sink is set up by the view's worker thread.

        Raises:
            RerunSpecError: a bad spec.
            RerunUnavailableError: rerun-sdk is not installed (one line with the hint).
        """
        return cls(parse_rerun_spec(spec), name=name,
                   reference_path_ned_m=reference_path_ned_m, **options)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def sample(self, t_s: float, position_ned_m, quaternion_wxyz, setpoint_ned_m,
               error_ned_m, yaw_error_rad: float) -> None:
        """Queue one sample; never blocks, never raises (a full queue drops and counts it).

        Args:
            t_s: flight time [s].
            position_ned_m: position (3,) [m] NED.
            quaternion_wxyz: attitude (4,) w, x, y, z, body FRD -> NED.
            setpoint_ned_m: position setpoint (3,) [m] NED.
            error_ned_m: position - setpoint (3,) [m] NED.
            yaw_error_rad: yaw - yaw setpoint [rad], wrapped.
        """
        self._samples += 1
        if self._closed:
            return
        try:
            item = (t_s, *position_ned_m, *quaternion_wxyz, *setpoint_ned_m, *error_ned_m,
                    yaw_error_rad)
        except TypeError as exc:
            self._note(exc)
            return
        if len(item) != _SAMPLE_WIDTH:
            self._note(ValueError(f"a sample has {len(item)} numbers, not {_SAMPLE_WIDTH} "
                                  "(t, position 3, quaternion 4, setpoint 3, error 3, yaw)"))
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            pass

    def event(self, t_s: float, text: str) -> None:
        """Queue a text log entry at flight time ``t_s`` [s]; never blocks or raises."""
        self._events += 1
        if self._closed:
            return
        try:
            self._queue.put_nowait((t_s, str(text)))
        except queue.Full:
            pass

    def close(self, timeout_s: float = 1.5) -> dict:
        """Stop the view within about ``timeout_s`` [s] and report.

        Returns ``{"sink", "target", "sent", "dropped", "events_sent", "events_dropped",
        "rows", "errors"}``: samples handed to Rerun, samples not (queue full, no viewer,
        not sent in time), the same for events, rows per entity, and what went wrong.
        ``sent + dropped`` is the number of ``sample()`` calls.
        """
        if self._report is not None:
            return dict(self._report)
        self._closed = True
        start = time.monotonic()
        self._drain_deadline = start + 0.6 * timeout_s
        self._stop.set()
        try:
            self._queue.put_nowait(())  # wakes a waiting worker; not a sample or event
        except queue.Full:
            pass
        self._thread.join(max(0.0, timeout_s - (time.monotonic() - start)))
        with self._lock:
            if self._thread.is_alive():
                self._abandoned = True
                self._note(TimeoutError(f"the Rerun sink ({self.target}) did not finish in "
                                        f"{timeout_s:g} s; it is closed in the background"))
            else:
                _OPEN_VIEWS.discard(self)
            dropped = self._samples - self._sent
            self._report = {
                "sink": self.sink.kind.value, "target": self.target,
                "sent": self._sent, "dropped": dropped,
                "events_sent": self._events_sent,
                "events_dropped": self._events - self._events_sent,
                "rows": dict(self._rows), "errors": self._error_list(),
            }
        while True:  # what is left is dropped (already counted)
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        return dict(self._report)

    # --- the worker thread ---------------------------------------------------------------

    def _run(self) -> None:
        rr = self._rr
        rec = None
        blueprint = None
        ready = False
        try:
            rec = rr.RecordingStream(APPLICATION_ID)
            rec.send_recording_name(self.name)
            _log_static(rec, rr, self._reference)  # buffered until the sink is attached
            blueprint = default_blueprint(importlib.import_module("rerun.blueprint"))
            if self.sink.kind is SinkKind.SPAWN:
                _spawn_viewer(rr, rec, self.sink)
            ready, self.target = _start_sink(rec, rr, self.sink, blueprint, probe=True)
            if not ready:
                self._note_text(f"no Rerun viewer at {self.target}; samples are dropped "
                                "until one answers")
        except Exception as exc:  # the flight goes on without a view
            self._note(exc)
        next_probe = time.monotonic() + _PROBE_INTERVAL_S
        previous: np.ndarray | None = None
        while not self._abandoned:
            items = self._take()
            if items is None:
                break
            if (not ready and rec is not None and self.sink.probe_address() is not None
                    and time.monotonic() >= next_probe):
                next_probe = time.monotonic() + _PROBE_INTERVAL_S
                try:
                    ready, self.target = _start_sink(rec, rr, self.sink, blueprint,
                                                     probe=True)
                except Exception as exc:
                    self._note(exc)
            if ready:
                previous = self._send(rec, rr, items, previous)
        self._finish(rec)

    def _take(self) -> list | None:
        """Up to ``batch_max`` queued items gathered for ``batch_period_s``; None when
        stopping and the queue is empty or the drain time is over."""
        items: list = []
        deadline = None
        while len(items) < self._batch_max:
            stopping = self._stop.is_set()
            if stopping and time.monotonic() > self._drain_deadline:
                return items or None
            try:
                if stopping:
                    items.append(self._queue.get_nowait())
                    continue
                if deadline is None:
                    items.append(self._queue.get(timeout=0.1))
                    deadline = time.monotonic() + self._batch_period_s
                else:
                    wait = deadline - time.monotonic()
                    if wait <= 0:
                        break
                    items.append(self._queue.get(timeout=wait))
            except queue.Empty:
                if stopping or deadline is not None:
                    break
        return items if items or not self._stop.is_set() else None

    def _send(self, rec, rr, items: list, previous):
        samples = [item for item in items if len(item) == _SAMPLE_WIDTH]
        events = [item for item in items if len(item) == 2]
        sent = 0
        rows: dict[str, int] = {}
        if samples:
            try:
                data = _as_array(samples)
                rows, previous = _send_samples(
                    rec, rr, data[:, 0], data[:, 1:4], data[:, 4:8], data[:, 8:11],
                    data[:, 11:14], data[:, 14], previous)
                sent = len(data)
            except Exception as exc:
                self._note(exc)
        events_sent = 0
        if events:
            try:
                t_events = np.array([float(t) for t, _ in events])
                rec.send_columns(EVENTS, indexes=[rr.TimeColumn(TIMELINE, duration=t_events)],
                                 columns=rr.TextLog.columns(text=[text for _, text in events]))
                events_sent = len(events)
                rows[EVENTS] = events_sent
            except Exception as exc:
                self._note(exc)
        with self._lock:
            if not self._abandoned:
                self._sent += sent
                self._events_sent += events_sent
                for entity, count in rows.items():
                    self._rows[entity] = self._rows.get(entity, 0) + count
        return previous

    def _finish(self, rec) -> None:
        if rec is None:
            return
        try:
            remaining = max(0.05, self._drain_deadline + 0.3 - time.monotonic())
            rec.flush(timeout_sec=min(remaining, 1.0))
        except Exception as exc:
            self._note(exc)
        try:
            rec.disconnect()
        except Exception as exc:
            self._note(exc)
        if self._abandoned:
            _OPEN_VIEWS.discard(self)

    # --- errors ------------------------------------------------------------------------

    def _note(self, exc: BaseException) -> None:
        self._note_text(_describe(exc))

    def _note_text(self, text: str) -> None:
        if text in self._errors:
            return
        if len(self._errors) < _MAX_ERRORS:
            self._errors.append(text)
        else:
            self._more_errors += 1

    def _error_list(self) -> list[str]:
        more = [f"... and {self._more_errors} more"] if self._more_errors else []
        return list(self._errors) + more


def _as_array(samples: list) -> np.ndarray:
    """Samples as an (n, 15) float array; rows that are not numbers become NaN rows."""
    try:
        return np.array(samples, dtype=float)
    except (TypeError, ValueError):
        out = np.full((len(samples), _SAMPLE_WIDTH), np.nan)
        for i, row in enumerate(samples):
            try:
                out[i] = np.array(row, dtype=float)
            except (TypeError, ValueError):
                pass
        return out


def log_recorded_flight(spec: str, *, name: str, t_s, position_ned_m, setpoint_ned_m,
                        error_ned_m, yaw_error_rad, quaternion_wxyz=None, attitude_t_s=None,
                        reference_path_ned_m=None, keep_serving_s: float | None = None,
                        on_ready: Callable[[str], None] | None = None) -> dict:
    """Send a recorded flight to Rerun with ``send_columns`` (the layout of the live view).

    Args:
        spec: the sink (see :func:`parse_rerun_spec`).
        name: the recording's name (e.g. the file's stem).
        t_s: sample times (n,) [s] since the flight's start.
        position_ned_m, setpoint_ned_m, error_ned_m: (n, 3) [m] NED.
        yaw_error_rad: (n,) [rad].
        quaternion_wxyz: attitude (m, 4) w, x, y, z body FRD -> NED, at ``attitude_t_s`` (m,)
            [s] or, without it, at ``t_s`` (m = n). Held onto ``t_s``: each sample takes the
            last attitude at or before it (the first attitude before that).
        reference_path_ned_m: (N, 3) [m] drawn as the reference path if given.
        keep_serving_s: ``serve`` only: how long [s] to keep serving once sent (None: until
            Ctrl-C); a viewer that connects meanwhile gets the whole flight.
        on_ready: called with the target (URL or file) once the sink is up.

    Returns:
        ``{"sink", "target", "sent", "rows", "errors"}`` (rows per entity).

    Raises:
        RerunSpecError, RerunUnavailableError; RcacError for mismatched arrays or a viewer
        that does not answer.
    """
    sink = parse_rerun_spec(spec)
    t = _column(t_s, "t_s", None)
    n = len(t)
    position = _column(position_ned_m, "position_ned_m", (n, 3))
    setpoint = _column(setpoint_ned_m, "setpoint_ned_m", (n, 3))
    error = _column(error_ned_m, "error_ned_m", (n, 3))
    yaw = _column(yaw_error_rad, "yaw_error_rad", (n,))
    quaternion = None
    if quaternion_wxyz is not None:
        times = t if attitude_t_s is None else _column(attitude_t_s, "attitude_t_s", None)
        q = _column(quaternion_wxyz, "quaternion_wxyz", (len(times), 4))
        quaternion = np.full((n, 4), np.nan)
        if len(times):
            order = np.argsort(times, kind="stable")
            index = np.searchsorted(times[order], t, side="right") - 1
            quaternion = q[order][np.clip(index, 0, None)]
    rr = import_rerun()
    rrb = importlib.import_module("rerun.blueprint")
    rec = rr.RecordingStream(APPLICATION_ID)
    errors: list[str] = []
    try:
        rec.send_recording_name(str(name))
        _log_static(rec, rr, reference_path_ned_m)
        if sink.kind is SinkKind.SPAWN:
            _spawn_viewer(rr, rec, sink)
        ready, target = _start_sink(rec, rr, sink, default_blueprint(rrb), probe=True)
        if not ready:
            raise RcacError(f"--rerun {spec}: no Rerun viewer answers at {target} "
                            "(start one with `rerun`, or use spawn or save:FILE.rrd)")
        rows, _ = _send_samples(rec, rr, t, position, quaternion, setpoint, error, yaw, None)
        if on_ready is not None:
            on_ready(target)
        if sink.kind is SinkKind.SERVE:
            _keep_serving(keep_serving_s)
        try:
            rec.flush(timeout_sec=5.0)
        except RuntimeError as exc:
            errors.append(_describe(exc))
    finally:
        rec.disconnect()
    return {"sink": sink.kind.value, "target": target, "sent": n, "rows": rows,
            "errors": errors}


def _keep_serving(seconds: float | None) -> None:
    try:
        if seconds is None:
            while True:
                time.sleep(1.0)
        time.sleep(max(0.0, float(seconds)))
    except KeyboardInterrupt:
        pass


def _column(values, name: str, shape: tuple | None) -> np.ndarray:
    """``values`` as a float array of ``shape`` ((n,) when None), or an error naming it."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise RcacError(f"{name}: not an array of numbers") from None
    expected = shape if shape is not None else (array.shape[0] if array.ndim == 1 else -1,)
    if array.shape != expected:
        want = "(n,)" if shape is None else str(shape)
        raise RcacError(f"{name}: expected shape {want}, found {array.shape}")
    return array

"""The live view of a flight in Rerun, and the same view of a recorded flight.

A flight is streamed to a Rerun viewer through one of four sinks, chosen by a ``--rerun``
spec (:mod:`.rerun_sinks`), with the entity layout and blueprint of :mod:`.rerun_entities`.

:class:`LiveView` never blocks and never raises into the flight: ``sample()`` puts a tuple
on a bounded queue (when it is full the sample is dropped and counted), and one worker
thread per view owns its own ``rr.RecordingStream`` (never the global one) and sends the
queue in batches with ``send_columns`` every ``batch_period_s``. Until a viewer sink's probe
succeeds (every second) samples are dropped and counted. ``close()`` returns within
``timeout_s`` whatever the sink does; a worker still inside a rerun call then finishes in
the background, and an exit handler waits for it (at most a few seconds) so the process
exits cleanly.

:func:`log_recorded_flight` sends a whole recorded flight at once (``replay --rerun``).

Not done: the viewer's data is not acknowledged, so ``sent`` counts samples handed to the
Rerun SDK; a viewer that goes away mid-flight loses what was sent after it went (the error
is listed).
"""

from __future__ import annotations

import atexit
import importlib
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.records.rerun_entities import (
    EVENTS,
    GAINS,
    TIMELINE,
    default_blueprint,
    log_static,
    send_samples,
)
from rcac_companion.records.rerun_sinks import (
    RerunSink,
    SinkKind,
    import_rerun,
    parse_rerun_spec,
    spawn_viewer,
    start_sink,
)

APPLICATION_ID = "rcac_companion"
_SAMPLE_WIDTH = 15  # t, position 3, quaternion 4, setpoint 3, error 3, yaw error
_GAINS_TAG = "gains"  # a queued gains item: (tag, t, 9 gains)
_PROBE_INTERVAL_S = 1.0
_MAX_ERRORS = 10


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:240]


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
                 batch_period_s: float = 0.05, batch_max: int = 1024,
                 gains: bool = False) -> None:
        """Use :meth:`open`. ``queue_size`` [samples] bounds what waits for the worker;
        ``batch_period_s`` [s] is how long the worker gathers samples before sending;
        ``gains``: the layout has the outer gains' view (a learning flight)."""
        self._rr = import_rerun()
        self._gains_view = bool(gains)
        self._gains = 0
        self._gains_sent = 0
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

    def gains(self, t_s: float, values) -> None:
        """Queue the 9 outer gains (SI; x, y, z rows of k_p1, k_p2, k_i) at flight time
        ``t_s`` [s] (:data:`GAINS`); never blocks or raises."""
        self._gains += 1
        if self._closed:
            return
        try:
            item = (_GAINS_TAG, float(t_s), *(float(v) for v in values))
        except (TypeError, ValueError) as exc:
            self._note(exc)
            return
        if len(item) != 2 + len(GAINS):
            self._note(ValueError(f"gains: {len(item) - 2} values, not {len(GAINS)}"))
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
        "gains_sent", "gains_dropped", "rows", "errors"}``: samples handed to Rerun, samples
        not (queue full, no viewer, not sent in time), the same for events and gains, rows
        per entity, and what went wrong.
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
                "gains_sent": self._gains_sent, "gains_dropped": self._gains - self._gains_sent,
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
            log_static(rec, rr, self._reference)  # buffered until the sink is attached
            blueprint = default_blueprint(importlib.import_module("rerun.blueprint"),
                                          gains=self._gains_view)
            if self.sink.kind is SinkKind.SPAWN:
                spawn_viewer(rr, rec, self.sink)
            ready, self.target = start_sink(rec, rr, self.sink, blueprint, probe=True)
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
                    ready, self.target = start_sink(rec, rr, self.sink, blueprint,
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
        gains = [item[1:] for item in items if item and item[0] is _GAINS_TAG]
        sent = 0
        rows: dict[str, int] = {}
        gains_sent = 0
        gains_rows: dict[str, int] = {}
        if gains:
            try:
                data = np.array(gains, dtype=float)
                index = [rr.TimeColumn(TIMELINE, duration=data[:, 0])]
                for k, entity in enumerate(GAINS):
                    rec.send_columns(entity, indexes=index,
                                     columns=rr.Scalars.columns(scalars=data[:, 1 + k]))
                    gains_rows[entity] = len(data)
                gains_sent = len(data)
            except Exception as exc:
                self._note(exc)
        if samples:
            try:
                data = _as_array(samples)
                rows, previous = send_samples(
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
        rows.update(gains_rows)
        with self._lock:
            if not self._abandoned:
                self._sent += sent
                self._events_sent += events_sent
                self._gains_sent += gains_sent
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
        log_static(rec, rr, reference_path_ned_m)
        if sink.kind is SinkKind.SPAWN:
            spawn_viewer(rr, rec, sink)
        ready, target = start_sink(rec, rr, sink, default_blueprint(rrb), probe=True)
        if not ready:
            raise RcacError(f"--rerun {spec}: no Rerun viewer answers at {target} "
                            "(start one with `rerun`, or use spawn or save:FILE.rrd)")
        rows, _ = send_samples(rec, rr, t, position, quaternion, setpoint, error, yaw, None)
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

"""The Rerun view: sink specs, saved recordings (verified by rerun's own CLI and read back),
a view that never stalls the flight (no viewer, slow viewer), and the extra being optional."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.errors import RcacError
from rcac_companion.records import live, rerun_sinks
from rcac_companion.records.live import LiveView, log_recorded_flight
from rcac_companion.records.rerun_entities import (
    ERRORS,
    EVENTS,
    FLOWN_PATH,
    GAINS,
    SETPOINT,
    VEHICLE,
    quaternion_wxyz_to_rerun_xyzw,
)
from rcac_companion.records.rerun_sinks import RerunSpecError, SinkKind, parse_rerun_spec

REPO = Path(__file__).resolve().parents[1]
SAMPLE_ENTITIES = [FLOWN_PATH, VEHICLE, SETPOINT, *ERRORS.values()]
NEEDS_RERUN = "rerun-sdk (the rerun extra) is not installed"


def _rerun():
    return pytest.importorskip("rerun", reason=NEEDS_RERUN)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli_env(tmp_path: Path) -> dict:
    """The rerun CLI with analytics off (it skips them when CI is set) and its config and
    data folders inside the test's folder."""
    return {**os.environ, "CI": "1", "XDG_CONFIG_HOME": str(tmp_path / "config"),
            "XDG_DATA_HOME": str(tmp_path / "data")}


def _rerun_binary() -> Path:
    import rerun_cli

    return Path(rerun_cli.__file__).with_name("rerun")


def _rows(path: Path) -> dict[str, int]:
    """Non-static rows per entity path (without the leading /) of the first recording."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static and not chunk.entity_path.startswith("/__"):
            entity = chunk.entity_path.lstrip("/")
            rows[entity] = rows.get(entity, 0) + chunk.num_rows
    return rows


def _column(path: Path, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(flight_time [s], values) of one component of one entity, sorted by time."""
    from rerun.chunk import RrdReader

    times, values = [], []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == f"/{entity}" and not chunk.is_static:
            batch = chunk.to_record_batch()
            times += [v.value / 1e9 for v in batch.column("flight_time")]
            values += batch.column(component).to_pylist()
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


def _flight(n: int, rate_hz: float = 250.0):
    """A helix flown with a small lag: t, position, quaternion (yaw turning), setpoint."""
    t = np.arange(n) / rate_hz
    setpoint = np.column_stack((np.cos(0.5 * t), np.sin(0.5 * t), -0.2 * t))
    position = setpoint + 0.05 * np.column_stack((np.sin(t), np.cos(t), 0 * t))
    yaw = 0.5 * t
    quaternion = np.column_stack((np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)))
    return t, position, quaternion, setpoint


def _verify(path: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(path)],
                          capture_output=True, text=True, timeout=60, env=_cli_env(tmp_path))


# --- specs -----------------------------------------------------------------------------


def test_spec_accepts_the_four_forms(tmp_path):
    assert parse_rerun_spec("spawn").kind is SinkKind.SPAWN
    assert parse_rerun_spec("serve") == rerun_sinks.RerunSink(SinkKind.SERVE, port=9876)
    assert parse_rerun_spec("serve:9000").port == 9000
    url = "rerun+http://127.0.0.1:9876/proxy"
    assert parse_rerun_spec(f"connect:{url}") == rerun_sinks.RerunSink(SinkKind.CONNECT, url=url)
    assert parse_rerun_spec("connect:rerun+https://ground.example:443/proxy").url.endswith(
        "/proxy")
    assert parse_rerun_spec("connect").url == url
    sink = parse_rerun_spec(f"save:{tmp_path / 'flight.rrd'}")
    assert sink.kind is SinkKind.SAVE and sink.path == tmp_path / "flight.rrd"


@pytest.mark.parametrize("spec, message", [
    ("", "expected spawn, serve, serve:PORT, connect:URL or save:FILE.rrd"),
    ("viewer", "expected spawn, serve, serve:PORT, connect:URL or save:FILE.rrd"),
    ("spawn:9876", "spawn takes no argument"),
    ("serve:0", "not an integer in 1..65535"),
    ("serve:70000", "not an integer in 1..65535"),
    ("serve:http", "not an integer in 1..65535"),
    ("connect:http://127.0.0.1:9876/proxy", "must start with rerun\\+http://"),
    ("connect:rerun+http://127.0.0.1:9876/", "path must be /proxy"),
    ("connect:rerun+http://127.0.0.1:99999/proxy", "needs a host and a port"),
    ("connect:rerun+http:///proxy", "needs a host"),
    ("save:", "save needs a file"),
    ("save:flight.mcap", "must end in .rrd"),
    ("save:/no/such/folder/flight.rrd", "folder /no/such/folder does not exist"),
])
def test_spec_refuses_bad_forms_naming_the_choice(spec, message):
    with pytest.raises(RerunSpecError, match=message) as info:
        parse_rerun_spec(spec)
    assert isinstance(info.value, RcacError) and "\n" not in str(info.value)


def test_quaternion_goes_to_rerun_scalar_last():
    q_wxyz = np.array([[0.9, 0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(quaternion_wxyz_to_rerun_xyzw(q_wxyz),
                                  [[0.1, 0.2, 0.3, 0.9], [0.0, 0.0, 0.0, 1.0]])


# --- a saved recording -----------------------------------------------------------------


def test_live_view_saves_a_recording_that_rerun_verifies(tmp_path):
    _rerun()
    path = tmp_path / "flight.rrd"
    n = 1500
    t, position, quaternion, setpoint = _flight(n)
    error = position - setpoint
    view = LiveView.open(f"save:{path}", name="helix", reference_path_ned_m=setpoint)
    for i in range(n):
        view.sample(t[i], position[i], quaternion[i], setpoint[i], error[i], 0.01 * i)
        if i in (0, 700):
            view.event(t[i], f"mode {i}")
    report = view.close(timeout_s=10.0)  # content, not timing: a loaded machine is slow
    assert report["sent"] == n and report["dropped"] == 0 and report["errors"] == []
    assert report["events_sent"] == 2

    verified = _verify(path, tmp_path)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert "1 file verified without error" in verified.stdout + verified.stderr

    expected = {entity: n for entity in SAMPLE_ENTITIES} | {EVENTS: 2}
    assert _rows(path) == expected == report["rows"]
    times, values = _column(path, ERRORS["y"], "Scalars:scalars")
    np.testing.assert_allclose(times, t, atol=1e-9)
    np.testing.assert_array_equal(np.array(values)[:, 0], error[:, 1])
    _, quats = _column(path, VEHICLE, "Transform3D:quaternion")
    np.testing.assert_allclose(np.array(quats)[:, 0], quaternion_wxyz_to_rerun_xyzw(quaternion),
                               rtol=1e-6)
    _, strips = _column(path, FLOWN_PATH, "LineStrips3D:strips")
    segments = np.array(strips)[:, 0]  # one 2-point strip per row: previous -> current
    np.testing.assert_allclose(segments[1:, 0], position[:-1], rtol=1e-6)
    np.testing.assert_allclose(segments[:, 1], position, rtol=1e-6)

    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    assert [r.application_id for r in reader.recordings()] == ["rcac_companion"]
    assert len(reader.blueprints()) == 1  # the default layout travels with the file
    static = {c.entity_path for c in reader.stream() if c.is_static}
    assert {"/world", "/world/reference_path", "/world/vehicle"} <= static


def test_a_learning_flights_view_carries_the_outer_gains_over_time(tmp_path):
    """``gains()``: the 9 outer gains, each its own scalar series under /gains, at the flight
    times given, counted; the layout has the gains' view; a bad row is counted, not raised."""
    _rerun()
    path = tmp_path / "learning.rrd"
    t, position, quaternion, setpoint = _flight(200, rate_hz=50.0)
    g = 1.0 + 0.01 * np.outer(np.arange(200), np.arange(1, 10))
    view = LiveView.open(f"save:{path}", name="learning", gains=True)
    for i in range(200):
        view.sample(t[i], position[i], quaternion[i], setpoint[i], position[i] - setpoint[i],
                    0.0)
        view.gains(t[i], g[i])
    view.gains(4.0, [1.0, 2.0])  # not 9 values
    report = view.close(timeout_s=10.0)
    assert report["gains_sent"] == 200 and report["gains_dropped"] == 1
    assert all(report["rows"][e] == 200 for e in [*GAINS, *SAMPLE_ENTITIES])
    assert report["errors"] == ["ValueError: gains: 2 values, not 9"]
    rows = _rows(path)
    assert all(rows[entity] == 200 for entity in GAINS) and len(GAINS) == 9
    assert GAINS[0] == "gains/x/k_p1" and GAINS[8] == "gains/z/k_i"
    times, values = _column(path, GAINS[5], "Scalars:scalars")
    np.testing.assert_allclose(times, t, atol=1e-9)
    np.testing.assert_array_equal(np.array(values)[:, 0], g[:, 5])
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views = [row for c in reader.stream(store=reader.blueprints()[0])
             for row in c.to_record_batch().to_pylist()
             if row.get("ViewBlueprint:display_name")]
    assert {"name": ["outer gains (SI)"], "origin": ["/gains"]} in [
        {"name": v["ViewBlueprint:display_name"], "origin": v.get("ViewBlueprint:space_origin")}
        for v in views]


def test_two_views_at_once_keep_their_own_streams(tmp_path):
    _rerun()
    t, position, quaternion, setpoint = _flight(300)
    views = [LiveView.open(f"save:{tmp_path / f'{k}.rrd'}", name=str(k)) for k in (1, 2)]
    for i in range(300):
        views[0].sample(t[i], position[i], quaternion[i], setpoint[i], position[i], 0.0)
        if i < 100:
            views[1].sample(t[i], position[i], quaternion[i], setpoint[i], position[i], 0.0)
    assert [v.close(timeout_s=10.0)["sent"] for v in views] == [300, 100]
    assert _rows(tmp_path / "1.rrd")[ERRORS["x"]] == 300
    assert _rows(tmp_path / "2.rrd")[ERRORS["x"]] == 100


def test_recorded_flight_goes_out_in_columns_with_finite_rows_only(tmp_path):
    _rerun()
    path = tmp_path / "replay.rrd"
    n = 4000
    t, position, _, setpoint = _flight(n, rate_hz=50.0)
    setpoint[100:150] = np.nan  # e.g. not in offboard: no position setpoint
    error = position - setpoint
    position[10] = np.nan
    yaw_error = np.sin(t)
    attitude_t = np.arange(0.01, t[-1], 0.004)  # 250 Hz, starting after the first sample
    yaw = 0.3 * attitude_t
    quaternion = np.column_stack((np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)))
    report = log_recorded_flight(
        f"save:{path}", name="replay", t_s=t, position_ned_m=position,
        setpoint_ned_m=setpoint, error_ned_m=error, yaw_error_rad=yaw_error,
        quaternion_wxyz=quaternion, attitude_t_s=attitude_t)
    assert report["sent"] == n and report["errors"] == []
    verified = _verify(path, tmp_path)
    assert verified.returncode == 0, verified.stdout + verified.stderr

    expected = {FLOWN_PATH: n - 1, VEHICLE: n - 1, SETPOINT: n - 50, ERRORS["x"]: n - 50,
                ERRORS["y"]: n - 50, ERRORS["z"]: n - 50, ERRORS["yaw"]: n}
    assert _rows(path) == expected == report["rows"]
    times, quats = _column(path, VEHICLE, "Transform3D:quaternion")
    held = np.searchsorted(attitude_t, times, side="right") - 1  # the last one at or before
    np.testing.assert_allclose(np.array(quats)[:, 0],
                               quaternion_wxyz_to_rerun_xyzw(quaternion[np.clip(held, 0, None)]),
                               rtol=1e-6)


def test_recorded_flight_refuses_mismatched_arrays(tmp_path):
    t, position, _, setpoint = _flight(10)
    with pytest.raises(RcacError, match=r"setpoint_ned_m: expected shape \(10, 3\), found"):
        log_recorded_flight(f"save:{tmp_path / 'x.rrd'}", name="x", t_s=t,
                            position_ned_m=position, setpoint_ned_m=setpoint[:5],
                            error_ned_m=position, yaw_error_rad=t)


# --- never stalling the flight ------------------------------------------------------------


def test_no_viewer_never_stalls_or_raises():
    _rerun()
    port = _free_port()  # nothing listens there
    n = 2000
    t, position, quaternion, setpoint = _flight(n)
    view = LiveView.open(f"connect:rerun+http://127.0.0.1:{port}/proxy", name="no viewer")
    start = time.perf_counter()
    for i in range(n):
        view.sample(t[i], position[i], quaternion[i], setpoint[i], position[i], 0.0)
    pushing_s = time.perf_counter() - start
    start = time.perf_counter()
    report = view.close()
    closing_s = time.perf_counter() - start
    assert pushing_s < 0.5 and closing_s < 2.0
    assert report["sent"] + report["dropped"] == n and report["dropped"] > 0
    assert any("no Rerun viewer" in e for e in report["errors"])


def test_slow_sink_drops_and_counts_instead_of_blocking(tmp_path, monkeypatch):
    _rerun()
    real = live.send_samples

    def slow(*args, **kwargs):
        time.sleep(0.05)
        return real(*args, **kwargs)

    monkeypatch.setattr(live, "send_samples", slow)
    n = 2000
    t, position, quaternion, setpoint = _flight(n)
    view = LiveView.open(f"save:{tmp_path / 'slow.rrd'}", name="slow", queue_size=64,
                         batch_max=16)
    worst_s = 0.0
    start = time.perf_counter()
    for i in range(n):
        before = time.perf_counter()
        view.sample(t[i], position[i], quaternion[i], setpoint[i], position[i], 0.0)
        worst_s = max(worst_s, time.perf_counter() - before)
    pushing_s = time.perf_counter() - start
    start = time.perf_counter()
    report = view.close()
    assert time.perf_counter() - start < 2.0
    assert pushing_s < 0.5 and worst_s < 0.02
    assert report["dropped"] > n // 2 and report["sent"] > 0
    assert report["sent"] + report["dropped"] == n
    assert report["rows"][ERRORS["x"]] == report["sent"]


def test_bad_samples_are_counted_not_raised(tmp_path):
    _rerun()
    view = LiveView.open(f"save:{tmp_path / 'bad.rrd'}", name="bad")
    view.sample(0.0, [0.0, 0.0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0.0)  # short position
    view.sample(0.1, None, [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0.0)
    view.sample(0.2, [0, 0, -1], [1, 0, 0, 0], [0, 0, -1], [0, 0, 0], 0.0)
    report = view.close(timeout_s=10.0)
    assert (report["sent"], report["dropped"]) == (1, 2)
    assert any("15" in e for e in report["errors"]) and len(report["errors"]) == 2


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the receiver is terminated
def test_a_viewer_on_loopback_receives_every_sample(tmp_path):
    """A headless receiver (``rerun --save``) stands in for the viewer."""
    _rerun()
    port = _free_port()
    received = tmp_path / "received.rrd"
    receiver = subprocess.Popen(
        [str(_rerun_binary()), "--save", str(received), "--port", str(port),
         "--bind", "127.0.0.1"], env=_cli_env(tmp_path),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 10
        while not rerun_sinks.viewer_reachable(("127.0.0.1", port)):
            assert time.monotonic() < deadline and receiver.poll() is None
            time.sleep(0.05)
        n = 1000
        t, position, quaternion, setpoint = _flight(n)
        view = LiveView.open(f"connect:rerun+http://127.0.0.1:{port}/proxy", name="loopback")
        time.sleep(0.3)  # connected before the first sample
        for i in range(n):
            view.sample(t[i], position[i], quaternion[i], setpoint[i], position[i], 0.0)
        report = view.close()
        assert (report["sent"], report["dropped"], report["errors"]) == (n, 0, [])
        time.sleep(0.5)
    finally:
        receiver.terminate()
        receiver.wait(timeout=10)
    assert _rows(received) == {entity: n for entity in SAMPLE_ENTITIES}


def test_a_process_that_forgets_close_still_exits_quickly(tmp_path):
    _rerun()
    script = textwrap.dedent(f"""
        from rcac_companion.records.live import LiveView
        view = LiveView.open("connect:rerun+http://127.0.0.1:{_free_port()}/proxy", name="x")
        for i in range(100):
            view.sample(i * 0.01, [0, 0, -1], [1, 0, 0, 0], [0, 0, -1], [0, 0, 0], 0.0)
        print("done")
    """)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=30, cwd=REPO, env=_cli_env(tmp_path))
    assert done.returncode == 0 and done.stdout.strip() == "done", done.stderr
    assert time.perf_counter() - start < 4.5  # rerun's gRPC client alone waits 5 s at exit


# --- the extra is optional -------------------------------------------------------------


def test_without_rerun_the_module_imports_and_a_view_says_how_to_install(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        sys.modules["rerun"] = None  # as if rerun-sdk were not installed
        from rcac_companion.errors import RcacError
        from rcac_companion.records import live, rerun_sinks
        assert rerun_sinks.parse_rerun_spec("serve:9000").port == 9000
        for call in (
            lambda: live.LiveView.open("save:{tmp_path / 'x.rrd'}", name="x"),
            lambda: live.log_recorded_flight("save:{tmp_path / 'x.rrd'}", name="x", t_s=[0.0],
                position_ned_m=[[0, 0, 0]], setpoint_ned_m=[[0, 0, 0]],
                error_ned_m=[[0, 0, 0]], yaw_error_rad=[0.0]),
        ):
            try:
                call()
            except RcacError as exc:
                print(exc)
            else:
                print("no error")
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines == [rerun_sinks.INSTALL_HINT] * 2
    assert "pip install 'rcac-companion[rerun]'" in lines[0]

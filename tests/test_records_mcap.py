"""The MCAP flight recorder: exact read-back of every channel, Foxglove schemas, crash safety
(files cut at 90 / 50 / 10 %, a writer killed with SIGKILL), and damaged chunks."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from rcac_companion.cli import main
from rcac_companion.records.mcap_reader import KNOWN_TOPICS, read_mcap
from rcac_companion.records.mcap_scan import JsonDecoderFactory, scan_mcap
from rcac_companion.records.recorder import FlightRecorder, RecorderError

RATE_HZ = 250.0
GAINS = b"[gains]\nx = [1.0, 2.0, 0.1]\n"


def _samples(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    t = np.arange(n) / RATE_HZ + 0.001 * rng.random(n)  # jittered, as a real loop is
    q = rng.normal(size=(n, 4))
    return {"t": np.sort(t), "pos": rng.normal(size=(n, 3)), "vel": rng.normal(size=(n, 3)),
            "q": q / np.linalg.norm(q, axis=1, keepdims=True), "rates": rng.normal(size=(n, 3)),
            "sp": rng.normal(size=(n, 3)), "sp_vel": rng.normal(size=(n, 3)),
            "yaw": rng.uniform(-np.pi, np.pi, n), "err": rng.normal(size=(n, 3)) * 0.1,
            "yaw_err": rng.normal(size=n) * 0.01, "thrust": rng.uniform(5, 20, n),
            "torque": rng.normal(size=(n, 3)) * 0.1}


def _record(path: Path, s: dict, **kwargs) -> Path:
    with FlightRecorder(path, mission_name="helix", metadata={"vehicle": "x500", "seed": 3},
                        start_time_ns=1_700_000_000_000_000_000, **kwargs) as rec:
        rec.parameters(0.0, "backup", {"MPC_XY_P": 0.95, "MC_ROLL_P": 6.5})
        rec.parameters(0.0, "flown", {"MPC_XY_P": 0.5, "MC_ROLL_P": 6.5})
        rec.flight_mode(0.0, "takeoff", armed=True, in_air=False)
        rec.attachment("gains.toml", GAINS, "application/toml")
        n = s["t"].size
        for i in range(n):
            t = float(s["t"][i])
            if i == n // 10:
                rec.flight_mode(t, "offboard", armed=True, in_air=True)
                rec.event(t, "info", "offboard started (NaN-free text)")
            if i == n // 2:
                rec.parameters(t, "flown", {"MPC_XY_P": 0.7, "MC_ROLL_P": 6.5})
            rec.setpoint(t, s["sp"][i], s["sp_vel"][i] if i % 2 else None, s["yaw"][i])
            rec.state(t, s["pos"][i], s["vel"][i], s["q"][i], s["rates"][i] if i % 3 else None)
            rec.tracking_error(t, s["err"][i], s["yaw_err"][i])
            rec.actuation(t, s["thrust"][i], s["torque"][i])
        rec.event(float(s["t"][-1]), "warning", "landing")
        rec.parameters(float(s["t"][-1]), "restored", {"MPC_XY_P": 0.95})
        rec.scoring(1.0, float(s["t"][-1]))
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    s = _samples(5000, np.random.default_rng(7))
    path = _record(tmp_path_factory.mktemp("rec") / "flight.mcap", s, chunk_size=16_384)
    return path, s


def test_every_channel_reads_back_exactly(recorded):
    path, s = recorded
    log = read_mcap(path)
    np.testing.assert_array_equal(log.t, s["t"])
    np.testing.assert_array_equal(log.position, s["pos"])
    np.testing.assert_array_equal(log.velocity, s["vel"])
    np.testing.assert_array_equal(log.quaternion, s["q"])
    rates = s["rates"].copy()
    rates[np.arange(rates.shape[0]) % 3 == 0] = np.nan  # state() without rates
    np.testing.assert_array_equal(log.rates.value, rates)
    np.testing.assert_array_equal(log.position_setpoint, s["sp"])  # same time stamps: held
    np.testing.assert_array_equal(log.yaw_setpoint, s["yaw"])
    np.testing.assert_array_equal(log.tracking.t, s["t"])
    np.testing.assert_array_equal(log.tracking.value, np.column_stack((s["err"], s["yaw_err"])))
    np.testing.assert_array_equal(log.thrust.value[:, 0], s["thrust"])
    np.testing.assert_array_equal(log.torque.value, s["torque"])
    t_mode = float(s["t"][500])
    assert [(m.start_s, m.name) for m in log.modes] == [(0.0, "takeoff"), (t_mode, "offboard")]
    assert log.airborne_intervals == [(t_mode, math.inf)]
    assert log.parameters == {"MPC_XY_P": 0.5, "MC_ROLL_P": 6.5}
    assert log.parameter_changes == [(float(s["t"][2500]), "MPC_XY_P", 0.7)]
    assert [r for _, r, _ in log.parameter_sets] == ["backup", "flown", "flown", "restored"]
    assert [(lvl, text) for _, lvl, text in log.events] == [
        ("info", "offboard started (NaN-free text)"), ("warning", "landing")]
    assert log.scoring_window == (1.0, float(s["t"][-1]))
    assert log.attachments == [("gains.toml", "application/toml", len(GAINS))]
    assert log.metadata["mission_name"] == "helix" and log.metadata["seed"] == "3"
    assert log.metadata["result"] == "completed"
    assert log.recovery.complete and log.recovery.messages_lost == 0


def test_setpoint_velocity_round_trips_with_nan_for_position_only(recorded):
    from rcac_companion.records import mcap_format as fmt
    from rcac_companion.records.mcap_reader import sample_columns

    path, s = recorded
    cols = sample_columns(scan_mcap(path, KNOWN_TOPICS), "/samples/setpoint",
                          tuple(k for k, _ in fmt.SETPOINT_COLUMNS))
    vel = s["sp_vel"].copy()
    vel[np.arange(vel.shape[0]) % 2 == 0] = np.nan
    np.testing.assert_array_equal(np.column_stack((cols["vx_m_s"], cols["vy_m_s"],
                                                   cols["vz_m_s"])), vel)


def test_foxglove_schemas_and_a_standard_reader(recorded):
    """mcap's own indexed reader opens the file; channels carry Foxglove's schema names with
    jsonschema encoding and every message decodes as JSON of that schema's shape."""
    path, s = recorded
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert {t: sc.name for t, sc in schemas.items() if sc.name.startswith("foxglove.")} == {
            "/estimate/pose": "foxglove.PoseInFrame", "/setpoint/pose": "foxglove.PoseInFrame",
            "/tf": "foxglove.FrameTransform", "/log": "foxglove.Log"}
        assert all(sc.encoding == "jsonschema" for sc in schemas.values())
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        counts: dict[str, int] = {}
        frames = set()
        for _, channel, _, doc in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            required = json.loads(schemas[channel.topic].data)["required"]
            assert set(required) <= set(doc), channel.topic
            if channel.topic == "/tf":
                frames.add((doc["parent_frame_id"], doc["child_frame_id"]))
    assert frames == {("map", "ned"), ("ned", "base_link_frd")}
    duration = s["t"][-1] - s["t"][0]
    assert counts["/estimate/pose"] == pytest.approx(duration * 50, rel=0.05)  # view_hz 50
    assert counts["/tracking_error"] == counts["/estimate/pose"]
    assert sum(counts.values()) == summary.statistics.message_count


def test_partial_file_while_recording_then_renamed(tmp_path):
    final = tmp_path / "f.mcap"
    rec = FlightRecorder(final, mission_name="m", metadata={})
    rec.state(0.0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0))
    assert (tmp_path / "f.mcap.partial").exists() and not final.exists()
    assert rec.close() == final and rec.close() == final
    assert final.exists() and not (tmp_path / "f.mcap.partial").exists()
    with pytest.raises(RecorderError, match="exists"):
        FlightRecorder(final, mission_name="m", metadata={})


def test_an_exception_in_the_flight_still_closes_the_file(tmp_path):
    final = tmp_path / "f.mcap"
    with pytest.raises(KeyboardInterrupt):
        with FlightRecorder(final, mission_name="m", metadata={}) as rec:
            rec.state(0.0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0))
            raise KeyboardInterrupt
    assert read_mcap(final).metadata["result"] == "aborted (KeyboardInterrupt)"


def _chunks_before(path: Path, cut: int) -> tuple[int, int]:
    """(complete chunks, their messages) that end at or before byte ``cut``, found with mcap's
    own StreamReader on the whole file."""
    chunks = messages = 0
    with path.open("rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk) and f.tell() <= cut:
                chunks += 1
                messages += sum(isinstance(r, Message) for r in breakup_chunk(record))
    return chunks, messages


@pytest.mark.parametrize("fraction", [0.9, 0.5, 0.1])
def test_cut_files_recover_every_complete_chunk(recorded, tmp_path, capsys, fraction):
    path, s = recorded
    data = path.read_bytes()
    cut = int(len(data) * fraction)
    part = tmp_path / "cut.mcap"
    part.write_bytes(data[:cut])
    chunks, messages = _chunks_before(path, cut)
    assert chunks >= 2
    log = read_mcap(part)
    rec = log.recovery
    assert not rec.complete and rec.messages_lost is None
    assert (rec.chunks, rec.messages) == (chunks, messages)
    assert rec.bytes_read + rec.bytes_lost == cut and rec.bytes_lost > 0
    assert "lost" in rec.note
    n = log.t.size
    assert 0 < n < s["t"].size
    np.testing.assert_array_equal(log.t, s["t"][:n])  # a prefix, exact
    np.testing.assert_array_equal(log.position, s["pos"][:n])
    assert main(["replay", str(part), "--json", "--no-plots", "--out", str(tmp_path / "o")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["recovery"]["chunks"] == chunks and doc["recovery"]["complete"] is False
    assert doc["flight"]["metadata"]["result"].startswith("not closed")


def test_a_corrupt_chunk_is_skipped_and_counted(recorded, tmp_path):
    path, _ = recorded
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # zeros inside a chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = read_mcap(bad).recovery
    assert rec.corrupt_chunks >= 1 or not rec.complete
    assert rec.messages < read_mcap(path).recovery.messages


WRITER = textwrap.dedent("""
    import sys, math
    from pathlib import Path
    from rcac_companion.records.recorder import FlightRecorder
    rec = FlightRecorder(Path(sys.argv[1]), mission_name="killed", metadata={},
                         flush_interval_s=0.05)
    rec.flight_mode(0.0, "offboard", armed=True, in_air=True)
    i = 0
    while True:
        t = i / 250.0
        rec.setpoint(t, (math.cos(t), math.sin(t), -2.0), None, 0.0)
        rec.state(t, (math.cos(t), math.sin(t), -2.0), (0, 0, 0), (1, 0, 0, 0))
        rec.tracking_error(t, (0.01, 0.0, 0.0), 0.0)
        i += 1
        if i % 500 == 0:
            rec.flush()
            print(i, flush=True)
""")


def test_a_writer_killed_mid_flight_is_recovered(tmp_path, capsys):
    final = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(final)], stdout=subprocess.PIPE,
                            text=True, env=env)
    flushed = 0
    deadline = time.monotonic() + 60
    try:
        while flushed < 5000 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            flushed = int(line)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL and flushed >= 5000
    partial = tmp_path / "killed.mcap.partial"
    assert partial.exists() and not final.exists()
    log = read_mcap(partial)
    assert log.t.size >= flushed  # everything flushed before the kill is back
    np.testing.assert_array_equal(log.t, np.arange(log.t.size) / 250.0)
    assert not log.recovery.complete
    assert main(["replay", str(partial), "--json", "--no-plots", "--out",
                 str(tmp_path / "o")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["recovery"]["messages"] >= flushed and doc["rms"]["x"] == pytest.approx(0.01)


def test_an_mcap_of_another_writer_with_foxglove_poses_reads(tmp_path):
    """Only per-sample foxglove.PoseInFrame channels (no /samples/...), one message of the
    wrong shape: replay falls back to the poses and drops what it cannot read."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", b"{}")
        est = w.register_channel("/estimate/pose", "json", schema)
        sp = w.register_channel("/setpoint/pose", "json", schema)
        for i in range(200):
            ns = 5_000_000_000 + i * 20_000_000
            for channel, x in ((est, 1.0 + 0.1 * (i % 2)), (sp, 1.0)):
                doc = {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                       "frame_id": "ned",
                       "pose": {"position": {"x": x, "y": 0.0, "z": -2.0},
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
                w.add_message(channel, ns, json.dumps(doc).encode(), ns)
        w.add_message(est, 9_000_000_000, b'{"pose": "not a pose"}', 9_000_000_000)
        w.finish()
    log = read_mcap(path)
    assert log.t.size == 200 and log.t[0] == 0.0 and log.setpoint_source == "/setpoint/pose"
    from rcac_companion.records.metrics import flight_metrics

    m = flight_metrics(log)
    assert m["rms"]["x"] == pytest.approx(math.sqrt(0.5 * 0.01))
    assert m["rms"]["y"] == 0.0 and "airborne" in m["unavailable"]

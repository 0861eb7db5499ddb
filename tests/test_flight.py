"""`fly` and `params ...` with real MAVSDK talking MAVLink over UDP loopback to the simulated
vehicle (in a thread of the test process; the app in its own process, as a user runs it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.cli import main
from rcac_companion.gains import GainSet, save_gains
from rcac_companion.transfer.px4_mapping import Mapping, gains_to_px4, with_phase_margin
from sim.pacing import PacingPolicy
from sim.px4_commander import Mode
from sim.px4_parameters import GAIN_PARAMETERS, px4_defaults
from sim.vehicles import X500
from sim_helpers import api_url, running_vehicle, wait_until

SPEED = 10.0  # a tenth of the flight time; twice that is at the edge on a busy 2-core machine
# A busy 2-core machine can hold the app back 0.1 s of wall time, 1 s of the vehicle's at 10x:
# the simulated vehicle's offboard-loss timeout has a wall-time floor for that (0.3 s: 3 vehicle
# seconds here, sim.mavlink_vehicle.OFFBOARD_LOSS_MIN_WALL_S), and a vehicle that cannot keep
# 10x lowers its speed factor (sim.pacing), so waits on vehicle time allow for x1 (WAIT_S).
WAIT_S = 60.0


@pytest.fixture
def gains_file(tmp_path):
    return save_gains(GainSet(learning_run("helix").gains), tmp_path / "gains.toml")


def fly(args, tmp_path, timeout=180):
    """Run ``rcac-companion fly ... --json`` as its own process; (code, summary, stderr)."""
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    proc = subprocess.run([sys.executable, "-m", "rcac_companion.cli", "fly", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout, env=env)
    try:
        doc = json.loads(proc.stdout) if proc.stdout.strip() else None
    except json.JSONDecodeError:
        doc = None
    return proc.returncode, doc, proc.stderr


def unaffected_rms(recording, timing):
    """The horizontal RMS of a flight's recorded tracking error over its scoring window,
    without the mission seconds its timing names as affected; and the seconds counted."""
    from pathlib import Path

    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    log = read_flight_log(Path(recording))
    t, err = log.tracking.t, log.tracking.value
    start, end = log.scoring_window
    mission_t0 = timing["mission_t0_s"]
    keep = np.ones(t.size, dtype=bool)
    for a, b, _ in timing["affected"]:
        keep &= ~((t >= a + mission_t0) & (t <= b + mission_t0))
    stats = error_stats(t, err, (start, end), mask=keep)
    return stats["rms"]["horizontal"], stats["duration_s"]


def validate_prediction(gains, seeds=3, feedforward=False):
    """validate's horizontal RMS for learned_px4 (and baseline, degraded) on the x500."""
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.target import TargetScenario
    from rcac_companion.transfer.validate import compare

    scenario = TargetScenario(load_mission("helix"), X500, duration_s=60.0, settle_s=10.0,
                              feedforward=feedforward)
    cmp = compare(scenario, gains, seeds)
    return {k: cmp.summary(k)["rms"]["horizontal"] for k in ("baseline", "degraded",
                                                               "learned_px4")}


# ---------------------------------------------------------------- flights
@pytest.mark.slow
def test_learn_then_fly_helix_lands_verified_and_as_validate_predicts(gains_file, tmp_path):
    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        rrd = tmp_path / "fly.rrd"
        code, doc, err = fly(["helix", "--gains", str(gains_file), "--clamp", "--connect",
                              api_url(v), "--speed-factor", str(SPEED), "--rerun",
                              f"save:{rrd}"], tmp_path)
        assert code == 0, err
        # the live view got every scored sample, and wrote a file Rerun accepts
        assert doc["rerun"]["dropped"] == 0 and doc["rerun"]["sent"] >= 2900
        assert doc["rerun"]["rows"]["errors/x"] == doc["rerun"]["sent"] and rrd.stat().st_size
        assert doc["result"] == "completed" and doc["landed"] and doc["disarmed"]
        assert wait_until(lambda: not v.commander.s.armed and v.commander.s.landed, 5)
        # every uploaded parameter is on the vehicle, as the mapping made it (float32)
        mapped = with_phase_margin(gains_to_px4(GainSet(learning_run("helix").gains).values,
                                                X500, Mapping.MATCHED, clamp=True), X500).values
        assert mapped["MC_ROLL_P"] < 12.0  # the phase-margin step, as validate maps
        for name, value in mapped.items():
            assert doc["uploaded"][name] == pytest.approx(value, rel=1e-6)
            assert v.table[name] == pytest.approx(value, rel=1e-6)
        # the flight's own settings were put back
        assert v.table["NAV_DLL_ACT"] == 0 and v.table["MIS_TAKEOFF_ALT"] == 2.5
        backup = (tmp_path / "logs" / "flights").glob("*-backup.params")
        assert len(list(backup)) == 1 and doc["recording"].endswith(".mcap")
    from rcac_companion.gains import load_gains

    # the flight kept time, or said where it did not: on a busy machine the vehicle lowers
    # its speed factor rather than degrade the flight, and what degraded all the same is
    # named (timing.affected) and left out of the comparison, never more than a tenth
    timing = doc["timing"]
    assert timing["asked_speed_factor"] == SPEED and timing["scored_s"] == pytest.approx(50.0)
    assert ("WARNING the flight fell behind its clock" in err) == timing["behind"], err[-2000:]
    assert timing["affected_s"] <= 0.1 * timing["scored_s"], timing
    predicted = validate_prediction(load_gains(gains_file))["learned_px4"]
    flown, kept_s = unaffected_rms(doc["recording"], timing)
    assert kept_s >= 0.9 * timing["scored_s"]
    assert 1 / 1.5 <= flown / predicted <= 1.5, (flown, predicted, doc["rms"]["horizontal"],
                                                  timing["vehicle_steps"], timing["affected"])
    # the recording replays to the RMS the flight printed (same samples, same window)
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    rep = subprocess.run([sys.executable, "-m", "rcac_companion.cli", "replay",
                          doc["recording"], "--no-plots", "--json"], capture_output=True,
                         text=True, env=env, timeout=60)
    assert rep.returncode == 0, rep.stderr
    replayed = json.loads(rep.stdout)
    for axis in ("x", "y", "z", "yaw"):
        assert replayed["rms"][axis] == pytest.approx(doc["rms"][axis], rel=1e-12)


@pytest.mark.slow
def test_uploaded_gains_change_the_flight_as_validate_says(tmp_path):
    rms = {}
    for name in ("baseline", "degraded"):
        with running_vehicle(speed_factor=SPEED, boot_s=0.5, seed=1) as v:
            # 30 s of the helix, scored 10-30 s: the difference shows as well as over 60 s
            code, doc, err = fly(["helix", "--params", name, "--allow-out-of-range",
                                  "--connect", api_url(v), "--speed-factor", str(SPEED),
                                  "--duration", "30", "--no-record"], tmp_path)
            assert code == 0, err
            rms[name] = doc["rms"]["horizontal"]
            rms[name + "_overruns"] = v.stats["overruns"]
            if name == "baseline":  # PX4's defaults already: only the flight parameters are
                # written (2), then restored; the other 23 read back in the backup, not set
                assert len(doc["uploaded"]) == 25 and v.stats["param_sets"] <= 6, v.stats
            if name == "degraded":
                assert v.table["MPC_XY_P"] == pytest.approx(0.475)
    assert rms["degraded"] / rms["baseline"] >= 1.5, rms


def test_a_refused_parameter_restores_every_parameter(tmp_path):
    with running_vehicle(speed_factor=SPEED, boot_s=0.0,
                         refuse_parameters=("MC_PITCHRATE_P",)) as v:
        before = dict(v.table.values)
        code, doc, err = fly(["helix", "--params", "degraded", "--allow-out-of-range",
                              "--connect", api_url(v), "--speed-factor", str(SPEED)], tmp_path)
        assert code != 0
        line = err.strip().splitlines()[-1]
        assert line.startswith("rcac-companion: error: MC_PITCHRATE_P") and "restored" in line
        assert v.table.values == before  # read from the vehicle itself: all put back
        assert not v.commander.s.armed and v.params.sets_refused >= 1


@pytest.mark.slow
def test_link_cut_mid_flight_the_failsafe_holds_then_lands(tmp_path):
    from sim.mavlink_link import LinkFaults

    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        v.table.set("COM_DL_LOSS_T", 5)  # PX4's minimum (the simulator counts it in wall time)
        proc = subprocess.Popen([sys.executable, "-m", "rcac_companion.cli", "fly", "helix",
                                 "--params", "baseline", "--connect", api_url(v),
                                 "--speed-factor", str(SPEED), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        t_offboard = v.time_s
        assert wait_until(lambda: v.time_s > t_offboard + 20.0, WAIT_S)  # into the mission
        for link in v.links.values():  # cut, both ways, for good
            link.faults = LinkFaults(cut_at_s=v.time_s)
        try:
            out, err = proc.communicate(timeout=40 + WAIT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(err[-3000:]) from None
        doc = json.loads(out)
        assert proc.returncode != 0 and doc["result"] == "aborted" and doc["link_lost"]
        assert "link lost" in err.strip().splitlines()[-1]
        # said, with the restore command
        assert set(doc["left_changed"]) == {"NAV_DLL_ACT", "MIS_TAKEOFF_ALT"}
        assert wait_until(lambda: not v.commander.s.armed, 40.0 + WAIT_S)
        texts = [t for _, _, t in v.stats["statustexts"]]
        order = ["Failsafe activated", "Connection to ground station lost",
                 "Failsafe activated: entering Hold for 5 seconds",
                 "Landing at current position", "Landing detected", "Disarmed by landing"]
        assert [t for t in texts if t in order][-len(order):] == order
        assert v.commander.s.landed and v.commander.s.mode is Mode.HOLD


@pytest.mark.slow
def test_a_vehicle_held_back_lowers_its_speed_factor_and_the_flight_says_so(tmp_path):
    """The vehicle's loop held back 0.3 wall s mid-mission (3 s of its time at 10x): its clock
    stands still meanwhile (no seconds raced back afterwards), it halves its speed factor and
    says so, the app follows it and ends with a WARNING; summary, --json and recording agree."""
    from sim.mavlink_vehicle import OFFBOARD_LOSS_MIN_WALL_S, Stall
    from sim.pacing import parse_text

    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        proc = start_fly(["helix", "--params", "baseline", "--connect", api_url(v),
                          "--speed-factor", str(SPEED), "--duration", "35"], tmp_path)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        stall = Stall(at_s=v.time_s + 20.0, for_s=0.3)
        v.stall = stall
        out, err = proc.communicate(timeout=60 + 3 * WAIT_S)
        doc = json.loads(out)
        assert proc.returncode == 0 and doc["result"] == "completed", err[-3000:]
        assert doc["landed"] and doc["disarmed"] and v.stall is None
        pacing = v.pacing.summary()
        # the stall's window: behind, and a step down at its end (another may come from the
        # machine itself: each one halves)
        [step] = [s for s in pacing["steps"] if stall.at_s <= s[0] <= stall.at_s + 1.5 * SPEED]
        assert step[2] == step[1] / 2.0 and pacing["lost_wall_s"] >= 0.3
        assert pacing["worst_setpoint_gap_s"] < 2.0  # 3 s raced back would leave 3 s
        # the failsafes' wall-time floors follow the factor
        assert v.commander.offboard_loss_min_s == pytest.approx(
            OFFBOARD_LOSS_MIN_WALL_S * v.speed_factor)
        assert v.commander.heartbeat_time_scale == v.speed_factor < SPEED
        texts = [t for _, _, t in v.stats["statustexts"]]
        assert [parse_text(t)[1:] for t in texts if parse_text(t)] == [
            tuple(s[1:]) for s in pacing["steps"]]
    timing = doc["timing"]
    assert [s[1:] for s in timing["vehicle_steps"]] == [s[1:] for s in pacing["steps"]]
    assert timing["behind"] and timing["achieved_speed_factor"] < 0.9 * SPEED
    warning = [ln for ln in err.splitlines() if ln.startswith("WARNING the flight fell behind")]
    assert len(warning) == 1 and f"x{step[1]:g} -> x{step[2]:g} at" in warning[0]
    assert f"vehicle: SIM speed x{step[1]:g} -> x{step[2]:g}" in err
    from rcac_companion.records.mcap_reader import KNOWN_TOPICS, VIEW_SOURCES
    from rcac_companion.records.mcap_scan import scan_mcap

    scan = scan_mcap(doc["recording"], KNOWN_TOPICS, VIEW_SOURCES)
    assert json.loads(scan.metadata["timing"]["vehicle_steps"]) == timing["vehicle_steps"]
    kinds = [json.loads(p)["kind"] for _, p in scan.messages["/timing"]]
    assert "vehicle_step" in kinds and "pace" in kinds
    logs = [json.loads(p)["message"] for _, p in scan.messages["/log"]]
    assert warning[0] in logs


@pytest.mark.slow
def test_a_gap_in_the_stream_names_the_scored_seconds_it_affected(tmp_path):
    """Both links silent for 0.4 s of vehicle time mid-mission (0.04 wall s at 10x: no
    abort): the app sees no estimate, sends no setpoint, and says which scored second."""
    from sim.mavlink_link import LinkFaults

    with running_vehicle(speed_factor=SPEED, boot_s=0.5,
                         pacing=PacingPolicy(adapt=False)) as v:
        proc = start_fly(["helix", "--params", "baseline", "--connect", api_url(v),
                          "--speed-factor", str(SPEED), "--duration", "35"], tmp_path)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        cut = LinkFaults(cut_at_s=v.time_s + 25.0, cut_for_s=0.4)
        for link in v.links.values():
            link.faults = cut
        out, err = proc.communicate(timeout=60 + WAIT_S)
        doc = json.loads(out)
        assert proc.returncode == 0 and doc["result"] == "completed", err[-3000:]
    timing = doc["timing"]
    at = cut.cut_at_s - timing["vehicle_t0_s"]  # the cut in flight time
    # the silence, seen both ways (one gap, or two if a message slipped in between)
    tel = [g for g in timing["telemetry_gaps"]["list"] if at - 0.1 <= g[0] <= at + 0.5]
    sp = [g for g in timing["setpoint_gaps"]["list"] if at - 0.2 <= g[0] <= at + 0.5]
    assert tel and sp, timing
    assert 0.3 <= sum(g[1] for g in tel) <= 0.7 and 0.2 <= sum(g[1] for g in sp) <= 0.7
    m0 = timing["mission_t0_s"]  # the gaps are in flight time, the affected in mission time
    [span] = [a for a in timing["affected"] if a[0] <= at - m0 + 0.3 and a[1] >= at - m0 + 0.1]
    assert "telemetry gap" in span[2] and 10.0 <= span[0] <= 35.0
    assert int(span[0]) in timing["affected_seconds"] and timing["behind"]
    warning = [ln for ln in err.splitlines() if ln.startswith("WARNING the flight fell behind")]
    assert len(warning) == 1 and "scored mission seconds affected: " in warning[0]
    assert f"{timing['affected_s']:.1f} of {timing['scored_s']:g} s" in warning[0]
    from rcac_companion.records.mcap_reader import KNOWN_TOPICS, VIEW_SOURCES
    from rcac_companion.records.mcap_scan import scan_mcap

    scan = scan_mcap(doc["recording"], KNOWN_TOPICS, VIEW_SOURCES)
    gaps = [json.loads(p) for _, p in scan.messages["/timing"]]
    assert {g["t_s"] for g in gaps if g["kind"] == "telemetry_gap"} >= {g[0] for g in tel}


def start_fly(args, tmp_path):
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    return subprocess.Popen([sys.executable, "-m", "rcac_companion.cli", "fly", *args,
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_mid_flight_lands_and_exits_non_zero(sig, tmp_path):
    import signal

    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        proc = start_fly(["helix", "--params", "baseline", "--connect", api_url(v),
                          "--speed-factor", str(SPEED)], tmp_path)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        t = v.time_s
        assert wait_until(lambda: v.time_s > t + 10.0, WAIT_S)
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=60 + WAIT_S)
        doc = json.loads(out)
        assert proc.returncode != 0 and doc["result"] == "aborted"
        assert doc["reason"].startswith("interrupted" if sig == "SIGINT" else "terminated")
        # brought down by the app: Hold (out of offboard at once), land, disarmed
        assert doc["landed"] and doc["disarmed"] and not v.commander.s.armed
        modes = [c for _, c, _ in v.stats["commands"] if c == 176]
        assert modes, "the app left offboard with DO_SET_MODE"
        assert v.table["NAV_DLL_ACT"] == 0  # safety parameter restored after landing


@pytest.mark.slow
@pytest.mark.parametrize("offset, fence, reason", [
    ((3.0, 0.0, 0.0), "30,20", "tracking error"),
    ((0.0, 8.0, 0.0), "5,20", "geofence breach")])
def test_estimate_glitch_aborts_hold_then_land(offset, fence, reason, tmp_path):
    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        proc = start_fly(["helix", "--params", "baseline", "--connect", api_url(v),
                          "--speed-factor", str(SPEED), "--geofence", fence], tmp_path)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        v.model.inject_glitch(v.time_s + 15.0, 3.0, offset)
        out, err = proc.communicate(timeout=60 + WAIT_S)
        doc = json.loads(out)
        assert proc.returncode != 0 and doc["reason"].startswith(reason), doc["reason"]
        assert doc["landed"] and doc["disarmed"] and not v.commander.s.armed


@pytest.mark.slow
def test_packet_loss_and_latency_complete_or_abort_safely(tmp_path):
    from sim.mavlink_link import LinkFaults

    with running_vehicle(speed_factor=10.0, boot_s=0.5, seed=3,
                         faults=LinkFaults(packet_loss=0.2, latency_s=0.1)) as v:
        code, doc, err = fly(["helix", "--params", "baseline", "--connect", api_url(v),
                              "--speed-factor", "10", "--duration", "20", "--no-record"],
                             tmp_path, timeout=240)
        assert doc is not None, err
        if doc["result"] == "completed":
            assert code == 0 and doc["landed"] and doc["disarmed"]
        else:
            assert code != 0
        assert wait_until(lambda: v.commander.s.mode is not Mode.OFFBOARD
                          or not v.commander.s.armed, 10.0)
        (tmp_path / "lossy.json").write_text(json.dumps(
            {"result": doc["result"], "reason": doc["reason"], "rms": doc["rms"],
             "upload_retries": doc.get("upload_retries"),
             "dropped": {n: (lk.dropped_in, lk.dropped_out) for n, lk in v.links.items()}}))


# ---------------------------------------------------------------- bad input
def one_line_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("rcac-companion: error: ")
    assert not any("Traceback" in line for line in err)
    return err[-1]


def test_unreachable_url_is_one_line_within_the_timeout(capsys, logs_tmp):
    t0 = time.monotonic()
    code = main(["fly", "helix", "--params", "baseline", "--connect",
                 "udpin://127.0.0.1:14999", "--connect-timeout", "1"])
    assert code == 1 and time.monotonic() - t0 < 10.0
    assert "no autopilot answered on udpin://127.0.0.1:14999 within 1 s" in one_line_error(
        capsys)


def test_health_timeout_names_what_is_missing(capsys, logs_tmp):
    with running_vehicle(speed_factor=1.0, boot_s=1000.0) as v:
        assert main(["fly", "helix", "--params", "baseline", "--connect", api_url(v),
                     "--health-timeout", "1.5"]) == 1
        msg = one_line_error(capsys)
        assert "vehicle not ready after 1.5 s" in msg
        assert "global position (GPS)" in msg and "pre-arm checks (armable)" in msg
        assert "gyro" not in msg and v.stats["param_sets"] == 0


@pytest.mark.parametrize("url", ["udp//x", "udpin://127.0.0.1:99999", "http://h:1",
                                 "serial:///dev/ttyS0", "udpout://0.0.0.0:14540"])
def test_malformed_url_refused_before_anything(url, capsys, logs_tmp):
    assert main(["fly", "helix", "--params", "baseline", "--connect", url]) == 1
    assert "connection URL" in one_line_error(capsys)


def test_gains_outside_px4_ranges_without_clamp_send_nothing(gains_file, capsys, logs_tmp):
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        assert main(["fly", "helix", "--gains", str(gains_file), "--connect", api_url(v)]) == 1
        assert "outside PX4 ranges" in one_line_error(capsys)
        assert v.stats["param_sets"] == 0 and not v.commander.s.armed


def test_mission_leaving_the_geofence_is_refused_before_take_off(tmp_path, capsys, logs_tmp):
    wide = tmp_path / "wide.toml"
    wide.write_text('name = "wide"\n[trajectory]\nkind = "helix"\nradius_m = 40.0\n'
                    'omega_rad_s = 0.1\n')
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        assert main(["fly", str(wide), "--params", "baseline", "--connect", api_url(v)]) == 1
        msg = one_line_error(capsys)
        assert "leaves the geofence" in msg and "refused before take-off" in msg
        assert v.stats["param_sets"] == 0 and not v.commander.s.armed


@pytest.mark.parametrize("which", ["mission", "gains"])
def test_malformed_files_are_one_line_and_change_nothing(which, tmp_path, capsys, logs_tmp,
                                                         gains_file):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"name = \xff\xfe\n[trajectory\n")
    args = (["fly", str(bad), "--params", "baseline"] if which == "mission"
            else ["fly", "helix", "--gains", str(bad)])
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        assert main([*args, "--connect", api_url(v)]) == 1
        assert str(bad) in one_line_error(capsys)
        assert v.stats["param_sets"] == 0


# ---------------------------------------------------------------- params steps
def test_params_diff_upload_restore_round_trip(tmp_path, capsys, logs_tmp):
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        url = api_url(v)
        assert main(["params", "diff", "--params", "degraded", "--connect", url, "--json"]) == 0
        rows = json.loads(capsys.readouterr().out)["diff"]
        changing = {r["name"] for r in rows if r["changes"]}
        assert changing == {n for n in GAIN_PARAMETERS if px4_defaults()[n] != 0.0}
        backup = tmp_path / "b.params"
        assert main(["params", "upload", "--params", "degraded", "--allow-out-of-range",
                     "--connect", url, "--backup", str(backup), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["uploaded"]["MC_ROLL_P"] == pytest.approx(3.25)
        assert v.table["MC_ROLL_P"] == pytest.approx(3.25)
        assert main(["params", "restore", str(backup), "--connect", url, "--json"]) == 0
        assert v.table["MC_ROLL_P"] == pytest.approx(6.5)
        assert np.isclose(v.table["MPC_XY_P"], 0.95)
        every = tmp_path / "all.params"
        assert main(["params", "backup", "--all", "--connect", url, "--out", str(every)]) == 0
        from rcac_companion.transfer.px4_mapping import read_qgc_params_typed

        values, types = read_qgc_params_typed(every)
        assert len(values) == len(v.table) and types["SYS_AUTOSTART"] == "INT32"
        assert values["SYS_AUTOSTART"] == 4001 and values["MPC_XY_P"] == pytest.approx(0.95)


def test_fly_checks_the_vehicles_allocation_against_the_profile(capsys, logs_tmp):
    """The vehicle (an x500) reports its CA_* and MPC_THR_HOVER; a profile that mixes
    differently (the paper's asymmetric frame) or hovers elsewhere (SIH: 0.49 vs 0.6) is said
    before anything changes."""
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        assert main(["fly", "helix", "--params", "baseline", "--vehicle", "paper",
                     "--connect", api_url(v), "--dry-run", "--json"]) == 0
        err = capsys.readouterr().err
        assert "WARNING the vehicle's control allocation" in err
        assert main(["fly", "helix", "--params", "baseline", "--vehicle", "sih-quadx",
                     "--connect", api_url(v), "--dry-run", "--json"]) == 0
        err = capsys.readouterr().err
        assert "MPC_THR_HOVER is 0.6 on the vehicle" in err
        assert "control allocation" not in err  # both square X: the same mixer
        assert main(["fly", "helix", "--params", "baseline", "--vehicle", "x500",
                     "--connect", api_url(v), "--dry-run", "--json"]) == 0
        assert "WARNING" not in capsys.readouterr().err
        assert v.stats["param_sets"] == 0


def test_a_failure_between_upload_and_take_off_restores_everything(monkeypatch, capsys,
                                                                   logs_tmp):
    from rcac_companion.errors import RcacError
    from rcac_companion.flight import session

    def broken(*args, **kwargs):
        raise RcacError("the recording cannot be opened (test)")

    monkeypatch.setattr(session, "_open_recorder", broken)
    with running_vehicle(speed_factor=SPEED, boot_s=0.0) as v:
        before = dict(v.table.values)
        assert main(["fly", "helix", "--params", "degraded", "--allow-out-of-range",
                     "--connect", api_url(v)]) == 1
        err = capsys.readouterr().err
        assert "not flown: every uploaded parameter restored (verified)" in err
        assert err.strip().splitlines()[-1] == ("rcac-companion: error: the recording cannot "
                                                "be opened (test)")
        assert v.table.values == before and v.stats["param_sets"] > 0
        assert not v.commander.s.armed


def test_an_existing_recording_is_never_overwritten(tmp_path, capsys, logs_tmp):
    rec = tmp_path / "taken.mcap"
    rec.write_bytes(b"earlier flight")
    assert main(["fly", "helix", "--params", "baseline", "--record", str(rec)]) == 1
    assert "exists (a recording is never overwritten)" in capsys.readouterr().err
    assert rec.read_bytes() == b"earlier flight"

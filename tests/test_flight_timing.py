"""How well a flight kept time, on the application's side: the flight clock on the vehicle's
timestamps (rcac_companion/flight/offboard_flight.py: FlightClock), the timing report and its
WARNING line (rcac_companion/flight/flight_timing.py), and its place in the recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcac_companion.flight.flight_timing import (
    FlightTiming,
    merge_intervals,
    warning_line,
    whole_seconds,
)
from rcac_companion.flight.offboard_flight import DEAD_WALL_S, MAX_LEAD_S, FlightClock
from sim.pacing import step_text


class Wall:
    """A wall clock the test moves [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def stamps(clock: FlightClock, wall: Wall, t0: float, seconds: float, speed: float,
           every: float = 0.02, positions: bool = True) -> float:
    """Vehicle timestamps every ``every`` s of vehicle time from ``t0`` at ``speed``."""
    t = t0
    while t < t0 + seconds - 1e-9:
        t += every
        wall.t += every / speed
        clock.observe(int(round(t * 1e6)))
        if positions:
            clock.heard()
    return t


# ---------------------------------------------------------------- the flight clock
def test_the_clock_waits_for_a_vehicle_held_back_instead_of_running_away():
    wall = Wall()
    c = FlightClock(10.0, wall=wall)
    v = stamps(c, wall, 50.0, 2.0, 10.0)
    t = c.now()
    assert t == pytest.approx(c.anchor[0])
    # the vehicle is held back 0.3 wall s (3 s of vehicle time at 10x) and so is nothing else
    wall.t += 0.3
    assert c.now() == pytest.approx(t + MAX_LEAD_S)  # not t + 3 s
    # it comes back where it stopped: the clock follows, never back
    stamps(c, wall, v, 0.5, 10.0)
    assert c.now() == pytest.approx(c.anchor[0]) and c.now() >= t + MAX_LEAD_S


def test_the_clock_runs_at_the_rate_the_timestamps_show():
    wall = Wall()
    c = FlightClock(10.0, wall=wall)
    v = stamps(c, wall, 0.0, 10.0, 10.0)
    assert c.rate == pytest.approx(10.0, rel=0.02)
    stamps(c, wall, v, 5.0, 2.5)  # the vehicle lowered itself to x2.5
    assert c.rate == pytest.approx(2.5, rel=0.02)
    assert c.wall_seconds(1.0) == pytest.approx(0.4, rel=0.02)
    # between two timestamps it advances at that rate
    t = c.now()
    wall.t += 0.004
    assert c.now() == pytest.approx(t + 0.01, rel=0.01)


def test_the_clock_runs_on_when_the_timestamps_stop_or_everything_does():
    # positions keep coming, no timestamps: on after STALE_WALL_S at its rate
    wall = Wall()
    c = FlightClock(10.0, wall=wall)
    stamps(c, wall, 0.0, 2.0, 10.0)
    t = c.now()
    for _ in range(100):  # 1 wall s of positions only
        wall.t += 0.01
        c.heard()
    assert c.now() == pytest.approx(t + MAX_LEAD_S + 0.5 * 10.0, rel=0.01)
    # nothing at all (a vehicle gone while the flight waits for the landing): after
    # DEAD_WALL_S, so that every phase's timeout still runs out
    wall2 = Wall()
    d = FlightClock(10.0, wall=wall2)
    stamps(d, wall2, 0.0, 2.0, 10.0)
    t = d.now()
    wall2.t += DEAD_WALL_S - 0.1
    assert d.now() == pytest.approx(t + MAX_LEAD_S)
    wall2.t += 1.1
    assert d.now() == pytest.approx(t + MAX_LEAD_S + 1.0 * 10.0)
    # a backlog of positions read at once after this process was held back is not a flow
    wall3 = Wall()
    e = FlightClock(10.0, wall=wall3)
    stamps(e, wall3, 0.0, 2.0, 10.0)
    t = e.now()
    wall3.t += 0.8
    for _ in range(40):
        e.heard()
    assert e.now() == pytest.approx(t + MAX_LEAD_S)


def test_an_autopilot_without_timestamps_is_on_wall_time_times_the_speed_factor():
    wall = Wall()
    c = FlightClock(4.0, wall=wall)
    wall.t += 2.5
    assert c.now() == pytest.approx(10.0)


# ---------------------------------------------------------------- the report
def flight(timing: FlightTiming, gaps=(), speed=10.0, t_end=80.0, stall=None, steps=()):
    """A flight of setpoints every 20 ms of flight time from t = 5 s, vehicle timestamps at
    ``speed`` (slower in ``stall`` = (start, end, factor)), setpoint ``gaps`` (start, length),
    the vehicle's ``steps`` (t, old, new) as its STATUSTEXTs."""
    wall = 0.0
    t = 0.0
    while t < t_end:
        f = speed
        for a, b, g in [stall] if stall else []:
            if a <= t < b:
                f = g
        for st, _old, new in steps:
            if t >= st:
                f = min(f, new)
        t += 0.02
        wall += 0.02 / f
        timing.vehicle_time(t, wall)
    timing.stream_started(5.0)
    t = 5.0
    while t < t_end:
        if not any(a <= t < a + g for a, g in gaps):
            timing.setpoint(t)
        t += 0.02
    for st, old, new in steps:
        assert timing.vehicle_text(st, step_text(old, new, new, 2)) == ("step", old, new)
    assert timing.vehicle_text(t_end, "Landing detected") is None
    return np.arange(5.0, t_end, 0.02)


def test_setpoint_gaps_are_the_scored_seconds_they_affected():
    timing = FlightTiming(10.0, 0.02)
    tel = flight(timing, gaps=[(32.1, 0.4), (12.0, 0.3), (40.0, 0.06)])
    rep = timing.report(mission_t0_s=10.0, window=(20.0, 70.0), telemetry_t_s=tel,
                        counted_s=49.9)
    g = rep["setpoint_gaps"]
    assert g["count"] == 2 and g["limit_s"] == pytest.approx(0.1)  # 0.06 s is 3 periods
    assert g["worst_s"] == pytest.approx(0.42, abs=0.021) and g["worst_periods"] > 20
    # the one at 12 s is before the score; the one at 32.1 s of flight is mission 22.1
    [(a, b, why)] = rep["affected"]
    assert a == pytest.approx(22.1, abs=0.021) and b == pytest.approx(22.5, abs=0.021)
    assert why.startswith("setpoint gap")
    assert rep["affected_seconds"] == [22] and rep["affected_s"] == pytest.approx(0.4, abs=0.03)
    assert rep["behind"] and rep["achieved_speed_factor"] == pytest.approx(10.0)
    assert rep["telemetry_gaps"]["count"] == 0 and rep["scored_s"] == 50.0
    line = warning_line(rep)
    assert line.startswith("WARNING the flight fell behind its clock")
    assert "2 setpoint gaps over 5 periods (worst 0.42 s)" in line
    assert "scored mission seconds affected: 22 (0.4 of 50 s)" in line
    assert "49.9 of the 50 scored seconds counted" in line


def test_a_flight_that_kept_time_says_nothing():
    timing = FlightTiming(10.0, 0.02)
    tel = flight(timing)
    rep = timing.report(10.0, (20.0, 70.0), tel, counted_s=50.0)
    assert not rep["behind"] and rep["affected"] == [] and rep["affected_seconds"] == []
    assert rep["setpoint_gaps"]["count"] == 0 and rep["behind_windows"] == []
    assert warning_line(rep) is None


def test_a_slower_vehicle_and_its_steps_are_said_but_affect_no_second_by_themselves():
    timing = FlightTiming(10.0, 0.02)
    tel = flight(timing, stall=(30.0, 40.0, 4.0), steps=[(45.0, 10.0, 5.0)])
    rep = timing.report(10.0, (20.0, 70.0), tel, counted_s=50.0)
    assert rep["vehicle_steps"] == [[45.0, 10.0, 5.0]]
    assert rep["slowest_window"]["speed_factor"] == pytest.approx(4.0, rel=0.05)
    assert any(a < 40.0 and b > 30.0 for a, b, _ in rep["behind_windows"])
    # x5 after the step is the factor in force: not behind
    assert not any(a >= 46.0 for a, _, _ in rep["behind_windows"])
    assert rep["affected"] == [] and rep["behind"]
    assert rep["achieved_speed_factor"] < 10.0
    line = warning_line(rep)
    assert "the vehicle lowered its speed factor x10 -> x5 at 45.0 s of flight" in line
    assert "slowest second x4" in line and "scored mission seconds affected: none" in line


def test_telemetry_gaps_in_the_scored_window_and_too_few_seconds_counted():
    timing = FlightTiming(10.0, 0.02)
    flight(timing)
    tel = np.concatenate([np.arange(5.0, 50.0, 0.02), np.arange(50.5, 80.0, 0.02)])
    rep = timing.report(10.0, (20.0, 70.0), tel, counted_s=40.0)
    assert rep["telemetry_gaps"]["count"] == 1
    [(a, b, why)] = rep["affected"]
    assert (a, b) == pytest.approx((40.0, 40.5), abs=0.021) and why.startswith("telemetry")
    assert rep["behind"] and "40.0 of the 50 scored seconds counted" in warning_line(rep)


def test_intervals_merge_and_touch_whole_seconds():
    assert merge_intervals([(3.0, 4.5, "a"), (4.0, 5.0, "b"), (7.0, 7.1, "a"),
                            (3.5, 3.6, "a")]) == [(3.0, 5.0, "a; b"), (7.0, 7.1, "a")]
    assert whole_seconds([(32.4, 34.1)], 10.0, 60.0) == [32, 33, 34]
    assert whole_seconds([(32.0, 33.0)], 10.0, 60.0) == [32]
    assert whole_seconds([(5.0, 10.5), (59.8, 62.0)], 10.0, 60.0) == [10, 59]


# ---------------------------------------------------------------- the recording
def test_the_recording_carries_the_timing(tmp_path):
    from rcac_companion.records.mcap_reader import KNOWN_TOPICS, VIEW_SOURCES
    from rcac_companion.records.mcap_scan import scan_mcap
    from rcac_companion.records.recorder import FlightRecorder

    timing = FlightTiming(10.0, 0.02)
    tel = flight(timing, gaps=[(32.1, 0.4)], steps=[(45.0, 10.0, 5.0)])
    rep = timing.report(10.0, (20.0, 70.0), tel, counted_s=49.6)
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, mission_name="helix", metadata={}) as rec:
        for t in tel:
            rec.state(float(t), (0, 0, -2), (0, 0, 0), (1, 0, 0, 0))
        rec.timing(rep, timing.windows())
        rec.event(80.0, "warning", warning_line(rep))
    scan = scan_mcap(path, KNOWN_TOPICS, VIEW_SOURCES)
    meta = scan.metadata["timing"]
    assert json.loads(meta["behind"]) is True
    assert json.loads(meta["affected_seconds"]) == [22]
    assert json.loads(meta["setpoint_gaps"])["count"] == 1
    assert json.loads(meta["asked_speed_factor"]) == 10.0
    docs = [json.loads(p) for _, p in scan.messages["/timing"]]
    kinds = [d["kind"] for d in docs]
    assert kinds.count("setpoint_gap") == 1 and kinds.count("vehicle_step") == 1
    assert kinds.count("pace") == len(timing.windows()) > 5
    gap = next(d for d in docs if d["kind"] == "setpoint_gap")
    assert gap["t_s"] == pytest.approx(32.1, abs=0.021) and gap["end_s"] > gap["t_s"]
    step = next(d for d in docs if d["kind"] == "vehicle_step")
    assert step["speed_factor"] == 5.0 and step["t_s"] == 45.0
    logs = [json.loads(p)["message"] for _, p in scan.messages["/log"]]
    assert any(m.startswith("WARNING the flight fell behind") for m in logs)


def test_the_summary_says_the_speed_factor_achieved(capsys):
    from rcac_companion.flight.display import print_flight_summary

    timing = FlightTiming(10.0, 0.02)
    tel = flight(timing, gaps=[(32.1, 0.4)], steps=[(45.0, 10.0, 5.0)])
    rep = timing.report(10.0, (20.0, 70.0), tel, counted_s=49.6)
    summary = {"mission": "helix", "parameters": "baseline", "vehicle": "x500",
               "result": "completed", "settle_s": 10.0, "duration_s": 60.0, "timing": rep,
               "stats": None}
    print_flight_summary(summary)
    out = capsys.readouterr().out
    assert f"speed factor x{rep['achieved_speed_factor']:.3g} achieved of x10 asked" in out
    assert "0.4 of the 50 scored seconds affected" in out
    print_flight_summary({**summary, "timing": None})  # a dry run, an old summary
    assert "speed factor" not in capsys.readouterr().out

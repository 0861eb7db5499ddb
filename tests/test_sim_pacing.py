"""The simulated vehicle's pace: how far behind its speed factor it falls, the setpoint
stream's gaps on its clock, and the speed factor it lowers itself to (sim/pacing.py, and the
loop of sim/mavlink_vehicle.py that feeds it)."""

from __future__ import annotations

import time

import pytest

from rcac_companion.flight.embedded_vehicle import free_instance
from sim.mavlink_vehicle import OFFBOARD_LOSS_MIN_WALL_S, SimulatedVehicle, SimVehicleConfig, Stall
from sim.pacing import (
    STATUSTEXT_CHARS,
    Pacing,
    PacingPolicy,
    behind_text,
    parse_text,
    step_text,
    stream_period,
)
from sim.vehicles import X500

FRAME = 0.01  # vehicle s


def fly_frames(p: Pacing, wall: float, t: float, seconds_wall: float, *, armed=True,
               offboard=True, setpoint_every=2, stall_at=None, stall_wall=0.0, gaps_at=(),
               gap_frames=20):
    """Frames at the pace asked for ``seconds_wall``; a stall of ``stall_wall`` wall s (the
    frame after it re-based) at wall time ``stall_at``; setpoints every ``setpoint_every``
    frames, none for ``gap_frames`` frames from each vehicle time in ``gaps_at``."""
    end = wall + seconds_wall
    k = 0
    quiet_until = -1.0
    stalled = False
    while wall < end:
        late, rebased = 0.0, False
        if stall_at is not None and not stalled and wall >= stall_at:
            wall += stall_wall
            late, rebased, stalled = stall_wall, True, True
        t += FRAME
        wall += FRAME / p.speed
        for g in gaps_at:
            if abs(t - g) < FRAME / 2:
                quiet_until = t + gap_frames * FRAME
        if k % setpoint_every == 0 and t > quiet_until:
            p.setpoint(t, offboard)
        p.frame(t, wall, late, rebased, armed, offboard)
        k += 1
    return wall, t


def test_a_vehicle_held_back_loses_the_time_and_halves_its_speed_factor_while_armed():
    p = Pacing(10.0, PacingPolicy(window_wall_s=1.0))
    wall, t = fly_frames(p, 0.0, 0.0, 3.0)
    assert p.steps == [] and p.speed == 10.0 and all(not w.behind for w in p.windows)
    # 0.3 wall s lost in one window: x7 achieved < 0.8 x 10
    wall, t = fly_frames(p, wall, t, 1.05, stall_at=wall + 0.5, stall_wall=0.3)
    assert p.rebases == 1 and p.lost_wall_s == pytest.approx(0.3)
    assert p.worst_late_s == pytest.approx(3.0)  # 0.3 wall s at x10, in vehicle seconds
    slow = [w for w in p.windows if w.behind]
    assert len(slow) == 1 and slow[0].achieved == pytest.approx(7.0, abs=0.3)
    assert p.speed == 5.0 and p.steps[0][1:] == (10.0, 5.0)
    [(severity, text)] = p.pop_texts()
    assert severity == 4 and parse_text(text) == ("step", 10.0, 5.0)
    # at x5 and keeping it: no further step
    fly_frames(p, wall, t, 3.0)
    assert p.speed == 5.0 and len(p.steps) == 1 and p.pop_texts() == []


def test_not_armed_it_only_measures():
    p = Pacing(10.0)
    wall, t = fly_frames(p, 0.0, 0.0, 2.05, armed=False, stall_at=0.5, stall_wall=0.5)
    assert any(w.behind for w in p.windows) and p.speed == 10.0 and p.steps == []
    assert p.summary()["achieved_armed"] is None


def test_setpoint_gaps_lower_the_speed_factor_when_repeated_not_for_one():
    p = Pacing(10.0)  # windows close at wall 1, 2, 3 s: in the middle of each call below
    wall, t = fly_frames(p, 0.0, 0.0, 1.5)
    period = stream_period(p._recent)
    assert period == pytest.approx(0.02)
    # one gap of 0.2 s (10 periods) in a window: said in the counts, no step
    wall, t = fly_frames(p, wall, t, 1.0, gaps_at=(t + 2.0,))
    assert p.gap_count == 1 and p.worst_gap_s == pytest.approx(0.22, abs=0.025)
    assert p.steps == []
    # two in one window: a step
    wall, t = fly_frames(p, wall, t, 1.0, gaps_at=(t + 1.0, t + 4.0))
    assert p.gap_count == 3 and p.speed == 5.0
    w = [w for w in p.windows if w.behind][-1]
    assert w.gaps == 2 and w.achieved == pytest.approx(10.0, rel=0.02)
    assert parse_text(p.pop_texts()[-1][1]) == ("step", 10.0, 5.0)
    # gaps outside offboard (the stream starting, or after Hold) do not count
    q = Pacing(10.0)
    fly_frames(q, 0.0, 0.0, 2.0, offboard=False, gaps_at=(3.0, 7.0, 13.0))
    assert q.gap_count == 0 and q.steps == []


def test_never_below_the_floor_nor_up_within_a_flight_and_the_factor_asked_at_arming():
    p = Pacing(10.0)
    wall, t = 0.0, 0.0
    for _ in range(6):  # every window behind
        wall, t = fly_frames(p, wall, t, 1.02, stall_at=wall + 0.4, stall_wall=0.5)
    assert [s[2] for s in p.steps] == [5.0, 2.5, 1.25, 1.0]  # halved, floor 1
    texts = [tx for _, tx in p.pop_texts()]
    assert [parse_text(tx)[0] for tx in texts] == ["step"] * 4 + ["behind"]  # then said
    assert parse_text(texts[-1])[2] == 1.0
    # the next flight starts at the factor asked again
    assert p.arm(t) == 10.0 and p.speed == 10.0
    assert parse_text(p.pop_texts()[-1][1]) == ("step", 1.0, 10.0)
    # a vehicle asked for less than 1 never goes lower; adapt=False never changes
    slow = Pacing(0.5)
    fly_frames(slow, 0.0, 0.0, 2.1, stall_at=0.5, stall_wall=0.5)
    assert slow.speed == 0.5 and slow.steps == []
    fixed = Pacing(10.0, PacingPolicy(adapt=False))
    fly_frames(fixed, 0.0, 0.0, 2.1, stall_at=0.5, stall_wall=0.5)
    assert fixed.speed == 10.0 and fixed.steps == []
    assert parse_text(fixed.pop_texts()[0][1])[0] == "behind"


def test_stream_period_from_setpoints_read_in_pairs():
    assert stream_period([0.0, 0.04] * 20) == pytest.approx(0.02)
    assert stream_period([0.02] * 45 + [0.5] * 5) == pytest.approx(0.02)
    assert stream_period([0.02] * 3) is None


@pytest.mark.parametrize("old, new, achieved, gaps", [(100, 50, 49.99, 99999), (1.25, 1, 0.123,
                                                                                  123)])
def test_texts_fit_a_statustext_and_read_back(old, new, achieved, gaps):
    for text, expect in ((step_text(old, new, achieved, gaps), ("step", old, new)),
                         (behind_text(achieved, new, gaps), ("behind", float(f"{achieved:.3g}"),
                                                             new))):
        assert len(text) <= STATUSTEXT_CHARS, text
        assert parse_text(text) == expect
    assert parse_text("Takeoff detected") is None
    assert parse_text("Failsafe activated") is None


def test_the_vehicle_loop_stands_still_while_held_and_its_floors_follow_the_step():
    """The real loop, no client: armed (as a flight), held back 0.3 wall s at x10. Vehicle
    time stands still instead of racing 3 s of frames back, the factor is halved, said in a
    STATUSTEXT, and the failsafes' wall-time floors follow it."""
    v = SimulatedVehicle(SimVehicleConfig(X500, speed_factor=10.0, boot_s=0.0,
                                          instance=free_instance(first=60),
                                          pacing=PacingPolicy(window_wall_s=0.25),
                                          stall=Stall(at_s=1.0, for_s=0.3)))
    try:
        v.table.set("COM_DISARM_PRFLT", 0.0)  # armed on the ground without a take-off
        v.commander.s.healthy = True
        assert v.commander.arm(0.0, v._estimate()) == 0
        wall0 = time.monotonic()
        v.run(duration_s=6.0)
        wall = time.monotonic() - wall0
    finally:
        v.close()
    s = v.pacing.summary()
    assert s["rebases"] >= 1 and s["lost_wall_s"] >= 0.3
    # 1 s at x10, the stall (no frames), then x5: 0.1 + 0.3 + 5 / 5 = 1.4 wall s; racing the
    # stall's 3 s back at x10 would have taken 0.9
    assert wall >= 1.3, wall
    assert v.speed_factor == 5.0 and s["steps"][0][1:] == [10.0, 5.0]
    # not raced back: the window that holds the stall is behind (racing would catch up in it)
    assert min(w["achieved"] for w in s["windows"]) < 8.0
    assert v.commander.heartbeat_time_scale == 5.0
    assert v.commander.offboard_loss_min_s == pytest.approx(OFFBOARD_LOSS_MIN_WALL_S * 5.0)
    texts = [tx for _, _, tx in v.stats["statustexts"]]
    assert any(parse_text(tx) == ("step", 10.0, 5.0) for tx in texts), texts

"""Stability margins of the attitude and rate loops, and the mapping that keeps them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.transfer.loop_margins import (
    _margins,
    axis_margins,
    enforce_phase_margin,
    margins,
)
from rcac_companion.transfer.px4_mapping import gains_to_px4, with_phase_margin
from sim.environment import ENVIRONMENTS, TargetEnvironment
from sim.px4_parameters import px4_defaults
from sim.sensors import SensorProfile
from sim.vehicles import SIH_QUADX, X500


def test_margins_of_a_closed_form_loop():
    """L(s) = K / (s (s + 1)): |L| = 1 at w^4 + w^2 = K^2; phase margin 90 - atan(w); never
    reaches -180 deg (infinite gain margin). With a delay T the phase crosses -180 deg
    where atan(w) + w T = pi / 2."""
    k = 4.0
    f = np.geomspace(1e-3, 100.0, 20000)
    s = 2j * math.pi * f
    pm, fc, gm, fp = _margins(f, k / (s * (s + 1.0)))
    w = math.sqrt((-1.0 + math.sqrt(1.0 + 4.0 * k * k)) / 2.0)
    assert fc == pytest.approx(w / (2 * math.pi), rel=1e-3)
    assert pm == pytest.approx(90.0 - math.degrees(math.atan(w)), abs=0.05)
    assert math.isinf(gm)
    delay = 0.1
    pm_d, _, gm_d, fp_d = _margins(f, k / (s * (s + 1.0)) * np.exp(-s * delay))
    assert pm_d == pytest.approx(pm - math.degrees(w * delay), abs=0.1)
    w180 = 2 * math.pi * fp_d
    assert math.atan(w180) + w180 * delay == pytest.approx(math.pi / 2, abs=1e-3)
    assert gm_d == pytest.approx(-20 * math.log10(k / (w180 * math.hypot(w180, 1.0))), abs=0.05)


def test_px4_defaults_are_well_damped_and_lag_erodes_the_margin():
    env = TargetEnvironment()
    base = margins(px4_defaults(X500.px4_airframe), X500, env)
    assert all(m.attitude_phase_margin_deg > 40 for m in base.values())
    assert not any(m.ringing for m in base.values())
    slow = axis_margins("roll", px4_defaults(), X500.with_motor_lag(0.1, 0.1), env)
    assert slow.rate_phase_margin_deg < base["roll"].rate_phase_margin_deg - 20
    assert slow.attitude_phase_margin_deg < base["roll"].attitude_phase_margin_deg - 5
    late = TargetEnvironment(sensors=SensorProfile(delay_s=0.05))
    assert (axis_margins("roll", px4_defaults(), X500, late).attitude_phase_margin_deg
            < base["roll"].attitude_phase_margin_deg)


def test_mapped_learned_gains_ring_and_the_margin_step_fixes_it():
    gains = learning_run("helix").gains
    env = ENVIRONMENTS["px4-gps"]
    mapped = gains_to_px4(gains, SIH_QUADX, clamp=True)
    before = margins(mapped.values, SIH_QUADX, env)
    assert before["roll"].ringing and before["pitch"].ringing  # the real flights rang
    fixed = with_phase_margin(mapped, SIH_QUADX, env)
    after = margins(fixed.values, SIH_QUADX, env)
    assert all(m.attitude_phase_margin_deg >= 44.9 for m in after.values())
    assert set(fixed.margin_limited) == {"MC_ROLL_P", "MC_PITCH_P"}
    # only the attitude P moves, and only down; the rate loops stay as mapped
    for name, value in fixed.values.items():
        if name in fixed.margin_limited:
            assert value < mapped.values[name]
        else:
            assert value == mapped.values[name]
    assert any(line.startswith("MARGIN MC_ROLL_P") for line in fixed.report())
    # the largest P that meets the margin: 1 % more misses it
    k = fixed.values["MC_ROLL_P"]
    assert axis_margins("roll", fixed.values | {"MC_ROLL_P": 1.01 * k}, SIH_QUADX,
                        env).attitude_phase_margin_deg < 45.0
    # a set that already has its margin is left alone; 0 turns the step off
    same, notes = enforce_phase_margin(px4_defaults(), X500, TargetEnvironment())
    assert same == px4_defaults() and notes == []
    assert with_phase_margin(mapped, SIH_QUADX, env, 0.0) is mapped


def test_the_ringing_frequency_is_the_loops_crossover(tmp_path):
    """The nonlinear target flown with the learned_sih parameters rings where the linear
    attitude loop crosses over (real PX4 rang at 1.29-1.31 Hz)."""
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )

    env = ENVIRONMENTS["px4-gps"]
    params = px4_defaults(SIH_QUADX.px4_airframe) | gains_to_px4(
        learning_run("helix").gains, SIH_QUADX, clamp=True).values
    run = fly_target(TargetScenario(load_mission("helix"), SIH_QUADX, env, 30.0),
                     TargetController("l", ControllerKind.PX4, params), 0)
    roll = run.euler[run.t >= 10.0, 0]
    freq = np.fft.rfftfreq(roll.size, 0.01)
    peak = freq[1:][np.argmax(np.abs(np.fft.rfft(roll - roll.mean()))[1:])]
    crossover = axis_margins("roll", params, SIH_QUADX, env).attitude_crossover_hz
    assert peak == pytest.approx(crossover, rel=0.1)
    assert np.degrees(roll.std()) > 5.0  # it does ring

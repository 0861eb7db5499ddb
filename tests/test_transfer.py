"""The transfer comparison in the target plant: the paper's result, stability reporting."""

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.gains import GainSet
from rcac_companion.missions import load_mission
from rcac_companion.transfer.target import (
    ControllerKind,
    TargetController,
    TargetScenario,
    fly_target,
)
from rcac_companion.transfer.validate import compare
from sim.vehicles import X500


@pytest.fixture(scope="module")
def helix_comparison():
    run = learning_run("helix")
    gains = GainSet(run.gains)
    scenario = TargetScenario(load_mission("helix"), X500, duration_s=60.0)
    return compare(scenario, gains, seeds=2)


def test_degraded_doubles_the_baseline_error(helix_comparison):
    """The paper: halving every PX4 gain roughly doubles the horizontal RMS on the helix."""
    assert helix_comparison.stable("baseline") and helix_comparison.stable("degraded")
    assert helix_comparison.ratio_to_baseline("degraded") >= 1.5


def test_learned_law_transfers_within_1_3x_of_the_baseline(helix_comparison):
    assert helix_comparison.stable("learned_ppi")
    assert helix_comparison.ratio_to_baseline("learned_ppi") <= 1.3


def test_learned_gains_as_px4_parameters_transfer_within_1_3x(helix_comparison):
    """Mapped (matched) and brought into PX4's ranges, the learned gains fly stably through
    the PX4-like cascade within 1.3x of the baseline (0.50x measured, docs/transfer.md)."""
    assert helix_comparison.stable("learned_px4")
    assert helix_comparison.ratio_to_baseline("learned_px4") <= 1.3


def test_json_has_the_documented_shape(helix_comparison):
    doc = helix_comparison.as_json()
    assert set(doc["runs"]) == {"baseline", "degraded", "learned_px4", "learned_ppi"}
    for run in doc["runs"].values():
        assert set(run["rms"]) >= {"x", "y", "z", "yaw", "thrust", "tau_x", "tau_y", "tau_z"}
        assert run["stable"] is True
    assert doc["px4_release"] == "v1.15" and doc["mapping"] == "matched"


def test_same_seed_same_flight_and_seeds_differ():
    sc = TargetScenario(load_mission("helix"), X500, duration_s=5.0, settle_s=1.0)
    ctrl = TargetController("ppi", ControllerKind.PPI, gains=learning_run("helix").gains)
    a, b, c = fly_target(sc, ctrl, 1), fly_target(sc, ctrl, 1), fly_target(sc, ctrl, 2)
    np.testing.assert_array_equal(a.position, b.position)
    assert not np.array_equal(a.position, c.position)


def test_a_divergent_controller_is_reported_unstable_not_crashed():
    gains = -learning_run("helix").gains  # positive feedback on every loop
    sc = TargetScenario(load_mission("helix"), X500, duration_s=20.0)
    run = fly_target(sc, TargetController("bad", ControllerKind.PPI, gains=gains), 0)
    assert not run.stable
    assert run.message.startswith("unstable at t = ")
    assert run.metrics() is None
    assert np.all(np.isfinite(run.position))


def test_velocity_feedforward_removes_the_ramp_lag_of_the_baseline():
    sc = TargetScenario(load_mission("helix"), X500, duration_s=30.0, feedforward=True)
    from sim.px4_parameters import px4_defaults

    run = fly_target(sc, TargetController("b", ControllerKind.PX4,
                                          px4_defaults(X500.px4_airframe)), 0)
    assert run.metrics()["horizontal"] < 0.02


def test_a_growing_oscillation_is_reported_unstable():
    from rcac_companion.transfer.target import _growing_error

    t = np.linspace(0.0, 60.0, 6001)
    steady = np.c_[0.1 * np.sin(t), 0.1 * np.cos(t), 0 * t]
    assert _growing_error(t, steady, 10.0) == ""
    growing = steady * np.exp(0.05 * t)[:, None]
    assert _growing_error(t, growing, 10.0).startswith("unstable: tracking error growing")
    tiny = growing * 1e-3  # below the 2 cm floor: noise, not instability
    assert _growing_error(t, tiny, 10.0) == ""


def test_learned_px4_holds_over_a_long_flight():
    """Regression for the D-term finding (docs/transfer.md): with PX4's default rate D the
    mapped roll loop grew an oscillation over 200 s; the mapping now sets D to its minimum."""
    from rcac_companion.transfer.validate import build_controllers

    sc = TargetScenario(load_mission("helix"), X500, duration_s=200.0)
    controllers, mapped = build_controllers(sc, GainSet(learning_run("helix").gains))
    assert mapped.values["MC_ROLLRATE_D"] == 0.0 and mapped.values["MPC_XY_VEL_D_ACC"] == 0.1
    assert any(line.startswith("D terms set to their PX4 minimum") for line in mapped.report())
    run = fly_target(sc, controllers["learned_px4"], 0)
    assert run.stable, run.message

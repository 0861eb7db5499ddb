"""The transfer comparison in RotorPy, a target environment this team did not write."""

import math

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.gains import GainSet
from rcac_companion.missions import load_mission
from rcac_companion.transfer.rotorpy_target import (
    ned_to_rotorpy,
    quat_ned_to_rotorpy,
    quat_rotorpy_to_ned,
    rotorpy_params,
)
from rcac_companion.transfer.target import TargetScenario
from sim.environment import TargetEnvironment
from sim.rotations import euler321_to_quat, quat_to_rotation
from sim.vehicles import X500


def needs_rotorpy():
    """Skip a test that flies RotorPy when the optional extra is absent (only those: the
    frame conversions are this project's own code and always run)."""
    return pytest.importorskip(
        "rotorpy", reason="RotorPy is an optional extra: pip install -e '.[rotorpy]' (CI "
        "installs it)")


def test_frame_conversions_are_consistent():
    from scipy.spatial.transform import Rotation

    q = euler321_to_quat(0.2, -0.3, 1.1)
    r_ned = np.array(quat_to_rotation(*q)).reshape(3, 3)
    r_rp = Rotation.from_quat(quat_ned_to_rotorpy(q)).as_matrix()  # scipy: scalar last
    v_frd = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(r_rp @ ned_to_rotorpy(v_frd), ned_to_rotorpy(r_ned @ v_frd),
                               atol=1e-12)
    np.testing.assert_allclose(quat_rotorpy_to_ned(quat_ned_to_rotorpy(q)), q)


def test_rotorpy_delay_is_whole_control_ticks_and_defaults_to_two():
    """RotorPy holds the feedback per 4 ms tick: 8 ms by default, 12 ms is three ticks, and
    the plant's 10 ms (flown as 8 ms before) or 0.4 ms is refused, not rounded."""
    from rcac_companion.transfer.rotorpy_target import delay_ticks, rotorpy_environment

    env = rotorpy_environment()
    assert (env.rate_loop_hz, env.position_loop_hz, env.sensors.delay_s) == (250.0, 50.0, 0.008)
    assert delay_ticks(env) == 2
    assert delay_ticks(rotorpy_environment(delay_s=0.012)) == 3
    assert delay_ticks(rotorpy_environment(delay_s=0.0)) == 0
    for bad in (0.010, 0.0004):
        with pytest.raises(ValueError, match="not a whole number"):
            rotorpy_environment(delay_s=bad)
    with pytest.raises(ValueError, match="not a whole number"):
        delay_ticks(TargetEnvironment(rate_loop_hz=250.0, attitude_loop_hz=250.0,
                                      position_loop_hz=50.0))


def test_validate_flies_rotorpy_with_the_delay_given_or_two_ticks(capsys):
    """The CLI's target: --delay reaches RotorPy's environment; without it 8 ms, said on
    stderr; our plant keeps its 10 ms; a delay between two ticks is one error."""
    needs_rotorpy()
    from rcac_companion.cli import build_parser
    from rcac_companion.cli.validate import target_environment
    from rcac_companion.errors import RcacError

    def env_of(*options):
        args = build_parser().parse_args(["validate", "g.toml", *options])
        return target_environment(args, X500)

    env, fly = env_of("--target", "rotorpy", "--delay", "0.012")
    assert fly is not None and (env.rate_loop_hz, env.sensors.delay_s) == (250.0, 0.012)
    assert capsys.readouterr().err == ""
    env, _ = env_of("--target", "rotorpy")
    assert env.sensors.delay_s == 0.008 and "delay 8 ms" in capsys.readouterr().err
    env, fly = env_of("--delay", "0.003")
    assert fly is None and (env.rate_loop_hz, env.sensors.delay_s) == (500.0, 0.003)
    assert env_of()[0].sensors.delay_s == 0.010
    with pytest.raises(RcacError, match="not a whole number of the rotorpy target's 4 ms"):
        env_of("--target", "rotorpy", "--delay", "0.010")


def test_rotorpy_hovers_with_x500_numbers():
    needs_rotorpy()
    from rotorpy.vehicles.multirotor import Multirotor

    r = X500.rotors
    w = math.sqrt(X500.hover_thrust_n / 4 / r.thrust_coefficient)
    state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, w)}
    quad = Multirotor(rotorpy_params(X500), initial_state=state,
                      control_abstraction="cmd_motor_speeds", aero=True)
    for _ in range(100):
        state = quad.step(state, {"cmd_motor_speeds": np.full(4, w)}, 0.01)
    np.testing.assert_allclose(state["x"], 0.0, atol=1e-6)


@pytest.mark.slow
def test_the_papers_result_holds_in_rotorpy():
    """Helix on the x500 in RotorPy (20 s, scored after 10 s, one seed): degraded >= 1.5x the
    baseline; the learned gains, as PX4 parameters and with the paper's law, stable and
    within 1.3x."""
    needs_rotorpy()
    from rcac_companion.transfer.rotorpy_target import fly_rotorpy, rotorpy_environment
    from rcac_companion.transfer.validate import compare

    env = rotorpy_environment()
    scenario = TargetScenario(load_mission("helix"), X500, env, duration_s=20.0)
    cmp = compare(scenario, GainSet(learning_run("helix").gains), seeds=1, fly=fly_rotorpy)
    assert all(cmp.stable(label) for label in cmp.runs)
    assert cmp.ratio_to_baseline("degraded") >= 1.5
    assert cmp.ratio_to_baseline("learned_ppi") <= 1.3
    assert cmp.ratio_to_baseline("learned_px4") <= 1.3

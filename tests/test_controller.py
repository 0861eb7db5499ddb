"""The P-PI law and force-to-attitude."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcac_companion.learning.controller import (
    ControllerOptions,
    ThrustMode,
    force_to_attitude,
    ppi_loop,
)
from sim.rotations import euler321_to_quat, quat_to_rotation

INF = math.inf


def body_z(roll, pitch, yaw):
    r = np.array(quat_to_rotation(*euler321_to_quat(roll, pitch, yaw))).reshape(3, 3)
    return r[:, 2]


def test_ppi_loop_is_the_paper_law():
    u, e_v = ppi_loop(2.0, 3.0, 0.5, e=0.4, y_rate=0.1, integral=0.7, rate_ff=0.0)
    assert e_v == pytest.approx(2.0 * 0.4 - 0.1)
    assert u == pytest.approx(2.0 * 0.4 + 3.0 * e_v + 0.5 * 0.7)
    _, e_v_ff = ppi_loop(2.0, 3.0, 0.5, e=0.4, y_rate=0.1, integral=0.7, rate_ff=0.25)
    assert e_v_ff == pytest.approx(e_v + 0.25)


def test_hover_force_gives_level_attitude_and_weight():
    thrust, roll, pitch = force_to_attitude(0.0, 0.0, -15.3, 0.7, 0.0, 0.0, 1.0, False, INF)
    assert (thrust, roll, pitch) == (pytest.approx(15.3), pytest.approx(0.0), pytest.approx(0.0))


def test_forward_force_pitches_nose_down():
    _, roll, pitch = force_to_attitude(2.0, 0.0, -15.0, 0.0, 0.0, 0.0, 1.0, False, INF)
    assert pitch < 0.0 and roll == pytest.approx(0.0)
    _, roll, _ = force_to_attitude(0.0, 2.0, -15.0, 0.0, 0.0, 0.0, 1.0, False, INF)
    assert roll > 0.0  # accelerate east: right side down


@settings(max_examples=300, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-40, -0.5), st.floats(-math.pi, math.pi))
def test_thrust_axis_is_aligned_with_the_force(fx, fy, fz, yaw):
    thrust, roll, pitch = force_to_attitude(fx, fy, fz, yaw, 0.0, 0.0, 1.0, False, INF)
    f = np.array([fx, fy, fz])
    assert thrust == pytest.approx(np.linalg.norm(f))
    np.testing.assert_allclose(-thrust * body_z(roll, pitch, yaw), f, atol=1e-9 * thrust)


@settings(max_examples=200, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-40, 40), st.floats(-math.pi, math.pi),
       st.floats(5.0, 80.0))
def test_tilt_limit_is_respected(fx, fy, fz, yaw, limit_deg):
    limit = math.radians(limit_deg)
    thrust, roll, pitch = force_to_attitude(fx, fy, fz, yaw, 0.0, 0.0, 1.0, False, limit)
    axis = body_z(roll, pitch, yaw)
    tilt = math.acos(np.clip(axis[2], -1, 1))
    assert tilt <= limit + 1e-9
    assert 0.0 <= thrust <= math.sqrt(fx * fx + fy * fy + fz * fz) + 1e-9


def test_straight_down_force_under_tilt_limit_stays_level_with_no_thrust():
    assert force_to_attitude(0.0, 0.0, 5.0, 0.3, 0.0, 0.0, 1.0, False, 0.5) == (0.0, 0.0, 0.0)


def test_projected_thrust_uses_current_axis_and_clips():
    tilted = body_z(0.3, 0.0, 0.0)
    thrust, _, _ = force_to_attitude(0.0, 0.0, -10.0, 0.0, *tilted, True, INF)
    assert thrust == pytest.approx(10.0 * math.cos(0.3))
    thrust, _, _ = force_to_attitude(0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 1.0, True, INF)
    assert thrust == 0.0


def test_zero_force_gives_zero_thrust():
    assert force_to_attitude(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, False, INF) == (0.0, 0.0, 0.0)


def test_options_validate_and_encode():
    opts = ControllerOptions(max_tilt_deg=30.0, max_torque_nm=(1.0, 1.0, 0.5)).as_array()
    assert opts[0] == 1.0 and opts[1] == 0.0 and opts[2] == 0.0 and opts[3] == INF
    assert opts[4] == pytest.approx(math.radians(30.0))
    assert opts[5:8].tolist() == [1.0, 1.0, 0.5]
    with pytest.raises(ValueError, match="max_tilt_deg must be in"):
        ControllerOptions(max_tilt_deg=95.0)
    with pytest.raises(ValueError, match="max_thrust_n must be positive"):
        ControllerOptions(max_thrust_n=-1.0)
    with pytest.raises(ValueError, match="unknown thrust_mode 'up'; choices: magnitude, projected"):
        ThrustMode.parse("up")

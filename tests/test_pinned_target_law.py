"""The learned P-PI law as the target flies it (controller.ppi_update), step by step by hand.

Each expected number is computed here from the paper's law (method.md section 2) written
out, on an asymmetric fixture (x != y gains and errors, roll != pitch, a tilted and yawed
attitude with all three body rates non-zero), so swapped axes, swapped signs, the Euler
rates S(Theta) w replaced by body rates, or an integral on the wrong interval all show.
The attitude side is checked through scipy's rotations, not this project's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rcac_companion.learning.controller import (
    M_INT,
    M_PITCH_D,
    M_ROLL_D,
    M_SIZE,
    M_THRUST,
    M_TORQUE,
    ControllerOptions,
    force_to_attitude,
    ppi_update,
)
from sim.vehicles import X500

# (6, 3) [k_p1, k_p2, k_i]: x, y, z, roll, pitch, yaw, every row different
GAINS = np.array([[1.0, 2.0, 0.5], [0.5, 1.0, 0.25], [2.0, 3.0, 1.0],
                  [0.4, 0.05, 0.02], [0.3, 0.04, 0.01], [0.1, 0.03, 0.005]])
MASS, GRAVITY = 1.0, 9.81
DT, POS_EVERY = 0.01, 2               # rate loop 100 Hz, position loop every 2nd tick
ROLL0, PITCH0, YAW0 = 0.3, -0.2, 0.5  # the measured attitude [rad]
GYRO = np.array([0.1, -0.05, 0.2])    # body rates p, q, r [rad/s]
POS, VEL = np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.1, -0.2])
REF_POS, REF_VEL, REF_YAW = np.array([0.5, 0.4, -0.3]), np.array([0.2, -0.1, 0.05]), 0.4
MIXER = np.linalg.pinv(X500.rotors.effectiveness())  # [T, tau_x, tau_y, tau_z] -> rotor N
F_MAX = 3.15  # per rotor [N]: the ~12 N of this fixture puts the rotors near 0.95


def quat_wxyz(roll, pitch, yaw):
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return np.array([w, x, y, z])


def measurement():
    return np.concatenate((POS, VEL, quat_wxyz(ROLL0, PITCH0, YAW0), GYRO))


def reference():
    return np.concatenate((REF_POS, REF_VEL, [REF_YAW]))


def euler_rates(roll, pitch, w):
    """Theta' = S(Theta) w for 3-2-1 angles (the paper's S, from R = Rz Ry Rx)."""
    sr, cr, tp, cp = math.sin(roll), math.cos(roll), math.tan(pitch), math.cos(pitch)
    s = np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])
    return s @ w


def attitude_for_force(f, yaw):
    """Roll and pitch whose thrust axis (body -z) is along f at this yaw, and |f|."""
    fy = Rotation.from_euler("z", yaw).inv().apply(f)  # into the yaw frame
    pitch = math.atan2(-fy[0], -fy[2])
    roll = math.atan2(fy[1], math.hypot(fy[0], fy[2]))
    return roll, pitch, float(np.linalg.norm(f))


def law(gains, e, rate, integral):
    kp1, kp2, ki = gains
    e_v = kp1 * e - rate
    return kp1 * e + kp2 * e_v + ki * integral, e_v


def step(tick, mem, opts=None, meas=None, ref=None):
    u = np.zeros(4)
    ppi_update(tick, POS_EVERY, DT, measurement() if meas is None else meas,
               reference() if ref is None else ref, GAINS,
               (opts or ControllerOptions()).as_array(), MASS, GRAVITY, MIXER, F_MAX, mem, u)
    return u


def expected_tick0():
    """Every number of the first tick by hand."""
    e_pos = REF_POS - POS
    force, ev_out = np.empty(3), np.empty(3)
    for i in range(3):
        force[i], ev_out[i] = law(GAINS[i], e_pos[i], VEL[i], 0.0)
    f = force - np.array([0.0, 0.0, MASS * GRAVITY])  # gravity feed-forward, NED
    roll_d, pitch_d, thrust = attitude_for_force(f, REF_YAW)
    rates = euler_rates(ROLL0, PITCH0, GYRO)
    e_att = np.array([roll_d - ROLL0, pitch_d - PITCH0, REF_YAW - YAW0])
    torque, ev_in = np.empty(3), np.empty(3)
    for i in range(3):
        torque[i], ev_in[i] = law(GAINS[3 + i], e_att[i], rates[i], 0.0)
    return dict(ev_out=ev_out, thrust=thrust, roll_d=roll_d, pitch_d=pitch_d, rates=rates,
                e_att=e_att, torque=torque, ev_in=ev_in)


def test_fixture_is_asymmetric_and_inside_the_limits():
    ex = expected_tick0()
    assert abs(ex["roll_d"] - ex["pitch_d"]) > 0.05 and abs(ex["torque"][0] - ex["torque"][1]) > 0.1
    # the Euler rates differ from the body rates by more than rounding on every axis
    assert np.all(np.abs(ex["rates"] - GYRO) > 0.01)
    assert abs(ex["e_att"][2]) < math.pi


def test_first_tick_thrust_attitude_torque_and_integrals_by_hand():
    mem = np.zeros(M_SIZE)
    u = step(0, mem)
    ex = expected_tick0()
    assert np.all(np.isfinite(mem)) and np.all(np.isfinite(u))
    assert mem[M_THRUST] == pytest.approx(ex["thrust"], rel=1e-12)
    assert mem[M_ROLL_D] == pytest.approx(ex["roll_d"], abs=1e-12)
    assert mem[M_PITCH_D] == pytest.approx(ex["pitch_d"], abs=1e-12)
    np.testing.assert_allclose(mem[M_TORQUE:M_TORQUE + 3], ex["torque"], rtol=1e-12)
    # outer integrals over the position interval dt * pos_every, inner over dt
    np.testing.assert_allclose(mem[M_INT:M_INT + 3], ex["ev_out"] * DT * POS_EVERY, rtol=1e-12)
    np.testing.assert_allclose(mem[M_INT + 3:M_INT + 6], ex["ev_in"] * DT, rtol=1e-12)
    rotor_n = MIXER @ np.concatenate(([ex["thrust"]], ex["torque"]))
    expected_u = np.clip(rotor_n / F_MAX, 0.0, 1.0)
    assert np.any((expected_u > 0.9) & (expected_u < 1.0))  # the upper clip is exercised
    np.testing.assert_allclose(u, expected_u, rtol=1e-12)


def test_outer_loop_holds_between_its_ticks_and_integrates_on_its_own():
    """Tick 1 runs the inner loops only (with the integral of tick 0); tick 2 runs both,
    the outer ones now with their integral of e_v over one position interval."""
    mem = np.zeros(M_SIZE)
    step(0, mem)
    ex = expected_tick0()
    held = mem[M_THRUST], mem[M_ROLL_D], mem[M_PITCH_D]
    step(1, mem)
    assert (mem[M_THRUST], mem[M_ROLL_D], mem[M_PITCH_D]) == held
    np.testing.assert_allclose(mem[M_INT:M_INT + 3], ex["ev_out"] * DT * POS_EVERY, rtol=1e-12)
    for i in range(3):
        tau, _ = law(GAINS[3 + i], ex["e_att"][i], ex["rates"][i], ex["ev_in"][i] * DT)
        assert mem[M_TORQUE + i] == pytest.approx(tau, rel=1e-12)
    np.testing.assert_allclose(mem[M_INT + 3:M_INT + 6], 2 * ex["ev_in"] * DT, rtol=1e-12)
    step(2, mem)
    e_pos = REF_POS - POS
    force = np.array([law(GAINS[i], e_pos[i], VEL[i], ex["ev_out"][i] * DT * POS_EVERY)[0]
                      for i in range(3)])
    _, _, thrust = attitude_for_force(force - [0.0, 0.0, MASS * GRAVITY], REF_YAW)
    assert mem[M_THRUST] == pytest.approx(thrust, rel=1e-12)
    np.testing.assert_allclose(mem[M_INT:M_INT + 3], 2 * ex["ev_out"] * DT * POS_EVERY,
                               rtol=1e-12)


def test_velocity_feedforward_only_when_asked():
    """The reference velocity enters e_v = k_p1 e + r' - y' only with the option on."""
    e_pos = REF_POS - POS
    mem = np.zeros(M_SIZE)
    step(0, mem, ControllerOptions(velocity_feedforward=True))
    ev = np.array([GAINS[i, 0] * e_pos[i] + REF_VEL[i] - VEL[i] for i in range(3)])
    np.testing.assert_allclose(mem[M_INT:M_INT + 3], ev * DT * POS_EVERY, rtol=1e-12)
    off = np.zeros(M_SIZE)
    step(0, off)
    np.testing.assert_allclose(off[M_INT:M_INT + 3], expected_tick0()["ev_out"] * DT * POS_EVERY,
                               rtol=1e-12)


def test_thrust_and_per_axis_torque_limits():
    ex = expected_tick0()
    limits = (10.0, 0.5 * abs(ex["torque"][1]), 10.0)  # only pitch is over its limit
    mem = np.zeros(M_SIZE)
    step(0, mem, ControllerOptions(max_thrust_n=0.5 * ex["thrust"], max_torque_nm=limits))
    assert mem[M_THRUST] == pytest.approx(0.5 * ex["thrust"], rel=1e-12)
    expected = np.clip(ex["torque"], -np.array(limits), limits)
    np.testing.assert_allclose(mem[M_TORQUE:M_TORQUE + 3], expected, rtol=1e-12)
    assert abs(mem[M_TORQUE + 1]) == pytest.approx(limits[1])
    assert mem[M_TORQUE] == pytest.approx(ex["torque"][0], rel=1e-12)


def test_level_and_still_the_euler_rates_are_the_body_rates_and_hover_is_balanced():
    """At hover with no error the law asks exactly m g and no torque."""
    meas = np.concatenate((REF_POS, np.zeros(3), quat_wxyz(0.0, 0.0, REF_YAW), np.zeros(3)))
    mem = np.zeros(M_SIZE)
    u = step(0, mem, meas=meas, ref=np.concatenate((REF_POS, np.zeros(3), [REF_YAW])))
    assert mem[M_THRUST] == pytest.approx(MASS * GRAVITY, rel=1e-12)
    np.testing.assert_allclose(mem[M_TORQUE:M_TORQUE + 3], 0.0, atol=1e-12)
    np.testing.assert_allclose(u, MASS * GRAVITY / 4 / F_MAX, rtol=1e-9)


# ---------------------------------------------------------------- the tilt clamp
@pytest.mark.parametrize("fx, fy, yaw", [(10.0, -4.0, 0.0), (-3.0, 7.0, 0.8), (2.0, 2.5, -2.5)])
def test_tilt_clamp_leans_exactly_to_the_limit_towards_the_force(fx, fy, yaw):
    """A force tilted beyond the limit: the thrust axis is at the limit (not level), in the
    force's horizontal direction, and the thrust is the force's part along that axis."""
    fz, limit = -5.0, math.radians(30.0)
    thrust, roll, pitch = force_to_attitude(fx, fy, fz, yaw, 0.0, 0.0, 1.0, False, limit)
    up = Rotation.from_euler("ZYX", [yaw, pitch, roll]).apply([0.0, 0.0, -1.0])  # -body z
    assert math.acos(-up[2]) == pytest.approx(limit, abs=1e-12)
    assert math.atan2(up[1], up[0]) == pytest.approx(math.atan2(fy, fx), abs=1e-12)
    assert thrust == pytest.approx(float(np.dot([fx, fy, fz], up)), rel=1e-12)
    assert thrust < math.sqrt(fx * fx + fy * fy + fz * fz)


def test_tilt_within_the_limit_is_untouched():
    thrust, roll, pitch = force_to_attitude(1.0, -0.5, -10.0, 0.3, 0.0, 0.0, 1.0, False,
                                            math.radians(30.0))
    r, p, t = attitude_for_force(np.array([1.0, -0.5, -10.0]), 0.3)
    assert (thrust, roll, pitch) == (pytest.approx(t), pytest.approx(r), pytest.approx(p))

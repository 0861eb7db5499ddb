"""Attitude conventions against scipy.spatial.transform and kinematic identities."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sim.rotations import (
    euler321_rates,
    euler321_to_quat,
    quat_to_rotation,
    rotation_to_euler321,
    wrap_pi,
)

angle = st.floats(-math.pi, math.pi)
pitch = st.floats(-1.45, 1.45)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_euler_quaternion_matrix_match_scipy(roll, p, yaw):
    q = euler321_to_quat(roll, p, yaw)
    ref = Rotation.from_euler("ZYX", [yaw, p, roll])  # intrinsic z-y-x = 3-2-1
    np.testing.assert_allclose(np.array(quat_to_rotation(*q)).reshape(3, 3), ref.as_matrix(),
                               atol=1e-12)
    np.testing.assert_allclose(abs(np.dot(q, np.roll(ref.as_quat(), 1))), 1.0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_euler_round_trip(roll, p, yaw):
    r = quat_to_rotation(*euler321_to_quat(roll, p, yaw))
    got = rotation_to_euler321(r[0], r[3], r[6], r[7], r[8])
    np.testing.assert_allclose([wrap_pi(g - w) for g, w in zip(got, (roll, p, yaw))], 0.0,
                               atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(angle, pitch, angle, st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_euler_rates_match_finite_difference(roll, p, yaw, omega):
    """Theta' = S(Theta) w: rotate by a small body rotation and difference the angles."""
    dt = 1e-6
    r0 = Rotation.from_euler("ZYX", [yaw, p, roll])
    r1 = r0 * Rotation.from_rotvec(np.array(omega) * dt)  # body-frame rate
    e0 = np.array([roll, p, yaw])
    y1, p1, ro1 = r1.as_euler("ZYX")
    diff = np.array([wrap_pi(v) for v in (np.array([ro1, p1, y1]) - e0)]) / dt
    np.testing.assert_allclose(euler321_rates(roll, p, *omega), diff, rtol=1e-4, atol=1e-4)


def test_quat_to_rotation_normalizes():
    r = np.array(quat_to_rotation(2.0, 0.0, 0.0, 0.0)).reshape(3, 3)
    np.testing.assert_allclose(r, np.eye(3), atol=1e-15)

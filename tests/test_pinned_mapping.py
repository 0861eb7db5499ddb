"""The PX4 mapping pinned by closed forms on asymmetric gains (x != y, roll != pitch != yaw).

Closed forms (rcac_companion/px4_mapping.py docstring, reference/px4.md section 3): per
loop, P = k_p2 / unit, K the larger root of k_p2 K^2 - (k_p1 (1 + k_p2) + k_i) K + k_i k_p1,
I = k_i k_p1 / K / unit; the unit is the mass outside, and inside the torque per normalized
unit, 2 L F_max for roll and pitch and 4 c_m F_max for yaw on a square X (px4.md section 2;
L the hub distance, F_max one rotor's full thrust); x and y by the mean of the two physical
gains.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.errors import RcacError
from rcac_companion.transfer.px4_mapping import (
    Mapping,
    gains_to_px4,
    px4_to_gains,
    read_qgc_params,
    write_qgc_params,
)
from sim.px4_parameters import PX4_PARAMETERS
from sim.vehicles import X500

# every row different: x, y, z, roll, pitch, yaw [k_p1, k_p2, k_i]
GAINS = np.array([[0.8, 3.0, 0.30], [1.2, 4.0, 0.50], [1.0, 9.0, 2.00],
                  [2.0, 0.60, 0.80], [1.5, 0.45, 0.50], [1.8, 0.30, 0.10]])
HUB_M, K_THRUST, W_MAX, C_M = 0.174, 8.549e-6, 1000.0, 0.016  # x500, vehicles.md
F_MAX = K_THRUST * W_MAX ** 2
TAU_RP = 2 * math.hypot(HUB_M, HUB_M) * F_MAX
TAU_YAW = 4 * C_M * F_MAX
NAMES = {"xy": ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC"),
         "z": ("MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC"),
         "roll": ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I"),
         "pitch": ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I"),
         "yaw": ("MC_YAW_P", "MC_YAWRATE_P", "MC_YAWRATE_I")}


def matched(kp1, kp2, ki, unit):
    s = kp1 * (1.0 + kp2) + ki
    k = (s + math.sqrt(s * s - 4.0 * kp2 * ki * kp1)) / (2.0 * kp2)
    return k, kp2 / unit, ki * kp1 / k / unit


def expected(gains=GAINS):
    m = X500.mass_kg
    rows = {"xy": 0.5 * (gains[0] + gains[1]), "z": gains[2], "roll": gains[3],
            "pitch": gains[4], "yaw": gains[5]}
    units = {"xy": m, "z": m, "roll": TAU_RP, "pitch": TAU_RP, "yaw": TAU_YAW}
    out = {}
    for loop, row in rows.items():
        for name, value in zip(NAMES[loop], matched(*row, units[loop])):
            out[name] = value
    return out


def test_torque_per_unit_is_the_square_x_closed_form():
    roll, pitch, yaw = X500.rotors.torque_per_unit_nm()
    assert (roll, pitch, yaw) == (pytest.approx(TAU_RP, rel=1e-12), pytest.approx(TAU_RP),
                                  pytest.approx(TAU_YAW, rel=1e-12))


def test_matched_mapping_of_asymmetric_gains_is_the_closed_form():
    raw = gains_to_px4(GAINS, X500, clamp=True).unclamped
    for name, value in expected().items():
        assert np.isfinite(raw[name])
        assert raw[name] == pytest.approx(value, rel=1e-12), name
    # the fixture tells roll from pitch: a swap moves these by more than 5 %
    assert raw["MC_ROLL_P"] != pytest.approx(raw["MC_PITCH_P"], rel=0.05)
    assert raw["MC_ROLLRATE_I"] != pytest.approx(raw["MC_PITCHRATE_I"], rel=0.05)


def test_exported_params_file_names_roll_and_pitch_right(tmp_path):
    """Gains with roll != pitch, through the mapping into a .params file and back by name."""
    mapped = gains_to_px4(GAINS, X500, clamp=True)
    path = tmp_path / "x500.params"
    write_qgc_params(mapped.values, path, "x500")
    back = read_qgc_params(path)
    ex = expected()
    for name in ("MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_P", "MC_PITCHRATE_P", "MC_ROLLRATE_I",
                 "MC_PITCHRATE_I"):
        if name not in mapped.clamped:
            assert back[name] == pytest.approx(ex[name], rel=1e-6), name  # float32
    assert back["MC_ROLLRATE_P"] > back["MC_PITCHRATE_P"]  # roll k_p2 0.60 > pitch 0.45


def test_x_y_mean_policy_is_the_mean_and_x_y_policies_are_themselves():
    ex = expected()
    for policy, row in (("mean", 0.5 * (GAINS[0] + GAINS[1])), ("x", GAINS[0]), ("y", GAINS[1])):
        raw = gains_to_px4(GAINS, X500, xy_policy=policy, clamp=True).unclamped
        k, p, i = matched(*row, X500.mass_kg)
        assert (raw["MPC_XY_P"], raw["MPC_XY_VEL_P_ACC"], raw["MPC_XY_VEL_I_ACC"]) == (
            pytest.approx(k, rel=1e-12), pytest.approx(p, rel=1e-12), pytest.approx(i, rel=1e-12))
    assert gains_to_px4(GAINS, X500, clamp=True).unclamped["MPC_XY_P"] == pytest.approx(
        ex["MPC_XY_P"])


def test_matched_keeps_the_larger_root():
    """Both roots satisfy P K + I = s and I K = k_i k_p1; the mapping takes the larger,
    above the roots' mean s / (2 k_p2)."""
    kp1, kp2, ki = GAINS[3]
    s = kp1 * (1 + kp2) + ki
    raw = gains_to_px4(GAINS, X500, clamp=True).unclamped
    assert raw["MC_ROLL_P"] * kp2 > s / 2


def test_structure_aware_and_one_to_one_closed_forms():
    m = X500.mass_kg
    sa = gains_to_px4(GAINS, X500, Mapping.STRUCTURE_AWARE, clamp=True).unclamped
    kp1, kp2, ki = GAINS[2]
    assert sa["MPC_Z_P"] == pytest.approx(kp1 * (1 + kp2) / kp2, rel=1e-12)
    assert sa["MPC_Z_VEL_I_ACC"] == pytest.approx(ki / m, rel=1e-12)
    one = gains_to_px4(GAINS, X500, Mapping.ONE_TO_ONE, clamp=True).unclamped
    assert one["MC_PITCH_P"] == GAINS[4, 0]
    assert one["MC_PITCHRATE_I"] == pytest.approx(GAINS[4, 2] / TAU_RP, rel=1e-12)
    back = px4_to_gains(sa, X500, Mapping.STRUCTURE_AWARE)
    np.testing.assert_allclose(back[2:], GAINS[2:], rtol=1e-12)


def test_zero_k_p2_is_refused_naming_the_loop():
    g = GAINS.copy()
    g[4, 1] = 0.0
    with pytest.raises(RcacError, match="pitch: the matched mapping needs k_p2 > 0, got 0"):
        gains_to_px4(g, X500)


def test_clamping_k_rescales_p_and_i_so_stiffness_and_integral_stay():
    """MPC_XY_P above its maximum 2: K -> 2, P and I x (K / 2), so P K and I K are kept."""
    g = GAINS.copy()
    m = X500.mass_kg
    g[0] = g[1] = [2.0, 1.3 * m, 0.05]  # K about 2.7, P 1.3: P x 1.37 still below 5
    mapped = gains_to_px4(g, X500, clamp=True)
    raw, val = mapped.unclamped, mapped.values
    k, p, i = (raw[n] for n in NAMES["xy"])
    assert k > PX4_PARAMETERS["MPC_XY_P"].maximum and PX4_PARAMETERS["MPC_XY_VEL_P_ACC"].in_range(p)
    assert val["MPC_XY_P"] == PX4_PARAMETERS["MPC_XY_P"].maximum
    assert val["MPC_XY_VEL_P_ACC"] == pytest.approx(p * k / 2.0, rel=1e-12)
    assert val["MPC_XY_VEL_I_ACC"] == pytest.approx(i * k / 2.0, rel=1e-12)
    assert val["MPC_XY_VEL_P_ACC"] * val["MPC_XY_P"] == pytest.approx(p * k, rel=1e-12)
    assert val["MPC_XY_VEL_I_ACC"] * val["MPC_XY_P"] == pytest.approx(i * k, rel=1e-12)
    assert {"MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC"} <= set(mapped.clamped)

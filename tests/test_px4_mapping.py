"""Physical gains <-> PX4 parameters."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcac_companion.errors import RcacError
from rcac_companion.transfer.px4_mapping import (
    Mapping,
    ParameterRangeError,
    gains_to_px4,
    px4_physical,
    px4_to_gains,
    read_qgc_params,
    write_qgc_params,
)
from sim.px4_parameters import px4_defaults
from sim.vehicles import PAPER, X500

DEFAULTS = px4_defaults()
MAPPED = ("MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
          "MPC_Z_VEL_I_ACC", "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P",
          "MC_PITCHRATE_P", "MC_YAWRATE_P", "MC_ROLLRATE_I", "MC_PITCHRATE_I", "MC_YAWRATE_I")


def test_px4_defaults_in_physical_units_match_reference_figures():
    """reference/px4.md: for m = 1.56 kg, XY velocity P 2.81 N s/m, I 0.62 N/m; Z P 6.24,
    I 3.12."""
    phys = px4_physical(DEFAULTS, PAPER)
    assert phys["MPC_XY_VEL_P_ACC"] == pytest.approx(2.81, abs=0.005)
    assert phys["MPC_XY_VEL_I_ACC"] == pytest.approx(0.62, abs=0.005)
    assert phys["MPC_Z_VEL_P_ACC"] == pytest.approx(6.24, abs=0.005)
    assert phys["MPC_Z_VEL_I_ACC"] == pytest.approx(3.12, abs=0.005)
    t_roll = X500.rotors.torque_per_unit_nm()[0]
    assert px4_physical(DEFAULTS, X500)["MC_ROLLRATE_P"] == pytest.approx(0.15 * t_roll)


# PX4 values inside the ranges that the learned law can also express in every mapping:
# defaults with smaller integrators (the matched inverse needs (P K + I)^2 >= 4 (1 + P) I K).
REPRESENTABLE = DEFAULTS | {"MPC_Z_VEL_I_ACC": 1.5, "MC_ROLLRATE_I": 0.05,
                            "MC_PITCHRATE_I": 0.05, "MC_YAWRATE_I": 0.01}


@pytest.mark.parametrize("mapping", list(Mapping))
@pytest.mark.parametrize("vehicle", [X500, PAPER])
def test_px4_to_physical_to_px4_is_the_identity(mapping, vehicle):
    gains = px4_to_gains(REPRESENTABLE, vehicle, mapping)
    back = gains_to_px4(gains, vehicle, mapping)
    for name in MAPPED:
        assert back.values[name] == pytest.approx(REPRESENTABLE[name], rel=1e-9), name
    assert back.clamped == ()
    assert all(back.values[k] == 1.0 for k in ("MC_ROLLRATE_K", "MC_PITCHRATE_K", "MC_YAWRATE_K"))


@pytest.mark.parametrize("mapping", list(Mapping))
def test_physical_to_px4_to_physical_is_the_identity_where_representable(mapping):
    gains = px4_to_gains(REPRESENTABLE, X500, mapping)
    np.testing.assert_allclose(px4_to_gains(gains_to_px4(gains, X500, mapping).values, X500,
                                            mapping), gains, rtol=1e-9)


def test_px4_default_rate_loops_have_no_matched_equivalent():
    with pytest.raises(RcacError, match="roll: PX4.s .* has no matched equivalent"):
        px4_to_gains(DEFAULTS, X500, Mapping.MATCHED)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, 3.0), st.floats(0.05, 3.0), st.floats(0.0, 0.5))
def test_matched_mapping_reproduces_the_law_coefficients(kp1, kp2, ki):
    """Stiffness P K + I, damping P, integral I K equal the law's k_p1 (1 + k_p2) + k_i,
    k_p2 and k_i k_p1 (physical units, before PX4's ranges)."""
    g = np.tile([kp1, kp2, ki], (6, 1))
    raw = gains_to_px4(g, X500, Mapping.MATCHED, clamp=True).unclamped
    m = X500.mass_kg
    k, p, i = raw["MPC_XY_P"], m * raw["MPC_XY_VEL_P_ACC"], m * raw["MPC_XY_VEL_I_ACC"]
    assert p == pytest.approx(kp2)
    assert p * k + i == pytest.approx(kp1 * (1 + kp2) + ki, rel=1e-9)
    assert i * k == pytest.approx(ki * kp1, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("axis", ["ROLL", "PITCH", "YAW"])
def test_rate_controller_gain_k_is_honoured_on_every_axis(axis):
    values = REPRESENTABLE | {f"MC_{axis}RATE_K": 2.0}
    phys, base = px4_physical(values, X500), px4_physical(REPRESENTABLE, X500)
    assert phys[f"MC_{axis}RATE_P"] == pytest.approx(2 * base[f"MC_{axis}RATE_P"])
    assert phys[f"MC_{axis}RATE_I"] == pytest.approx(2 * base[f"MC_{axis}RATE_I"])
    back = gains_to_px4(px4_to_gains(values, X500), X500).values  # K folded into P and I
    assert back[f"MC_{axis}RATE_P"] == pytest.approx(2 * REPRESENTABLE[f"MC_{axis}RATE_P"])


def test_structure_aware_keeps_stiffness_and_damping():
    g = np.tile([0.8, 1.5, 0.1], (6, 1))
    raw = gains_to_px4(g, PAPER, Mapping.STRUCTURE_AWARE, clamp=True).unclamped
    m = PAPER.mass_kg
    assert m * raw["MPC_XY_VEL_P_ACC"] * raw["MPC_XY_P"] == pytest.approx(0.8 * 2.5)
    one = gains_to_px4(g, PAPER, Mapping.ONE_TO_ONE, clamp=True).unclamped
    assert one["MPC_XY_P"] == pytest.approx(0.8)


def test_out_of_range_values_are_refused_with_each_one_named():
    g = np.tile([0.8, 0.5, 0.01], (6, 1))  # k_p2 / m = 0.24 < MPC_XY_VEL_P_ACC min 1.2
    with pytest.raises(ParameterRangeError, match=r"MPC_XY_VEL_P_ACC = 0\.24.* outside \[1\.2"):
        gains_to_px4(g, X500)


def test_clamping_is_compensated_and_reported():
    g = np.tile([0.8, 0.5, 0.01], (6, 1))
    mapped = gains_to_px4(g, X500, clamp=True)
    raw, val = mapped.unclamped, mapped.values
    assert val["MPC_XY_VEL_P_ACC"] == 1.2
    # stiffness and integral coefficients kept where the pair allows it
    assert val["MPC_XY_VEL_P_ACC"] * val["MPC_XY_P"] == pytest.approx(
        raw["MPC_XY_VEL_P_ACC"] * raw["MPC_XY_P"])
    assert val["MPC_XY_VEL_I_ACC"] * val["MPC_XY_P"] == pytest.approx(
        raw["MPC_XY_VEL_I_ACC"] * raw["MPC_XY_P"])
    report = "\n".join(mapped.report())
    assert "CLAMPED MPC_XY_VEL_P_ACC" in report and "to keep the stiffness" in report
    assert "MPC_XY_VEL_P_ACC" in mapped.clamped
    from sim.px4_parameters import PX4_PARAMETERS

    assert all(PX4_PARAMETERS[n].in_range(x) for n, x in val.items())


def test_xy_policy_and_discarded_difference():
    g = np.tile([0.8, 1.5, 0.1], (6, 1))
    g[1] = [1.0, 1.5, 0.1]
    mapped = gains_to_px4(g, PAPER, xy_policy="mean", clamp=True)
    assert mapped.xy_discarded["k_p1"] == pytest.approx(0.2 / 0.9)
    assert mapped.xy_discarded["k_p2"] == 0.0
    assert any("22.2% difference discarded" in line for line in mapped.report())
    x_only = gains_to_px4(g, PAPER, xy_policy="x", clamp=True).unclamped
    assert x_only["MPC_XY_P"] == pytest.approx(gains_to_px4(
        np.tile([0.8, 1.5, 0.1], (6, 1)), PAPER, clamp=True).unclamped["MPC_XY_P"])
    with pytest.raises(RcacError, match="unknown x/y policy 'max'"):
        gains_to_px4(g, PAPER, xy_policy="max")


def test_bad_gains_are_refused():
    g = np.tile([0.8, 1.5, 0.1], (6, 1))
    g[3, 1] = math.nan
    with pytest.raises(RcacError, match="finite"):
        gains_to_px4(g, X500)
    g[3, 1] = -0.1
    with pytest.raises(RcacError, match="roll: the matched mapping needs k_p2 > 0"):
        gains_to_px4(g, X500)


def test_qgc_params_file_round_trip(tmp_path):
    values = gains_to_px4(px4_to_gains(REPRESENTABLE, X500), X500).values
    path = tmp_path / "x.params"
    write_qgc_params(values, path, "x500", "test")
    text = path.read_text()
    assert text.startswith("# Onboard parameters for Vehicle 1")
    line = next(ln for ln in text.splitlines() if "\tMPC_XY_P\t" in ln)
    assert line.split("\t")[0:2] == ["1", "1"] and line.endswith("\t9")  # REAL32
    back = read_qgc_params(path)
    assert set(back) == set(values)
    for name, value in values.items():
        assert back[name] == float(np.float32(value))

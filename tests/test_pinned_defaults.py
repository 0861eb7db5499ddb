"""PX4 v1.15 defaults and the x500 profile pinned to their published sources, not to the code.

The PX4 table below is PX4 v1.15's published defaults of the 38 control parameters (the
mc_pos_control, mc_att_control and mc_rate_control parameter files of the v1.15 release;
reference/px4.md section 1). Where ``../shared/data/px4-sitl/params_v1.15.2_sihquadx.tsv`` (a
parameter list read from real PX4 v1.15.2 SITL over MAVLink) is present, the table itself is
checked against it; without it, the table alone still catches a changed default.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.px4_parameters import CONTROL_PARAMETERS, PX4_PARAMETERS
from sim.vehicles import X500

SHARED = Path(__file__).resolve().parents[2] / "shared"
PX4_TSV = SHARED / "data" / "px4-sitl" / "params_v1.15.2_sihquadx.tsv"
VEHICLES_MD = SHARED / "reference" / "vehicles.md"

PX4_V115_DEFAULTS = {
    # mc_pos_control
    "MPC_XY_P": 0.95, "MPC_Z_P": 1.0, "MPC_XY_VEL_P_ACC": 1.8, "MPC_Z_VEL_P_ACC": 4.0,
    "MPC_XY_VEL_I_ACC": 0.4, "MPC_Z_VEL_I_ACC": 2.0, "MPC_XY_VEL_D_ACC": 0.2,
    "MPC_Z_VEL_D_ACC": 0.0, "MPC_THR_HOVER": 0.5, "MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0,
    "MPC_THR_XY_MARG": 0.3, "MPC_TILTMAX_AIR": 45.0, "MPC_XY_VEL_MAX": 12.0,
    "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
    # mc_att_control
    "MC_ROLL_P": 6.5, "MC_PITCH_P": 6.5, "MC_YAW_P": 2.8, "MC_YAW_WEIGHT": 0.4,
    "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
    # mc_rate_control
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_ROLLRATE_K": 1.0,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
    "MC_PITCHRATE_K": 1.0, "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0,
    "MC_YAWRATE_K": 1.0, "MC_RR_INT_LIM": 0.3, "MC_PR_INT_LIM": 0.3, "MC_YR_INT_LIM": 0.3,
}


def test_the_published_table_covers_every_control_parameter():
    assert sorted(PX4_V115_DEFAULTS) == sorted(CONTROL_PARAMETERS)
    assert len(PX4_V115_DEFAULTS) == 38


@pytest.mark.parametrize("name", sorted(PX4_V115_DEFAULTS))
def test_control_default_is_px4_v115s(name):
    """Each default exactly as published (float32 on the wire is checked below)."""
    assert PX4_PARAMETERS[name].default == PX4_V115_DEFAULTS[name], name


def test_published_table_agrees_with_real_px4_v1152_sitl():
    if not PX4_TSV.is_file():
        pytest.skip(f"{PX4_TSV} not present (../shared is beside the checkout only on the "
                    "developers' machines); the published table above is used alone")
    values = {}
    for line in PX4_TSV.read_text().splitlines():
        if line.startswith(("#", "name\t")):
            continue
        name, _, value, _ = line.split("\t")
        values[name] = float(value)
    for name, default in PX4_V115_DEFAULTS.items():
        # PX4 stores REAL32: 0.95 reads back as 0.949999988
        assert values[name] == pytest.approx(default, rel=1e-6, abs=1e-9), name


# PX4-gazebo-models x500 (model.sdf) and airframe 4001_gz_x500, as reference/vehicles.md
# ("Airframes", "Actuators") gives them; (row of that table, text of the x500 column).
X500_PUBLISHED = {
    "mass_kg": (2.064, "mass", "2.064 kg"),
    "inertia_kg_m2": ((0.0217, 0.0217, 0.040), "inertia diag", "0.0217, 0.0217, 0.040"),
    "thrust_coefficient": (8.549e-6, "thrust constant", "8.549e-6"),
    "moment_ratio_m": (0.016, "rotor torque/thrust ratio", "0.016 m"),
    "speed_max_rad_s": (1000.0, "max rotor speed", "1000 rad/s"),
    "time_constant_up_s": (0.0125, "motor time constant", "12.5 ms up"),
    "time_constant_down_s": (0.025, "motor time constant", "25 ms down"),
    "hub_m": (0.174, "rotor positions", "(+-0.174, +-0.174) m"),
}
X500_IDLE_RAD_S = 150.0  # vehicles.md "Actuators": PX4 SITL maps u to w = 150 + 850 u rad/s


def _vehicles_md_x500_column() -> dict[str, str]:
    rows = {}
    for line in VEHICLES_MD.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] and not set(cells[0]) <= {"-"}:
            rows[cells[0]] = cells[3]
    return rows


def test_x500_published_numbers_are_vehicles_md():
    if not VEHICLES_MD.is_file():
        pytest.skip(f"{VEHICLES_MD} not present; the published numbers above are used alone")
    column = _vehicles_md_x500_column()
    for key, (_, row, text) in X500_PUBLISHED.items():
        assert text in column[row], (key, row, column.get(row))
    assert "w = 150 + 850 u rad/s" in VEHICLES_MD.read_text()


def test_x500_profile_is_the_published_model():
    r = X500.rotors
    assert X500.mass_kg == X500_PUBLISHED["mass_kg"][0]
    assert tuple(X500.inertia_kg_m2) == X500_PUBLISHED["inertia_kg_m2"][0]
    assert r.thrust_coefficient == X500_PUBLISHED["thrust_coefficient"][0]
    assert r.moment_ratio_m == X500_PUBLISHED["moment_ratio_m"][0]
    assert r.speed_max_rad_s == X500_PUBLISHED["speed_max_rad_s"][0]
    assert r.speed_min_rad_s == X500_IDLE_RAD_S
    assert r.time_constant_up_s == X500_PUBLISHED["time_constant_up_s"][0]
    assert r.time_constant_down_s == X500_PUBLISHED["time_constant_down_s"][0]
    hub = X500_PUBLISHED["hub_m"][0]
    assert sorted(map(tuple, r.positions_m)) == sorted(
        [(hub, hub), (-hub, -hub), (hub, -hub), (-hub, hub)])
    # vehicles.md: 8.55 N per rotor, 34.2 N total; hover fraction m g / T_max = 0.59
    assert r.max_thrust_per_rotor_n == pytest.approx(8.549, abs=0.005)
    assert X500.hover_thrust_fraction == pytest.approx(0.592, abs=0.001)
    assert X500.px4_airframe["MPC_THR_HOVER"] == 0.60  # airframe 4001_gz_x500


"""Vehicle files: the built-ins as files, round trips, one-line validation errors, the
``sih-quadx`` profile against ``../shared/data/px4-sitl/sih_vehicle.md``, PX4's allocation
(mixer and torque per unit), and the plant terms SIH needs (linear thrust, angular damping)."""

import copy
import dataclasses
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from rcac_companion.cli import main
from rcac_companion.cli.common import vehicle_profile
from rcac_companion.errors import RcacError
from sim.target_plant import (
    P_DANG,
    P_K,
    P_MODEL,
    P_WMAX,
    P_WMIN,
    THRUST_LINEAR,
    THRUST_QUADRATIC,
    hover_state,
    plant_derivative,
    plant_parameters,
    plant_step,
    rotor_command,
    rotor_wrench,
)
from sim.vehicle_files import (
    BUILTIN_NAMES,
    PROFILES_DIR,
    load_vehicle,
    vehicle_to_toml,
    write_vehicle,
)
from sim.vehicle_profile import Allocation, Drag, Rotors, VehicleError, VehicleProfile
from sim.vehicles import PAPER, SIH_QUADX, VEHICLES, X500, get_vehicle

SIH_MD = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl" / "sih_vehicle.md"
CALM = np.zeros(3)
QUAD_X = (1, 1, -1, -1)

# The built-in profiles exactly as sim/vehicles.py defined them in code before they became
# files: validate results are pinned on these numbers.
PAPER_AS_CODE = VehicleProfile(
    name="paper",
    mass_kg=1.56,
    inertia_kg_m2=(0.03, 0.03, 0.05),
    source="Mirtaba et al., arXiv 2410.03815, source 12-dof model (close to the classic PX4 "
    "Iris); rotors, motors and drag for the target plant from the classic Iris "
    "(gazebo-classic): k 5.84e-6, c_m 0.06 m, 1100 rad/s, hubs at (+-0.13, 0.20-0.22) m",
    rotors=Rotors(((0.13, 0.22), (-0.13, -0.20), (0.13, -0.22), (-0.13, 0.20)), QUAD_X,
                  5.84e-6, 0.06, 150.0, 1100.0, 0.0125, 0.025),
    drag=Drag(linear_n_per_m_s=(0.25, 0.25, 0.1), quadratic_n_per_m2_s2=(0.03, 0.03, 0.05)),
    px4_airframe={"MPC_THR_HOVER": 0.54, "SYS_AUTOSTART": 10016},
)
X500_AS_CODE = VehicleProfile(
    name="x500",
    mass_kg=2.064,
    inertia_kg_m2=(0.0217, 0.0217, 0.040),
    source="PX4-gazebo-models x500: 2.0 kg body + 4 x 0.016 kg rotors, hubs (+-0.174, "
    "+-0.174) m, k 8.549e-6, c_m 0.016 m, 1000 rad/s, motor lag 12.5 ms up / 25 ms down; "
    "airframe 4001_gz_x500 (MPC_THR_HOVER 0.60). Drag: rotor drag 8.06e-5 x 4 rotors x "
    "~770 rad/s at hover ~ 0.25 N/(m/s); parasitic 0.03 N/(m/s)^2 (our estimate)",
    rotors=Rotors(((0.174, 0.174), (-0.174, -0.174), (0.174, -0.174), (-0.174, 0.174)), QUAD_X,
                  8.549e-6, 0.016, 150.0, 1000.0, 0.0125, 0.025),
    drag=Drag(linear_n_per_m_s=(0.25, 0.25, 0.1), quadratic_n_per_m2_s2=(0.03, 0.03, 0.05)),
    px4_airframe={"MPC_THR_HOVER": 0.60, "SYS_AUTOSTART": 4001},
)


# ---------------------------------------------------------------- built-ins and round trips

@pytest.mark.parametrize("loaded, as_code", [(PAPER, PAPER_AS_CODE), (X500, X500_AS_CODE)])
def test_builtin_files_give_exactly_the_profiles_that_were_code(loaded, as_code):
    assert loaded == as_code
    assert type(loaded.px4_airframe["SYS_AUTOSTART"]) is int
    assert loaded.rotors.thrust_model == "quadratic" and loaded.rotors.allocation is None
    assert loaded.drag.angular_nm_per_rad_s == (0.0, 0.0, 0.0)
    p, xy, d = plant_parameters(loaded)
    r, drag = as_code.rotors, as_code.drag
    old_layout = [as_code.mass_kg, *as_code.inertia_kg_m2, as_code.gravity_m_s2,
                  r.thrust_coefficient, r.moment_ratio_m, r.speed_min_rad_s, r.speed_max_rad_s,
                  r.time_constant_up_s, r.time_constant_down_s, *drag.linear_n_per_m_s,
                  *drag.quadratic_n_per_m2_s2]
    np.testing.assert_array_equal(p[:17], old_layout)
    assert p[P_MODEL] == THRUST_QUADRATIC and np.all(p[P_DANG:P_DANG + 3] == 0.0)
    np.testing.assert_array_equal(xy, r.positions_m)
    np.testing.assert_array_equal(d, r.directions)


def test_every_builtin_is_a_packaged_file_and_named_after_it():
    assert sorted(p.stem for p in PROFILES_DIR.glob("*.toml")) == sorted(BUILTIN_NAMES)
    assert sorted(VEHICLES) == sorted(BUILTIN_NAMES)
    for name in BUILTIN_NAMES:
        assert get_vehicle(name) is VEHICLES[name]
        assert load_vehicle(PROFILES_DIR / f"{name}.toml") == VEHICLES[name]
    assert SIH_QUADX is VEHICLES["sih-quadx"]


def _variants():
    """Profiles that exercise every optional part of the format."""
    rigid = VehicleProfile("rigid", 1.2, (0.01, 0.02, 0.03), 9.8, "a rigid body only")
    r = SIH_QUADX.rotors
    no_ct = VehicleProfile(
        "no-ct", 1.0, (0.025, 0.025, 0.03),
        rotors=Rotors(r.positions_m, r.directions, None, 0.02, None, None, 0.05, 0.04,
                      thrust_model="linear", thrust_max_n=5.0,
                      allocation=Allocation(((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0),
                                             (-1.0, 1.0)), (0.05, 0.05, -0.05, -0.05))),
        drag=Drag(angular_nm_per_rad_s=(0.01, 0.02, 0.03)))
    return [PAPER, X500, SIH_QUADX, rigid, no_ct]


@pytest.mark.parametrize("vehicle", _variants(), ids=lambda v: v.name)
def test_write_then_read_gives_the_same_profile(tmp_path, vehicle):
    path = write_vehicle(vehicle, tmp_path / f"{vehicle.name}.toml")
    back = load_vehicle(path)
    assert back == vehicle
    assert vehicle_to_toml(back) == path.read_text(encoding="utf-8")
    assert get_vehicle(path) == vehicle and get_vehicle(str(path)) == vehicle


def test_get_vehicle_names_and_paths(tmp_path, monkeypatch):
    with pytest.raises(VehicleError, match=r"unknown vehicle 'blimp'; known vehicles: paper, "
                       r"sih-quadx, x500, or the path of a vehicle \.toml file"):
        get_vehicle("blimp")
    with pytest.raises(VehicleError, match=r"nope\.toml: no such file"):
        get_vehicle("nope.toml")
    monkeypatch.chdir(tmp_path)
    write_vehicle(SIH_QUADX, tmp_path / "x500")  # a file called like a built-in: the name wins
    assert get_vehicle("x500") is X500
    assert get_vehicle("./x500") == SIH_QUADX


def test_the_cli_takes_a_name_or_a_path(tmp_path, capsys):
    path = write_vehicle(SIH_QUADX, tmp_path / "mine.toml")
    assert vehicle_profile(str(path)) == SIH_QUADX and vehicle_profile("sih-quadx") is SIH_QUADX
    bad = tmp_path / "bad.toml"
    bad.write_text(path.read_text().replace("mass_kg = 1.0", "mass_kg = -1.0"))
    with pytest.raises(RcacError, match=r"bad\.toml: mass_kg: must be positive"):
        vehicle_profile(str(bad))
    out = tmp_path / "g.toml"
    code = main(["learn", "--vehicle", str(bad), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1
    assert err.startswith("rcac-companion: error: ") and "mass_kg: must be positive" in err
    assert not out.exists()


# ---------------------------------------------------------------- validation


def _doc(name="x500"):
    with open(PROFILES_DIR / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def _set(path, value):
    def apply(doc):
        *head, last = path.split(".")
        t = doc
        for k in head:
            t = t.setdefault(k, {})
        if value is _DELETE:
            del t[last]
        else:
            t[last] = value
    return apply


_DELETE = object()
_LINEAR = "sih-quadx"

BAD = [  # (base file, change, what the message must say)
    ("x500", _set("mass_kg", 0.0), "mass_kg: must be positive"),
    ("x500", _set("mass_kg", "heavy"), "mass_kg: expected a number"),
    ("x500", _set("mass_kg", math.inf), "mass_kg: must be finite"),
    ("x500", _set("mass_kg", _DELETE), "missing key 'mass_kg'"),
    ("x500", _set("inertia_kg_m2", [0.1, 0.1]), "inertia_kg_m2: expected 3 numbers"),
    ("x500", _set("inertia_kg_m2", [0.1, -0.1, 0.2]), "inertia_kg_m2: every entry must be posit"),
    ("x500", _set("inertia_kg_m2", [0.1, math.nan, 0.2]), "inertia_kg_m2: expected finite"),
    ("x500", _set("gravity_m_s2", -9.81), "gravity_m_s2: must be positive"),
    ("x500", _set("name", "my frame/2"), "name: 'my frame/2' must be letters"),
    ("x500", _set("name", _DELETE), "missing key 'name'"),
    ("x500", _set("colour", "red"), "unknown key(s) 'colour'"),
    ("x500", _set("rotors", 3), "[rotors]: expected a table"),
    ("x500", _set("rotors.spin", 1), "[rotors]: unknown key(s) 'spin'"),
    ("x500", _set("rotors.directions", [1, 1, -1, 2]), "[rotors]: directions: must be +1 or -1"),
    ("x500", _set("rotors.directions", [1, 1, -1]), "[rotors]: directions: one per rotor"),
    ("x500", _set("rotors.directions", [True, True, False, False]),
     "[rotors]: directions: expected finite numbers"),
    ("x500", _set("rotors.positions_m", [[0.1, 0.1], [0.2]]), "[rotors]: positions_m: expected"),
    ("x500", _set("rotors.positions_m", [[0.1, math.inf]] * 4),
     "[rotors]: positions_m: each entry must be two finite numbers"),
    ("x500", _set("rotors.positions_m", [[0.1, 0.1], [-0.1, -0.1]]),
     "[rotors]: positions_m: need at least 3 rotors"),
    ("x500", _set("rotors.positions_m", [[0.1, 0.0], [-0.1, 0.0], [0.2, 0.0], [-0.2, 0.0]]),
     "[rotors]: positions_m: these rotors cannot produce"),
    ("x500", _set("rotors.thrust_model", "cubic"), "[rotors]: thrust_model: 'cubic' is not one"),
    ("x500", _set("rotors.thrust_coefficient", _DELETE), "missing key 'thrust_coefficient'"),
    ("x500", _set("rotors.thrust_coefficient", 0.0),
     "[rotors]: thrust_coefficient: must be positive"),
    ("x500", _set("rotors.speed_min_rad_s", 2000.0),
     "[rotors]: speed_min_rad_s: need 0 <= speed_min_rad_s < speed_max_rad_s"),
    ("x500", _set("rotors.speed_min_rad_s", -1.0), "[rotors]: speed_min_rad_s: need 0 <="),
    ("x500", _set("rotors.speed_max_rad_s", -5.0), "[rotors]: speed_max_rad_s: must be positive"),
    ("x500", _set("rotors.time_constant_up_s", 0.0),
     "[rotors]: time_constant_up_s: must be positive"),
    ("x500", _set("rotors.moment_ratio_m", _DELETE), "missing key 'moment_ratio_m'"),
    ("x500", _set("rotors.thrust_max_n", 5.0),
     "[rotors]: thrust_max_n: does not apply to thrust_model 'quadratic'"),
    (_LINEAR, _set("rotors.thrust_coefficient", 5e-6),
     "[rotors]: thrust_coefficient: does not apply to thrust_model 'linear'"),
    (_LINEAR, _set("rotors.thrust_max_n", _DELETE), "missing key 'thrust_max_n'"),
    (_LINEAR, _set("rotors.command_min", 1.0), "[rotors]: command_min: must lie in [0, 1)"),
    ("x500", _set("drag.linear_n_per_m_s", [-1.0, 0.0, 0.0]),
     "[drag]: linear_n_per_m_s: need three finite numbers >= 0"),
    ("x500", _set("drag.angular_nm_per_rad_s", [0.1, 0.1]),
     "[drag]: angular_nm_per_rad_s: expected 3 numbers"),
    ("x500", _set("drag.rotational", [0.1, 0.1, 0.1]), "[drag]: unknown key(s) 'rotational'"),
    (_LINEAR, _set("allocation.moment_ratios_m", [0.05, 0.05, -0.05]),
     "[allocation]: moment_ratios_m: one per rotor position"),
    (_LINEAR, _set("allocation.moment_ratios_m", [0.0, 0.0, 0.0, 0.0]),
     "[allocation]: positions_m: with these moment ratios PX4 could not command"),
    (_LINEAR, _set("allocation.thrust_coefficients", [6.5, 6.5, -6.5, 6.5]),
     "[allocation]: thrust_coefficients: every entry must be positive"),
    (_LINEAR, _set("allocation.positions_m", [[1, 1], [-1, -1], [1, -1], [-1, 1], [0, 2]]),
     "[allocation]: moment_ratios_m: one per rotor position: 5 positions"),
    (_LINEAR, _set("rotors", _DELETE), "[allocation]: positions_m: an allocation needs"),
    ("x500", _set("px4_airframe.NOT_A_PARAM", 1.0),
     "[px4_airframe]: NOT_A_PARAM: not a PX4 parameter"),
    ("x500", _set("px4_airframe.MPC_THR_HOVER", 0.95),
     "[px4_airframe]: MPC_THR_HOVER: 0.95 outside PX4's range [0.1, 0.8]"),
    ("x500", _set("px4_airframe.SYS_AUTOSTART", 4001.5),
     "[px4_airframe]: SYS_AUTOSTART: an integer parameter"),
    ("x500", _set("px4_airframe.MPC_THR_HOVER", "0.6"),
     "[px4_airframe]: MPC_THR_HOVER: expected a number"),
]


@pytest.mark.parametrize("base, change, message", BAD, ids=[m for _, _, m in BAD])
def test_every_bad_vehicle_file_is_one_line_naming_the_file_and_the_key(tmp_path, base, change,
                                                                          message):
    doc = copy.deepcopy(_doc(base))
    change(doc)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    with pytest.raises(VehicleError) as info:
        get_vehicle(path)
    text = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in text and text.startswith(str(path)), text
    assert message in text, text


@pytest.mark.parametrize("content, message", [
    (b"name = \"x\"\nmass_kg = \xff\xfe\n", "not a text file in UTF-8"),
    (b"name = \"x\"\n[rotors\n", "not valid TOML"),
])
def test_undecodable_or_malformed_toml_is_one_line(tmp_path, content, message):
    path = tmp_path / "v.toml"
    path.write_bytes(content)
    with pytest.raises(VehicleError, match=re.escape(f"{path}: {message}")) as info:
        load_vehicle(path)
    assert "\n" not in str(info.value)


def test_profiles_built_in_code_are_validated_too():
    r = X500.rotors
    with pytest.raises(VehicleError, match=r"\[rotors\]: directions: must be \+1 or -1"):
        Rotors(r.positions_m, (1, 1, -1, 0), 8.5e-6, 0.016, 150.0, 1000.0, 0.0125, 0.025)
    with pytest.raises(VehicleError, match=r"\[rotors\]: thrust_max_n: must be positive"):
        Rotors(r.positions_m, QUAD_X, None, 0.02, None, None, 0.05, 0.05, thrust_model="linear")
    hexa = tuple((0.25 * math.cos(k * math.pi / 3), 0.25 * math.sin(k * math.pi / 3))
                 for k in range(6))
    with pytest.raises(VehicleError, match=r"\[allocation\]: positions_m: 4 rotors in the "
                       r"allocation, 6 in \[rotors\]"):
        Rotors(hexa, (1, -1, 1, -1, 1, -1), 8.5e-6, 0.016, 150.0, 1000.0, 0.0125, 0.025,
               allocation=SIH_QUADX.rotors.allocation)
    with pytest.raises(VehicleError, match="gravity_m_s2 must be positive"):
        VehicleProfile("g", 1.0, (1.0, 1.0, 1.0), gravity_m_s2=math.nan)


# ---------------------------------------------------------------- sih-quadx vs sih_vehicle.md


def _md_table(text: str) -> dict[str, float]:
    """Numeric rows of the Markdown tables: ``| NAME[, _SUFFIX ...] | v[, v ...] | ...``."""
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not line.startswith("|") or len(cells) < 2:
            continue
        names = [n.strip() for n in re.split(r"[,/]", cells[0])]
        try:
            values = [float(v) for v in re.split(r"[,/]", cells[1])]
        except ValueError:
            continue
        full = []
        for n in names:
            if full and n.startswith("_"):  # CA_ROTOR0_PX, _PY
                n = full[0].rsplit("_", 1)[0] + n
            elif full and n[:1].isdigit():  # CA_ROTOR0_KM, 1_KM
                n = re.sub(r"\d+_\w+$", n, full[0])
            elif full and "_" not in n:  # CA_ROTORi_AX, AY, AZ; MPC_THR_MIN / MAX
                n = full[0].rsplit("_", 1)[0] + "_" + n
            full.append(n)
        if len(values) == 1:
            values = values * len(full)
        out.update(zip(full, values))
    return out


@pytest.fixture(scope="module")
def sih_md():
    if not SIH_MD.exists():
        pytest.skip(f"{SIH_MD} not present: the real PX4 SITL facts live in ../shared beside "
                    "the checkout; nothing to pin sih-quadx against")
    text = SIH_MD.read_text(encoding="utf-8")
    return text, _md_table(text)


def test_sih_quadx_profile_is_sih_vehicle_md(sih_md):
    text, t = sih_md
    v, r = SIH_QUADX, SIH_QUADX.rotors
    assert t["SIH_VEHICLE_TYPE"] == 0 and t["THR_MDL_FAC"] == 0  # quad X; linear thrust
    assert v.mass_kg == t["SIH_MASS"]
    assert v.inertia_kg_m2 == (t["SIH_IXX"], t["SIH_IYY"], t["SIH_IZZ"])
    assert t["SIH_IXY"] == t["SIH_IXZ"] == t["SIH_IYZ"] == 0.0  # principal axes: no products
    g = float(re.search(r"CONSTANTS_ONE_G (\d+\.\d+)", text).group(1))
    assert v.gravity_m_s2 == g
    assert r.thrust_model == "linear" and r.thrust_max_n == t["SIH_T_MAX"]
    assert r.state_limits == (0.0, 1.0)  # u in [0, 1]
    assert r.moment_ratio_m == pytest.approx(t["SIH_Q_MAX"] / t["SIH_T_MAX"], rel=1e-15)
    # sih.cpp: tau_x = L_ROLL T_MAX (-u0 + u1 + u2 - u3), tau_y = L_PITCH T_MAX (u0 - u1 +
    # u2 - u3), yaw Q_MAX (u0 + u1 - u2 - u3): the hubs and directions that give exactly these
    lr, lp = t["SIH_L_ROLL"], t["SIH_L_PITCH"]
    assert r.positions_m == ((lp, lr), (-lp, -lr), (lp, -lr), (-lp, lr))
    assert r.directions == QUAD_X
    u = np.array([0.3, 0.55, 0.6, 0.1])
    tau = r.effectiveness() @ (r.max_thrust_per_rotor_n * u)
    np.testing.assert_allclose(tau[1:], [
        lr * t["SIH_T_MAX"] * (-u[0] + u[1] + u[2] - u[3]),
        lp * t["SIH_T_MAX"] * (u[0] - u[1] + u[2] - u[3]),
        t["SIH_Q_MAX"] * (u[0] + u[1] - u[2] - u[3])], rtol=1e-14)
    assert r.time_constant_up_s == r.time_constant_down_s == t["SIH_T_TAU"]
    assert v.drag.linear_n_per_m_s == (t["SIH_KDV"],) * 3
    assert v.drag.quadratic_n_per_m2_s2 == (0.0, 0.0, 0.0)
    assert v.drag.angular_nm_per_rad_s == (t["SIH_KDW"],) * 3
    hover = float(re.search(r"hover command\s+m g / \(4 T_MAX\) = (\d+\.\d+)", text).group(1))
    assert v.hover_thrust_fraction == pytest.approx(hover, abs=5e-4)
    assert v.px4_airframe == {"MPC_THR_HOVER": t["MPC_THR_HOVER"], "SYS_AUTOSTART": 10040}
    assert "10040_sihsim_quadx" in text
    # PX4's allocation, as the autopilot was configured: rotors along body -z (what
    # Allocation assumes, PZ then irrelevant), a +-1 square, KM +-0.05, CT 6.5
    assert (t["CA_ROTORi_AX"], t["CA_ROTORi_AY"], t["CA_ROTORi_AZ"]) == (0.0, 0.0, -1.0)
    assert t["CA_ROTORi_PZ"] == 0.0 and t["CA_ROTOR_COUNT"] == r.count
    ca = r.allocation.px4_parameters()
    for i in range(4):
        for axis in ("PX", "PY", "KM"):
            assert ca[f"CA_ROTOR{i}_{axis}"] == t[f"CA_ROTOR{i}_{axis}"], (i, axis)
        assert ca[f"CA_ROTOR{i}_CT"] == t["CA_ROTORi_CT"]


def test_sih_quadx_torque_per_unit_is_sih_vehicle_md(sih_md):
    text, _ = sih_md
    m = re.search(r"roll (\d+\.\d+) N m,\s+pitch (\d+\.\d+) N m,\s+yaw (\d+\.\d+) N m\s+"
                  r"\(x500 profile:\s+(\d+\.\d+),\s+(\d+\.\d+),\s+(\d+\.\d+)\)", text)
    sih, x500 = [float(v) for v in m.groups()[:3]], [float(v) for v in m.groups()[3:]]
    np.testing.assert_allclose(SIH_QUADX.rotors.torque_per_unit_nm(), sih, atol=5e-4)
    np.testing.assert_allclose(X500.rotors.torque_per_unit_nm(), x500, atol=5e-4)


# ---------------------------------------------------------------- PX4's allocation


def test_sih_mixer_and_torque_per_unit_from_px4s_allocation():
    r = SIH_QUADX.rotors
    s = math.sqrt(0.5)
    expected = np.array([[1, -s, s, 1], [1, s, -s, 1], [1, s, s, -1], [1, -s, -s, -1]])
    np.testing.assert_allclose(r.normalized_mixer(), expected, rtol=1e-12)
    roll, pitch, yaw = r.torque_per_unit_nm()
    # roll/pitch: 4 rotors x 0.707 x T_MAX 5 N x arm 0.2 m = 2 sqrt(2)
    assert roll == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-12)
    assert pitch == pytest.approx(roll, rel=1e-12)
    # yaw: PX4 normalizes its yaw column by its largest entry, so KM 0.05 (or any common KM)
    # gives +-1 per rotor; the torque is SIH's: 4 x Q_MAX 0.1 N m = 0.4 N m, not 0.05 / 0.02
    # times more
    assert yaw == pytest.approx(4 * 0.1, rel=1e-12)
    tau = r.unit_torque_matrix_nm()
    np.testing.assert_allclose(tau - np.diag(np.diag(tau)), 0.0, atol=1e-12)  # decoupled
    # on SIH's symmetric square the allocation (+-1 m, KM 0.05) and the physics (0.2 m,
    # c_m 0.02) give the same normalized mixer
    import dataclasses

    physical = dataclasses.replace(r, allocation=None)
    np.testing.assert_allclose(physical.normalized_mixer(), r.normalized_mixer(), atol=1e-12)


def test_the_mixer_comes_from_the_allocation_not_the_physics():
    """The paper's Iris hubs are asymmetric; told that PX4 assumes a square, the mixer is the
    square's and the torque per unit is the physical torque that mixer produces."""
    import dataclasses

    square = Allocation(((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0)),
                        (0.05, 0.05, -0.05, -0.05))
    r = dataclasses.replace(PAPER.rotors, allocation=square)
    np.testing.assert_allclose(np.abs(r.normalized_mixer()[:, 1:3]), math.sqrt(0.5))
    assert not np.allclose(r.normalized_mixer(), PAPER.rotors.normalized_mixer())
    tau = r.effectiveness()[1:] @ (r.normalized_mixer()[:, 1:] * r.max_thrust_per_rotor_n)
    np.testing.assert_allclose(r.unit_torque_matrix_nm(), tau, rtol=1e-12)
    assert r.torque_per_unit_nm() == (tau[0, 0], tau[1, 1], tau[2, 2])
    # hubs at x = +-0.13, y = 0.20..0.22: PX4's square mixer gets 4 x 0.707 x F_max x 0.21
    # of roll and 4 x 0.707 x F_max x 0.13 of pitch
    f = r.max_thrust_per_rotor_n
    assert tau[0, 0] == pytest.approx(4 * math.sqrt(0.5) * f * 0.21, rel=1e-12)
    assert tau[1, 1] == pytest.approx(4 * math.sqrt(0.5) * f * 0.13, rel=1e-12)
    # a common KM scale does not matter, only the ratio between rotors
    km2 = dataclasses.replace(square, moment_ratios_m=(0.02, 0.02, -0.02, -0.02))
    np.testing.assert_allclose(dataclasses.replace(r, allocation=km2).normalized_mixer(),
                               r.normalized_mixer(), atol=1e-12)


# ---------------------------------------------------------------- the plant: SIH's terms

SIH_P, SIH_XY, SIH_DIR = plant_parameters(SIH_QUADX)


def _run(x, cmd, seconds, h=1e-3):
    work = np.empty((5, x.size))
    w_cmd = np.array([rotor_command(u, SIH_P) for u in cmd])
    for _ in range(int(round(seconds / h))):
        plant_step(x, h, w_cmd, CALM, SIH_P, SIH_XY, SIH_DIR, work)
    return x


def test_linear_thrust_is_t_max_times_the_lagged_command():
    assert SIH_P[P_MODEL] == THRUST_LINEAR and SIH_P[P_K] == 5.0
    assert (SIH_P[P_WMIN], SIH_P[P_WMAX]) == (0.0, 1.0)
    x = hover_state(SIH_QUADX)
    x[13:] = [0.3, 0.5, 0.6, 0.2]
    np.testing.assert_allclose(rotor_wrench(x, SIH_P, SIH_XY, SIH_DIR),
                               SIH_QUADX.rotors.effectiveness() @ (5.0 * x[13:]), rtol=1e-14)
    assert [rotor_command(u, SIH_P) for u in (-0.1, 0.0, 0.37, 1.0, 1.2)] == [0.0, 0.0, 0.37,
                                                                            1.0, 1.0]
    # the lag acts on the command, hence on thrust: first order, 50 ms up and down
    for target in (0.8, 0.1):
        x = hover_state(SIH_QUADX)
        s0 = x[13]
        _run(x, [target] * 4, 0.030)
        np.testing.assert_allclose(x[13:], target + (s0 - target) * math.exp(-0.030 / 0.05),
                                   rtol=1e-9)


def test_the_quadratic_rotor_command_is_the_loops_expression_bit_for_bit():
    for vehicle in (PAPER, X500):
        p = plant_parameters(vehicle)[0]
        for u in np.random.default_rng(5).uniform(0.0, 1.0, 2000).tolist() + [0.0, 1.0]:
            assert rotor_command(u, p) == max(p[P_WMAX] * math.sqrt(u), p[P_WMIN])


@settings(max_examples=20, deadline=None)
@given(north=st.floats(-50, 50), east=st.floats(-50, 50), down=st.floats(-100, 0))
def test_sih_quadx_holds_altitude_at_its_hover_command(north, east, down):
    x = hover_state(SIH_QUADX, (north, east, down))
    hover = SIH_QUADX.hover_thrust_fraction
    assert x[13:] == pytest.approx([hover] * 4, rel=1e-15)
    dx = np.empty_like(x)
    plant_derivative(x, x[13:].copy(), CALM, SIH_P, SIH_XY, SIH_DIR, dx)
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)
    _run(x, [hover] * 4, 3.0)
    np.testing.assert_allclose(x[:3], [north, east, down], atol=1e-9)
    np.testing.assert_allclose(x[3:6], 0.0, atol=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_angular_damping_decays_a_rate_as_exp_of_minus_kdw_over_j(axis):
    """About one principal axis there is no gyroscopic coupling and the rotors at hover give
    no torque: J w' = -KDW w, w(t) = w0 exp(-KDW t / J)."""
    x = hover_state(SIH_QUADX)
    w0 = 2.0
    x[10 + axis] = w0
    _run(x, x[13:].copy(), 1.0)
    kdw, j = SIH_QUADX.drag.angular_nm_per_rad_s[axis], SIH_QUADX.inertia_kg_m2[axis]
    assert x[10 + axis] == pytest.approx(w0 * math.exp(-kdw / j * 1.0), rel=1e-9)
    others = [10 + a for a in range(3) if a != axis]
    np.testing.assert_allclose(x[others], 0.0, atol=1e-12)


def test_a_provenance_table_is_kept_as_data_and_written_back(tmp_path):
    from sim.vehicle_files import load_builtin, load_vehicle, write_vehicle

    fitted = dataclasses.replace(load_builtin("x500"), name="mine", provenance={
        "tool": "rcac-companion identify", "logs": ["a.ulg"],
        "fields": {"inertia_kg_m2[0]": {"value": 0.02, "sigma": 0.001, "status": "identified"}}})
    back = load_vehicle(write_vehicle(fitted, tmp_path / "mine.toml"))
    assert back.provenance == fitted.provenance and back == fitted
    (tmp_path / "bad.toml").write_text((tmp_path / "mine.toml").read_text().replace(
        "[provenance]", "provenance = 3\n[provenance_x]"))
    with pytest.raises(VehicleError, match="provenance"):
        load_vehicle(tmp_path / "bad.toml")

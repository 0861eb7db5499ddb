"""Mission files and reference trajectories."""

import math

import numpy as np
import pytest

from rcac_companion.errors import MissionError
from rcac_companion.missions import TrajectoryKind, load_mission


def test_builtin_helix_is_the_papers_and_climbs():
    m = load_mission("helix")
    assert m.kind is TrajectoryKind.HELIX
    t = np.array([0.0, 5.0, 31.4])
    pos, vel = m.reference(t)
    w = 0.1
    np.testing.assert_allclose(pos, np.c_[np.cos(w * t), np.sin(w * t), -w * t], atol=1e-12)
    np.testing.assert_allclose(vel, np.c_[-w * np.sin(w * t), w * np.cos(w * t),
                                          -w * np.ones(3)], atol=1e-12)
    assert pos[-1, 2] < 0.0  # NED: negative z is up


def test_helix_velocity_is_the_derivative_of_position():
    m = load_mission("helix")
    t = np.linspace(0, 60, 13)
    h = 1e-6
    p1, _ = m.reference(t + h)
    p0, _ = m.reference(t - h)
    _, v = m.reference(t)
    np.testing.assert_allclose((p1 - p0) / (2 * h), v, atol=1e-7)


def test_builtin_waypoint_steps_to_one_one_up_one():
    m = load_mission("waypoint")
    pos, vel = m.reference([0.0, 50.0])
    np.testing.assert_allclose(pos, [[1, 1, -1], [1, 1, -1]])
    assert np.all(vel == 0.0)
    assert m.duration_s == 100.0 and m.yaw_rad == 0.0 and m.start_altitude_m > 0


def write(tmp_path, text, name="m.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_waypoint_sequence(tmp_path):
    m = load_mission(write(tmp_path, """
        [trajectory]
        kind = "waypoints"
        points_m = [[1, 0, -1], [0, 2, -1]]
        times_s = [1.0, 5.0]
    """))
    pos, _ = m.reference([0.5, 1.0, 4.9, 5.0, 9.0])
    np.testing.assert_allclose(pos, [[0, 0, 0], [1, 0, -1], [1, 0, -1], [0, 2, -1], [0, 2, -1]])


@pytest.mark.parametrize("text, match", [
    ("name = 1\n[trajectory]\nkind='helix'\nradius_m=1\nomega_rad_s=1", "name: expected a string"),
    ("[trajectory]\nkind='circle'", "kind: 'circle' is not one of waypoints, helix"),
    ("[trajectory]\nkind='helix'\nradius_m=1", "missing key 'omega_rad_s'"),
    ("[trajectory]\nkind='helix'\nradius_m=1\nomega_rad_s=1\nradius=2", "unknown key"),
    ("frame='enu'\n[trajectory]\nkind='helix'\nradius_m=1\nomega_rad_s=1", "not one of local_ned"),
    ("duration_s=-5\n[trajectory]\nkind='helix'\nradius_m=1\nomega_rad_s=1", "must be positive"),
    ("[trajectory]\nkind='waypoints'\npoints_m=[[1,2]]", r"points_m\[0\]: p: expected 3"),
    ("[trajectory]\nkind='waypoints'\npoints_m=[[1,2,3],[1,1,1]]\ntimes_s=[2,1]",
     "non-decreasing"),
    ("[trajectory]\nkind='waypoints'\npoints_m=[]", "non-empty list"),
    ("[trajectory\nkind='helix'", "not valid TOML"),
    ("yaw_rad = nan\n[trajectory]\nkind='helix'\nradius_m=1\nomega_rad_s=1", "must be finite"),
    ("yaw_rad = 0.0", "missing key 'trajectory'"),
])
def test_malformed_mission_files_are_refused(tmp_path, text, match):
    with pytest.raises(MissionError, match=match):
        load_mission(write(tmp_path, text))


def test_unknown_and_missing_missions():
    with pytest.raises(MissionError, match="unknown mission 'circle': give one of waypoint, helix"):
        load_mission("circle")
    with pytest.raises(MissionError, match="no such file"):
        load_mission("/nonexistent/mission.toml")


def test_mission_yaw_is_kept(tmp_path):
    m = load_mission(write(tmp_path, f"yaw_rad = {math.pi / 2}\n[trajectory]\nkind='helix'\n"
                                     "radius_m=2\nomega_rad_s=0.2\nclimb_m_s=0"))
    assert m.yaw_rad == pytest.approx(math.pi / 2)
    assert m.reference([0.0])[0][0].tolist() == [2.0, 0.0, 0.0]


def test_the_python_reference_is_the_compiled_one_bit_for_bit():
    from rcac_companion.missions import reference, reference_python

    rng = np.random.default_rng(5)
    samples = np.concatenate([[3.0], [0.0, 1, 2, 3, 0.1, 0.2, 0.3],
                              [2.5, 4, 5, 6, 0.4, 0.5, 0.6], [7.0, -1, -2, -3, 0, 0, 0]])
    cases = [(int(TrajectoryKind.HELIX), load_mission("helix").params),
             (int(TrajectoryKind.WAYPOINTS), load_mission("waypoint").params),
             (int(TrajectoryKind.SAMPLES), samples)]
    for kind, params in cases:
        for t in np.concatenate([rng.uniform(-1.0, 120.0, 50), [0.0, 2.5, 7.0]]):
            assert reference(kind, params, float(t)) == reference_python(kind, params, float(t))


def test_the_flight_app_never_imports_numba():
    # fly computes its setpoints and the geofence check with reference_python
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys\n"
            "from rcac_companion.flight.offboard_flight import FlightPlan\n"
            "from rcac_companion.missions import load_mission\n"
            "plan = FlightPlan(load_mission('helix'))\n"
            "plan.check_geofence()\n"
            "print(plan.reference(12.5)[0].tolist(), 'numba' in sys.modules)\n")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(root), "PATH": ""})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-1] == "False"

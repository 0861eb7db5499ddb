"""`rcac-companion learn` end to end, in-process through main(argv) and once as a console
script."""

import importlib.metadata
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.gains import load_gains

PNG = b"\x89PNG\r\n\x1a\n"


def test_learn_json_writes_gains_and_figures(tmp_path, capsys):
    out, plots = tmp_path / "g.toml", tmp_path / "plots"
    assert main(["learn", "--mission", "waypoint", "--out", str(out), "--plots", str(plots),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["gains"]) == {"x", "y", "z", "roll", "pitch", "yaw"}
    assert all(len(v) == 3 for v in summary["gains"].values())
    assert set(summary["rms_last_20s"]) == {"x", "y", "z", "yaw"}
    assert max(summary["rms_last_20s"][a] for a in "xyz") <= 0.05
    gains = load_gains(out)
    np.testing.assert_array_equal(gains.values, np.array(list(summary["gains"].values())))
    prov = gains.provenance
    assert prov["mission"]["name"] == "waypoint" and prov["duration_s"] == 100.0
    assert prov["hyperparameters"]["name"] == "default"
    assert prov["hyperparameters"]["p0_reading"] == "r_theta"
    assert prov["vehicle"]["mass_kg"] == 1.56 and prov["software"].startswith("rcac-companion")
    names = sorted(p.name for p in plots.iterdir())
    assert names == sorted(f"{n}.png" for n in ("position", "euler", "thrust", "torque",
                                                 "gains_outer", "gains_inner", "trajectory_3d"))
    assert all((plots / n).read_bytes()[:8] == PNG for n in names)


def test_learn_defaults_to_the_logs_folder_and_says_so(logs_tmp, capsys):
    assert main(["learn", "--duration", "30", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert (logs_tmp / "gains.toml").is_file()
    assert str(logs_tmp / "gains.toml") in text
    assert "paper (helix)" in text and "[k_p1, k_p2, k_i]" in text  # beside the paper's
    assert load_gains(logs_tmp / "gains.toml").provenance["mission"]["name"] == "helix"


def test_a_long_gains_path_is_printed_whole_on_one_line(tmp_path, capsys):
    out = tmp_path.joinpath(*["a-folder-with-a-long-name"] * 4) / "gains.toml"
    assert len(str(out)) > 100
    assert main(["learn", "--duration", "2", "--no-plots", "--out", str(out)]) == 0
    assert any(line.endswith(str(out)) for line in capsys.readouterr().out.splitlines())


def test_paper_preset_by_name(tmp_path, capsys):
    out = tmp_path / "g.toml"
    assert main(["learn", "--hyperparameters", "paper", "--out", str(out), "--no-plots",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hyperparameters"] == "paper"


def bad_filter_file(tmp_path):
    from rcac_companion.learning.hyperparameters import preset_path

    text = preset_path("default").read_text().replace(
        "gf_num = [1.0]\ngf_den = [1.0, 2.0]", "gf_num = [1.0, 0.0]\ngf_den = [1.0, 2.0]", 1)
    p = tmp_path / "hp.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("argv, match", [
    (["--mission", "circle"], "unknown mission 'circle'"),
    (["--mission", "{tmp}/broken.toml"], "not valid TOML"),
    (["--duration", "0"], "must be a positive number of seconds"),
    (["--duration", "-3"], "must be a positive number of seconds"),
    (["--duration", "abc"], "is not a number of seconds"),
    (["--duration", "1e9"], "at most 3600 s"),
    (["--hyperparameters", "{badfilter}"], "not strictly proper"),
    (["--hyperparameters", "paper-literal"], "learning run diverged at t = 0.0"),
    (["--hyperparameters", "px4-ready"], "'px4-ready' are made for learn --px4-ready"),
    (["--hyperparameters", "nonsense"], "unknown hyperparameters 'nonsense'"),
    (["--vehicle", "blimp"], "unknown vehicle 'blimp'"),
])
def test_bad_input_is_one_line_nonzero_and_writes_nothing(tmp_path, capsys, argv, match):
    (tmp_path / "broken.toml").write_text("[trajectory\n")
    argv = [a.format(tmp=tmp_path, badfilter=bad_filter_file(tmp_path)) for a in argv]
    out = tmp_path / "g.toml"
    code = main(["learn", *argv, "--out", str(out), "--plots", str(tmp_path / "p")])
    err = capsys.readouterr().err
    assert code != 0
    assert match in err
    assert err.count("\n") == 1 and err.startswith("rcac-companion: error: ")
    assert not out.exists() and not (tmp_path / "p").exists()


@pytest.mark.slow
def test_console_script_runs(tmp_path):
    """The script beside this interpreter (a venv's bin/ need not be on PATH), else on PATH;
    skipped only when the package is not installed at all, a failure when it is installed
    without its script."""
    try:
        importlib.metadata.distribution("rcac-companion")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("rcac-companion is not installed (pip install -e .): no console script")
    beside = Path(sys.executable).with_name("rcac-companion")
    exe = str(beside) if beside.is_file() else shutil.which("rcac-companion")
    assert exe is not None, "rcac-companion is installed but its console script is missing"
    res = subprocess.run([exe, "learn", "--duration", "20", "--no-plots", "--json", "--out",
                          str(tmp_path / "g.toml")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["duration_s"] == 20.0


@pytest.mark.parametrize("argv, preset", [
    (["--px4-ready"], "px4-ready"),
    (["--px4-ready", "--hyperparameters", "default"], "default"),
    ([], "default"),
])
def test_px4_ready_learns_with_its_own_preset_unless_told(tmp_path, capsys, argv, preset):
    out = tmp_path / "g.toml"
    assert main(["learn", "--mission", "waypoint", "--vehicle", "sih-quadx", "--duration", "10",
                 *argv, "--out", str(out), "--no-plots", "--json"]) == 0
    capsys.readouterr()
    assert load_gains(out).provenance["hyperparameters"]["name"] == preset


@pytest.mark.slow
def test_px4_ready_preset_predicts_a_better_px4_flight_than_the_default():
    """The preset's reason to exist (rcac_companion/presets/px4-ready.toml): learned in PX4's
    feasible set, its helix gains fly validate's prediction of real PX4 with less horizontal
    error than the default preset's (seed 0: 0.49x against 0.57x the baseline on sih-quadx)."""
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.learning.learn import learn_gains
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.px4_mapping import environment_named, learning_setup
    from rcac_companion.tuning.search import predicted_px4
    from sim.vehicles import get_vehicle

    vehicle = get_vehicle("sih-quadx")
    ratio = {}
    for name in ("default", "px4-ready"):
        hp, plant, feasible = learning_setup(load_hyperparameters(name), vehicle, "vehicle",
                                             "px4-gps", True)
        _, gains = learn_gains(load_mission("helix"), hp, vehicle, plant=plant,
                               feasible=feasible)
        pred = predicted_px4(gains.values, vehicle, environment_named("px4-gps"), "helix")
        assert pred["clamped"] == [] and pred["margin"] == []
        ratio[name] = pred["ratio"]
    assert ratio["px4-ready"] < 0.9 * ratio["default"], ratio
    assert ratio["px4-ready"] < 0.55, ratio

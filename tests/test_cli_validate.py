"""`rcac-companion validate` and `params export` end to end, and their bad input."""

import json

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.cli import main
from rcac_companion.gains import GainSet, save_gains
from rcac_companion.transfer.px4_mapping import read_qgc_params


@pytest.fixture
def gains_file(tmp_path):
    return save_gains(GainSet(learning_run("helix").gains), tmp_path / "gains.toml")


def test_validate_json(gains_file, tmp_path, capsys):
    out = tmp_path / "val"
    code = main(["validate", str(gains_file), "--seeds", "2", "--duration", "30", "--out",
                 str(out), "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["runs"]) == {"baseline", "degraded", "learned_px4", "learned_ppi"}
    base = doc["runs"]["baseline"]
    assert base["stable"] and set(base["rms"]) == {"x", "y", "z", "horizontal", "yaw", "thrust",
                                                   "tau_x", "tau_y", "tau_z"}
    assert json.loads((out / "comparison.json").read_text())["runs"] == doc["runs"]
    names = {p.name for p in out.glob("*.png")}
    assert {"rms_position_yaw.png", "rms_thrust_torque.png", "horizontal_error.png",
            "history_baseline.png"} <= names
    assert any(line.startswith("CLAMPED") for line in doc["mapping_report"])


def test_validate_table_names_the_ratios(gains_file, tmp_path, capsys):
    assert main(["validate", str(gains_file), "--seeds", "1", "--duration", "20", "--no-plots",
                 "--out", str(tmp_path / "v")]) == 0
    text = capsys.readouterr().out
    assert "horizontal RMS / baseline: degraded" in text and "learned_ppi" in text


def write_bad(tmp_path, gains_file, edit):
    p = tmp_path / "bad.toml"
    p.write_text(edit(gains_file.read_text()))
    return str(p)


@pytest.mark.parametrize("command", [["validate"], ["params", "export"]])
@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("x     = [", "x     = [nan, ", 1), "expected 3 numbers"),
    (lambda s: "\n".join(ln for ln in s.splitlines() if not ln.startswith("roll ")),
     "missing key 'roll'"),
    (lambda s: s.replace('units = "SI"', 'units = "PX4"'), "must be in SI units"),
])
def test_bad_gains_files_are_one_line_errors(gains_file, tmp_path, capsys, command, edit, match):
    bad = write_bad(tmp_path, gains_file, edit)
    code = main([*command, bad, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 1 and match in err and err.count("\n") == 1


def test_missing_default_gains_file_says_what_to_do(logs_tmp, capsys):
    assert main(["validate"]) == 1
    assert "run `rcac-companion learn` first" in capsys.readouterr().err


def test_params_export_refuses_out_of_range_then_clamps_with_report(gains_file, tmp_path, capsys):
    prefix = tmp_path / "px" / "x500"
    assert main(["params", "export", str(gains_file), "--out", str(prefix)]) == 1
    err = capsys.readouterr().err
    assert "outside PX4 ranges (use --clamp" in err and err.count("\n") == 1
    assert not prefix.with_suffix(".params").exists()
    assert main(["params", "export", str(gains_file), "--out", str(prefix), "--clamp",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    params = read_qgc_params(prefix.with_suffix(".params"))
    assert set(params) == set(doc["parameters"])
    for name, value in doc["parameters"].items():
        assert params[name] == float(np.float32(value))
    assert doc["clamped"] and json.loads(prefix.with_suffix(".json").read_text()) == doc


def test_learned_ppi_flies_the_law_the_gains_were_learned_with(tmp_path):
    from rcac_companion.learning.controller import ThrustMode
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.target import TargetScenario
    from rcac_companion.transfer.validate import build_controllers
    from sim.vehicles import X500

    gains = GainSet(learning_run("helix").gains, {"hyperparameters": {"controller": {
        "thrust_mode": "projected", "max_tilt_deg": 30.0, "gravity_feedforward": True}}})
    sc = TargetScenario(load_mission("helix"), X500, duration_s=20.0)
    options = build_controllers(sc, gains)[0]["learned_ppi"].options
    assert options.thrust_mode is ThrustMode.PROJECTED and options.max_tilt_deg == 30.0


@pytest.mark.parametrize("command", [["learn", "--no-plots"], ["validate", "{gains}"],
                                     ["params", "export", "{gains}", "--clamp"]])
def test_an_output_path_under_a_file_fails_first_in_one_line(gains_file, tmp_path, capsys,
                                                             command):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    argv = [a.format(gains=gains_file) for a in command] + ["--out", str(blocker / "x" / "y")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and err.count("\n") == 1


def test_params_export_writes_both_files_or_neither(gains_file, tmp_path, monkeypatch):
    import rcac_companion.cli as cli_module

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    prefix = tmp_path / "p" / "x500"
    monkeypatch.setattr("rcac_companion.transfer.px4_mapping.write_qgc_params", broken)
    assert cli_module.main(["params", "export", str(gains_file), "--clamp", "--out",
                            str(prefix)]) == 1
    assert list((tmp_path / "p").glob("*")) == []  # neither file, no temporary left


def test_too_long_flight_is_refused_before_any_work(gains_file, capsys):
    assert main(["validate", str(gains_file), "--duration", "1e9"]) == 1
    err = capsys.readouterr().err
    assert "flight duration must be in (0, 3600] s" in err and err.count("\n") == 1


def test_unknown_mapping_and_bad_seeds(gains_file, capsys):
    assert main(["validate", str(gains_file), "--mapping", "magic"]) == 1
    assert "unknown mapping 'magic'; choices: matched" in capsys.readouterr().err
    assert main(["validate", str(gains_file), "--seeds", "0"]) == 2
    assert "must be at least 1" in capsys.readouterr().err


def test_validate_record_replays_to_the_comparison(gains_file, tmp_path, capsys):
    rec = tmp_path / "rec"
    assert main(["validate", str(gains_file), "--seeds", "1", "--duration", "20",
                 "--no-plots", "--out", str(tmp_path / "v"), "--record", str(rec),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in rec.glob("*.mcap")) == [
        "baseline-seed0.mcap", "degraded-seed0.mcap", "learned_ppi-seed0.mcap",
        "learned_px4-seed0.mcap"]
    assert main(["replay", str(rec / "degraded-seed0.mcap"), "--no-plots", "--out",
                 str(tmp_path / "r"), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    for axis in ("x", "y", "z", "yaw"):
        assert replayed["rms"][axis] == pytest.approx(doc["runs"]["degraded"]["rms"][axis],
                                                      rel=1e-9)

"""`rcac-companion tune`: spaces, methods, executors, resume, bad input."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.errors import RcacError
from rcac_companion.tuning.search import (
    Executor,
    SpaceError,
    Task,
    default_space_path,
    evaluate_point,
    grid_points,
    load_space,
    random_points,
    search,
)

SPACE = str(default_space_path())


def small_space(tmp_path, extra=""):
    p = tmp_path / "space.toml"
    p.write_text(f"""
base = "paper"
[dimensions.r_theta_xy]
loops = ["x", "y"]
field = "r_theta"
low = 1e3
high = 1e5
points = 3
[dimensions.r_theta_inner]
loops = ["roll", "pitch", "yaw"]
field = "r_theta"
low = 1e1
high = 1e3
points = 2
{extra}
""")
    return str(p)


def test_space_applies_values_to_the_named_loops(tmp_path):
    space = load_space(small_space(tmp_path, """
[dimensions.pole_z]
loops = ["z"]
field = "pole_scale"
low = 0.5
high = 2.0
points = 2
"""))
    hp = space.hyperparameters({"r_theta_xy": 2e4, "r_theta_inner": 30.0, "pole_z": 2.0})
    assert hp.loops["x"].r_theta == (2e4,) * 3 and hp.loops["yaw"].r_theta == (30.0,) * 3
    assert hp.loops["z"].r_theta == space.base.loops["z"].r_theta  # untouched
    np.testing.assert_allclose(sorted(np.roots(hp.loops["z"].gf_den).real), [-6.0, -3.0])


def test_grid_and_latin_hypercube_points(tmp_path):
    space = load_space(small_space(tmp_path))
    grid = grid_points(space)
    assert len(grid) == 6
    assert sorted({p["r_theta_xy"] for p in grid}) == pytest.approx([1e3, 1e4, 1e5])
    a, b = random_points(space, 10, seed=3), random_points(space, 10, seed=3)
    assert a == b and a != random_points(space, 10, seed=4)
    xs = np.log10([p["r_theta_xy"] for p in a])
    assert np.all((xs >= 3) & (xs <= 5))
    # Latin hypercube: one sample in each tenth of every dimension
    assert sorted(np.floor((xs - 3) / 2 * 10).astype(int)) == list(range(10))


def test_a_failing_point_scores_inf_with_its_reason(tmp_path):
    task = Task(small_space(tmp_path), ("waypoint",), "source")
    res = evaluate_point(task, {"r_theta_xy": 1e-3, "r_theta_inner": 1e-3})
    assert res["status"] == "failed" and res["score"] == float("inf")
    assert "waypoint: learning diverged at t = " in res["reason"]


def test_default_space_finds_hyperparameters_meeting_both_thresholds(tmp_path, capsys):
    result = search(SPACE, ["waypoint", "helix"], "random", 40, "source", Executor(1),
                    tmp_path / "t")
    best = result.best
    assert best is not None and best["score"] <= 1.0
    assert max(best["rms"]["waypoint"][a] for a in "xyz") <= 0.05
    assert max(best["rms"]["helix"][a] for a in "xyz") <= 0.10
    assert best["rms"]["helix"]["yaw"] <= 0.05
    # the written file is taken by learn and reproduces the score
    out = tmp_path / "g.toml"
    from rcac_companion.tuning.search import write_best

    hp_file = write_best(result, SPACE, tmp_path / "best.toml")
    assert main(["learn", "--mission", "waypoint", "--hyperparameters", str(hp_file), "--out",
                 str(out), "--no-plots", "--json"]) == 0
    learned = json.loads(capsys.readouterr().out)["rms_last_20s"]
    for axis, value in best["rms"]["waypoint"].items():
        assert learned[axis] == value  # the same run, to the bit


def leaderboard(result):
    return [(r["index"], r["score"], r["values"]) for r in result.leaderboard()]


@pytest.mark.slow
def test_serial_processes_and_dask_give_identical_leaderboards(tmp_path):
    import distributed  # a declared test dependency (pyproject [test]): absent is a failure
    space = small_space(tmp_path)
    kw = dict(missions=["waypoint", "helix"], method="random", budget=12, objective="source")
    serial = search(space, executor=Executor(1), out_dir=tmp_path / "s", **kw)
    pool = Executor(2)
    try:
        procs = search(space, executor=pool, out_dir=tmp_path / "p", chunk_size=3, **kw)
    finally:
        pool.close()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        dask_exec = Executor(1, cluster.scheduler_address)
        try:
            dsk = search(space, executor=dask_exec, out_dir=tmp_path / "d", chunk_size=3, **kw)
        finally:
            dask_exec.close()
    assert leaderboard(serial) == leaderboard(procs) == leaderboard(dsk)
    assert len(serial.results) == 12


def test_differential_evolution_runs_through_the_executor(tmp_path):
    a = search(small_space(tmp_path), ["waypoint"], "de", 48, "source", Executor(1),
               tmp_path / "a", seed=1)
    b = search(small_space(tmp_path), ["waypoint"], "de", 48, "source", Executor(1),
               tmp_path / "b", seed=1)
    assert leaderboard(a) == leaderboard(b)
    assert len(a.results) >= 32 and a.best["score"] < 1.0


@pytest.mark.slow
def test_killed_search_resumes_without_redoing_finished_points(tmp_path):
    out = tmp_path / "t"
    cmd = [sys.executable, "-m", "rcac_companion.cli", "tune", "--method", "random",
           "--budget", "150", "--workers", "1", "--out", str(out), "--no-plots", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    results = out / "results.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline:
        if results.exists() and len(results.read_text().splitlines()) >= 20:
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = len([ln for ln in results.read_text().splitlines() if ln.strip()])
    assert 20 <= before < 150, "the search must be killed midway for this test"
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    lines = [json.loads(ln) for ln in results.read_text().splitlines() if ln.strip()]
    keys = [r["key"] for r in lines]
    assert summary["points"] == 150
    assert summary["reused"] >= before - 1  # a line cut by the kill is evaluated again
    assert summary["evaluated"] == 150 - summary["reused"]
    assert len(set(keys)) == 150 and len(keys) - len(set(keys)) <= 1


def test_existing_results_need_resume(tmp_path):
    out = tmp_path / "t"
    search(small_space(tmp_path), ["waypoint"], "grid", 2, "source", Executor(1), out)
    with pytest.raises(RcacError, match="pass --resume"):
        search(small_space(tmp_path), ["waypoint"], "grid", 2, "source", Executor(1), out)
    again = search(small_space(tmp_path), ["waypoint"], "grid", 3, "source", Executor(1), out,
                   resume=True)
    assert (again.reused, again.evaluated) == (2, 1)


def test_resume_refuses_results_without_their_identity(tmp_path):
    out = tmp_path / "t"
    search(small_space(tmp_path), ["waypoint"], "grid", 1, "source", Executor(1), out)
    (out / "search.json").unlink()
    with pytest.raises(RcacError, match="has results but no search.json"):
        search(small_space(tmp_path), ["waypoint"], "grid", 1, "source", Executor(1), out,
               resume=True)


def test_resume_refuses_results_of_another_search(tmp_path):
    out = tmp_path / "t"
    search(small_space(tmp_path), ["waypoint"], "grid", 2, "source", Executor(1), out)
    with pytest.raises(RcacError, match=r"holds a different search \(objective changed\)"):
        search(small_space(tmp_path), ["waypoint"], "grid", 2, "transfer", Executor(1), out,
               resume=True)
    with pytest.raises(RcacError, match=r"missions changed"):
        search(small_space(tmp_path), ["helix"], "grid", 2, "source", Executor(1), out,
               resume=True)


@pytest.mark.parametrize("text, match", [
    ("[dimensions.a]\nloops=['x']\nfield='r_theta'\nlow=10\nhigh=10", "empty range"),
    ("[dimensions.a]\nloops=['q']\nfield='r_theta'\nlow=1\nhigh=10", "loops: expected a list"),
    ("[dimensions.a]\nloops=['x']\nfield='gain'\nlow=1\nhigh=10", "'gain' is not one of"),
    ("[dimensions.a]\nloops=['x']\nfield='r_z'\nlow=-1\nhigh=10", "must be positive"),
    ("[dimensions]\n", "is empty: nothing to search"),
    ("base='nonsense'\n[dimensions.a]\nloops=['x']\nfield='r_z'\nlow=1\nhigh=2", "base:"),
    ("[dimensions.a\n", "not valid TOML"),
])
def test_malformed_space_files_are_refused(tmp_path, text, match):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(SpaceError, match=match):
        load_space(p)


@pytest.mark.parametrize("argv, code, match", [
    (["--budget", "0"], 2, "must be at least 1"),
    (["--method", "annealing"], 2, "invalid choice: 'annealing'"),
    (["--space", "{tmp}/missing.toml"], 1, "no such file"),
    (["--dask", "tcp://127.0.0.1:9"], 1, "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
    (["--dask", "notaurl"], 1, "cannot reach the Dask scheduler at notaurl"),
    (["--mission", "circle"], 1, "unknown mission 'circle'"),
])
def test_bad_tune_input_is_one_line(tmp_path, capsys, monkeypatch, argv, code, match):
    # Dask retries a refused loopback connection for the whole timeout: 0.5 s says the same
    monkeypatch.setattr("rcac_companion.tuning.search.DASK_CONNECT_TIMEOUT_S", 0.5)
    argv = [a.format(tmp=tmp_path) for a in argv] + ["--out", str(tmp_path / "o")]
    if "--budget" not in argv:
        argv += ["--budget", "2"]
    assert main(["tune", *argv]) == code
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_tune_cli_json_and_files(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["tune", "--space", small_space(tmp_path), "--method", "grid", "--mission",
                 "waypoint", "--workers", "1", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] == 6 and summary["evaluated"] == 6
    assert (out / "best-hyperparameters.toml").is_file()
    assert {p.rsplit("/", 1)[-1] for p in summary["plots"]} == {"convergence.png", "slices.png"}
    scores = [row["score"] for row in summary["leaderboard"]]
    assert scores == sorted(scores)


def test_transfer_objective_scores_against_the_baseline(tmp_path):
    task = Task(small_space(tmp_path), ("helix",), "transfer")
    res = evaluate_point(task, {"r_theta_xy": 1e4, "r_theta_inner": 1e2})
    assert res["status"] == "ok", res["reason"]
    assert 0.5 < res["score"] < 3.0  # learned_px4 / baseline horizontal RMS

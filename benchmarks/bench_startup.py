"""Start-up of whole processes, warm and cold (issues 11 and 16).

Warm rows: each command runs ``--repeat`` times as a fresh interpreter (``python -m
rcac_companion.cli``, what the console script runs) after an untimed run that fills the OS
file cache and numba's cache. Figures are wall seconds from process start to exit (for the
simulated vehicle: to its ``ready`` line), median and minimum; compare rows within one run,
these machines are noisy.

``--cold`` adds the first run after install: the tree is copied (its tracked and untracked
files, no ``__pycache__``, no compiled kernels) into a temporary folder, the install's
compile step runs there (``python hatch_build.py``, timed: what ``pip install`` now does
more), and then each command runs once cold and ``--repeat`` times warm in that copy. A
second copy is left unbuilt and run with ``RCAC_COMPANION_JIT=1``: the first run as it was
before kernels were precompiled (numba compiles them just in time). ``--main-job`` adds the
README's main job (learn, fly helix --clamp --speed-factor 10, report), cold and warm, in
the built copy.

    python benchmarks/bench_startup.py                      # warm rows, this tree
    python benchmarks/bench_startup.py --cold --main-job    # + first runs after install
    python benchmarks/bench_startup.py --tree /tmp/before   # another checkout, same venv
    python benchmarks/bench_startup.py --imports            # the slowest imports of learn

Targets (issue 16, ratios on one machine): first ``learn --no-plots`` after install <= 2x the
same command warm; the first simulated vehicle ready within 2x its warm start; the main job
cold <= 1.5x warm; the warm ``learn --no-plots`` no slower than before (issue 11: <= 0.8 s).
The numba floor is a process that runs one numba-cached one-line function: what any run on
just-in-time kernels pays before our code does anything.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUMBA_FLOOR = """
from numba import njit
@njit(cache=True)
def one_more(x):
    return x + 1.0
one_more(1.0)
"""


def _env(tree: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("NUMBA_CACHE_DIR", None)
    return env


def commands(out_dir: Path) -> dict[str, list[str]]:
    cli = [sys.executable, "-m", "rcac_companion.cli"]
    floor = out_dir / "numba_floor.py"
    floor.write_text(NUMBA_FLOOR)
    return {"--help": [*cli, "--help"],
            "learn --no-plots": [*cli, "learn", "--no-plots", "--out", str(out_dir / "g.toml")],
            "vehicle ready": [*cli, "sim-vehicle", "--instance", "37", "--speed-factor", "10"],
            "numba floor": [sys.executable, str(floor)]}


def time_process(argv: list[str], env: dict[str, str], cwd: Path) -> float:
    """Wall seconds of one process from start to exit (a ``sim-vehicle``: to its ``ready``
    line, then it is stopped); a failure stops the benchmark."""
    t0 = time.perf_counter()
    if "sim-vehicle" in argv:
        proc = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        for line in proc.stdout:
            if line.startswith("ready"):
                seconds = time.perf_counter() - t0
                proc.terminate()
                proc.wait()
                return seconds
        raise SystemExit(f"bench_startup: sim-vehicle never ready: {proc.stderr.read()[-500:]}")
    done = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"bench_startup: {' '.join(argv[2:])} failed: "
                         f"{done.stderr.strip().splitlines()[-1:]}")
    return seconds


def main_job(tree: Path, logs: Path) -> float:
    """The README's main job (after the install) in ``tree``, logs in ``logs``: wall s."""
    env = _env(tree, RCAC_COMPANION_LOGS=str(logs))
    cli = [sys.executable, "-m", "rcac_companion.cli"]
    t0 = time.perf_counter()
    for argv in (["learn"], ["fly", "helix", "--clamp", "--speed-factor", "10"]):
        time_process([*cli, *argv], env, tree)
    time_process([*cli, "report", *map(str, sorted((logs / "flights").glob("*.mcap")))], env,
                 tree)
    return time.perf_counter() - t0


def copy_tree(src: Path, dst: Path) -> Path:
    """``src``'s tracked and untracked files (what git does not ignore) copied to ``dst``."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=src,
                            capture_output=True, text=True, check=True).stdout.splitlines()
    for rel in listed:
        if (src / rel).is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / rel, dst / rel)
    return dst


def slowest_imports(argv: list[str], env: dict[str, str], cwd: Path, top: int) -> list[tuple]:
    """(cumulative seconds, module) of the ``top`` slowest top-level imports (``-X importtime``)."""
    done = subprocess.run([argv[0], "-X", "importtime", *argv[1:]], env=env, cwd=cwd,
                          capture_output=True, text=True)
    rows = []
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line[len("import time:"):].split("|")
        if not name[1:].startswith(" "):  # nesting is indented: keep the top level
            rows.append((int(cumulative) / 1e6, name.strip()))
    return sorted(rows, reverse=True)[:top]


def _stats(runs: list[float]) -> dict:
    return {"median_s": statistics.median(runs), "min_s": min(runs), "runs": len(runs)}


def warm_rows(tree: Path, cwd: Path, repeat: int, jit: bool = False) -> dict:
    env = _env(tree, **({"RCAC_COMPANION_JIT": "1"} if jit else {}))
    out = {}
    for name, cmd in commands(cwd).items():
        if jit and name in ("--help", "numba floor"):
            continue
        time_process(cmd, env, cwd)  # warm: file cache, numba cache
        out[name + (" (just in time)" if jit else "")] = _stats(
            [time_process(cmd, env, cwd) for _ in range(repeat)])
    return out


def cold_rows(tree: Path, repeat: int, with_main_job: bool) -> dict:
    """First runs after install in a built copy, and before precompiled kernels in an
    unbuilt one (just in time, numba's cache empty)."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        built = copy_tree(tree, tmp / "built")
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "hatch_build.py"], cwd=built, env=_env(built),
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"bench_startup: the compile step failed: {done.stderr[-500:]}")
        out["install: compile the kernels"] = {"s": time.perf_counter() - t0}
        cwd = tmp / "run"
        cwd.mkdir()
        cmds = commands(cwd)
        for name in ("learn --no-plots", "vehicle ready"):
            cold = time_process(cmds[name], _env(built), cwd)
            warm = [time_process(cmds[name], _env(built), cwd) for _ in range(repeat)]
            out[f"{name}: first after install"] = {
                "cold_s": cold, **_stats(warm), "ratio": cold / statistics.median(warm)}
        if with_main_job:
            cold = main_job(built, tmp / "logs-cold")
            warm = [main_job(built, tmp / f"logs-warm-{i}") for i in range(max(1, repeat // 3))]
            out["main job: first after install"] = {
                "cold_s": cold, **_stats(warm), "ratio": cold / statistics.median(warm)}
        unbuilt = copy_tree(tree, tmp / "unbuilt")
        env = _env(unbuilt, RCAC_COMPANION_JIT="1")
        for name in ("learn --no-plots", "vehicle ready"):
            cold = time_process(cmds[name], env, cwd)
            warm = [time_process(cmds[name], env, cwd) for _ in range(repeat)]
            out[f"{name}: first just in time"] = {
                "cold_s": cold, **_stats(warm), "ratio": cold / statistics.median(warm)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to time (default: this)")
    ap.add_argument("--repeat", type=int, default=7, help="timed runs per command (default 7)")
    ap.add_argument("--cold", action="store_true", help="also the first runs after install")
    ap.add_argument("--main-job", action="store_true",
                    help="with --cold: also the README's main job, cold and warm")
    ap.add_argument("--imports", action="store_true", help="also list learn's slowest imports")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    tree = args.tree.resolve()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        results = warm_rows(tree, cwd, args.repeat)
        results.update(warm_rows(tree, cwd, args.repeat, jit=True))
        imports = (slowest_imports(commands(cwd)["learn --no-plots"], _env(tree), cwd, 12)
                   if args.imports else [])
    if args.cold:
        results.update(cold_rows(tree, max(3, args.repeat // 2), args.main_job))
    if args.json:
        print(json.dumps({"tree": str(tree), "commands": results, "slowest_imports": imports},
                         indent=2))
        return 0
    print(f"tree {tree}")
    for name, r in results.items():
        if "cold_s" in r:
            print(f"  {name:40s} cold {r['cold_s']:7.2f} s, warm median {r['median_s']:.2f} s: "
                  f"{r['ratio']:.2f}x")
        elif "s" in r:
            print(f"  {name:40s} {r['s']:7.1f} s")
        else:
            print(f"  {name:40s} median {r['median_s']:.3f} s, min {r['min_s']:.3f} s "
                  f"over {r['runs']}")
    for seconds, module in imports:
        print(f"  import {module:33s} {seconds:.3f} s cumulative")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Start-up of whole processes: ``rcac-companion --help`` and ``learn --no-plots`` (issue 11).

Each command runs ``--repeat`` times as a fresh interpreter (``python -m rcac_companion.cli``,
which is what the console script runs), warm: the first, untimed run fills the OS file cache
and numba's kernel cache. The figures are wall seconds from process start to exit, median
and minimum; compare trees within one run, these machines are noisy.

    python benchmarks/bench_startup.py                      # this tree
    python benchmarks/bench_startup.py --tree /tmp/before   # another checkout, same venv
    python benchmarks/bench_startup.py --imports            # the slowest imports of learn

``--tree`` puts that checkout first on PYTHONPATH, so two revisions can be compared with one
interpreter (``git worktree add /tmp/before REV``). Targets: ``--help`` <= 0.3 s,
``learn --no-plots`` <= 0.8 s. The last row, a process that runs one numba-cached one-line
function, is the floor under ``learn``: numba's import, its target's first initialization
and one cache load, which none of our code sets.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS_S = {"--help": 0.3, "learn --no-plots": 0.8, "numba floor": None}
# What any process that runs one numba-cached function costs (import numba, its CPU target's
# first initialization, one cache load): the floor under learn, which no code of ours sets.
NUMBA_FLOOR = """
from numba import njit
@njit(cache=True)
def one_more(x):
    return x + 1.0
one_more(1.0)
"""


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def commands(out_dir: Path) -> dict[str, list[str]]:
    cli = [sys.executable, "-m", "rcac_companion.cli"]
    floor = out_dir / "numba_floor.py"
    floor.write_text(NUMBA_FLOOR)
    return {"--help": [*cli, "--help"],
            "learn --no-plots": [*cli, "learn", "--no-plots", "--out",
                                 str(out_dir / "gains.toml")],
            "numba floor": [sys.executable, str(floor)]}


def time_process(argv: list[str], env: dict[str, str], cwd: Path) -> float:
    """Wall seconds of one process from start to exit; a failure stops the benchmark."""
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"bench_startup: {' '.join(argv[2:])} failed: "
                         f"{done.stderr.strip().splitlines()[-1:]}")
    return seconds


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to time (default: this)")
    ap.add_argument("--repeat", type=int, default=7, help="timed runs per command (default 7)")
    ap.add_argument("--imports", action="store_true", help="also list learn's slowest imports")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    env = _env(args.tree.resolve())
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        for name, cmd in commands(cwd).items():
            time_process(cmd, env, cwd)  # warm: file cache, numba cache
            runs = [time_process(cmd, env, cwd) for _ in range(args.repeat)]
            results[name] = {"median_s": statistics.median(runs), "min_s": min(runs),
                             "target_s": TARGETS_S[name], "runs": len(runs)}
        imports = (slowest_imports(commands(cwd)["learn --no-plots"], env, cwd, 12)
                   if args.imports else [])
    if args.json:
        print(json.dumps({"tree": str(args.tree), "commands": results,
                          "slowest_imports": imports}, indent=2))
        return 0
    print(f"tree {args.tree}")
    for name, r in results.items():
        if r["target_s"] is None:
            print(f"  {name:33s} median {r['median_s']:.3f} s, min {r['min_s']:.3f} s "
                  f"(a one-line numba function alone)")
            continue
        verdict = "meets" if r["median_s"] <= r["target_s"] else "misses"
        print(f"  rcac-companion {name:18s} median {r['median_s']:.3f} s, min "
              f"{r['min_s']:.3f} s over {r['runs']} ({verdict} the {r['target_s']} s target)")
    for seconds, module in imports:
        print(f"  import {module:28s} {seconds:.3f} s cumulative")
    return 0


if __name__ == "__main__":
    sys.exit(main())

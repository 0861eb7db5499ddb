"""Where the test suite's time goes: per test, its wall time and the CPU time of its worker
process and the processes it waited for, per pytest-xdist worker; what the modules add up to;
which module fixtures ran on more than one worker (``xdist_group`` keeps a module's expensive
fixture on one).

Runs ``python -m pytest`` (the README's test command, this repository's ``addopts``) with a
small plugin that writes a line per test start and end to a folder of its own, then reads
them. The CPU of a test is its worker's ``time.process_time()`` (threads: the simulated
vehicle) plus ``RUSAGE_CHILDREN`` (subprocesses it waited for: ``fly``, with its
``mavsdk_server``); a flight paced at a speed factor waits on the wall clock, so its CPU/wall
is under 1, and the sum of CPU over the run's wall time is how many cores the suite kept busy.

    python benchmarks/suite_timeline.py                  # the whole suite
    python benchmarks/suite_timeline.py -- -n 3          # arguments after -- go to pytest
    python benchmarks/suite_timeline.py --top 40 --json  # more rows; a machine reads it

These machines are noisy: compare figures within one run, or runs close in time.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = textwrap.dedent('''
    import os, resource, time
    _out = None
    def _cpu():
        c = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + c.ru_utime + c.ru_stime
    def _write(kind, nodeid):
        global _out
        if _out is None:
            worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
            _out = open(os.path.join(os.environ["SUITE_TIMELINE_DIR"], worker + ".tsv"), "a",
                        buffering=1)
        _out.write(f"{kind}\\t{time.time():.3f}\\t{_cpu():.3f}\\t{nodeid}\\n")
    def pytest_runtest_logstart(nodeid, location):
        _write("S", nodeid)
    def pytest_runtest_logfinish(nodeid, location):
        _write("F", nodeid)
''')


def read_timeline(folder: Path) -> list[dict]:
    """One row per test: ``worker``, ``nodeid``, ``start_s`` (epoch), ``wall_s``, ``cpu_s``."""
    rows = []
    # with workers, the controller hears every test's start and end again: the workers' only
    for path in sorted(folder.glob("gw*.tsv")) or sorted(folder.glob("main.tsv")):
        started = {}
        for line in path.read_text().splitlines():
            kind, t, cpu, nodeid = line.split("\t", 3)
            if kind == "S":
                started[nodeid] = (float(t), float(cpu))
            elif nodeid in started:
                t0, c0 = started.pop(nodeid)
                rows.append({"worker": path.stem, "nodeid": nodeid, "start_s": t0,
                             "wall_s": float(t) - t0, "cpu_s": float(cpu) - c0})
    return rows


def summarize(rows: list[dict], wall_s: float, top: int) -> dict:
    """The slowest tests, the modules' sums, the busy time per worker and the modules whose
    first test on more than one worker took over a second (a fixture run once per worker)."""
    modules = collections.defaultdict(lambda: {"wall_s": 0.0, "cpu_s": 0.0, "tests": 0})
    first = collections.defaultdict(dict)
    workers = collections.defaultdict(float)
    for r in sorted(rows, key=lambda r: r["start_s"]):
        m = r["nodeid"].split("::")[0]
        modules[m]["wall_s"] += r["wall_s"]
        modules[m]["cpu_s"] += r["cpu_s"]
        modules[m]["tests"] += 1
        workers[r["worker"]] += r["wall_s"]
        first[m].setdefault(r["worker"], (r["nodeid"], r["wall_s"]))
    repeated = {m: {w: {"test": n, "wall_s": s} for w, (n, s) in d.items()}
                for m, d in first.items() if len(d) > 1 and max(s for _, s in d.values()) > 1.0}
    cpu = sum(r["cpu_s"] for r in rows)
    return {
        "wall_s": wall_s, "tests": len(rows), "sum_wall_s": sum(r["wall_s"] for r in rows),
        "sum_cpu_s": cpu, "cores_busy": cpu / wall_s if wall_s > 0 else None,
        "busy_per_worker_s": dict(workers),
        "slowest": sorted(rows, key=lambda r: -r["wall_s"])[:top],
        "modules": dict(sorted(modules.items(), key=lambda kv: -kv[1]["wall_s"])),
        "first_test_per_worker": repeated,
    }


def print_summary(s: dict, top: int) -> None:
    print(f"suite: {s['wall_s']:.1f} s wall, {s['tests']} tests; per test: wall "
          f"{s['sum_wall_s']:.0f} s, CPU {s['sum_cpu_s']:.0f} s "
          f"({s['cores_busy']:.2f} cores busy on average)")
    print("busy per worker: " + ", ".join(f"{w} {v:.0f} s"
                                          for w, v in sorted(s["busy_per_worker_s"].items())))
    print(f"\n{'wall s':>7} {'CPU s':>6} {'CPU/wall':>8}  worker  test (the {top} slowest)")
    for r in s["slowest"]:
        ratio = r["cpu_s"] / r["wall_s"] if r["wall_s"] > 0 else 0.0
        print(f"{r['wall_s']:7.1f} {r['cpu_s']:6.1f} {ratio:8.2f}  {r['worker']:>6}  "
              f"{r['nodeid']}")
    print(f"\n{'wall s':>7} {'CPU s':>6} {'tests':>5}  module")
    for m, v in list(s["modules"].items())[:top]:
        print(f"{v['wall_s']:7.1f} {v['cpu_s']:6.1f} {v['tests']:5d}  {m}")
    if s["first_test_per_worker"]:
        print("\nmodules started on more than one worker, the first test over 1 s (a module "
              "fixture run once per worker? xdist_group keeps it on one):")
        for m, d in s["first_test_per_worker"].items():
            print(f"  {m}: " + "; ".join(f"{w} {v['wall_s']:.1f} s {v['test'].split('::')[-1]}"
                                         for w, v in sorted(d.items())))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--top", type=int, default=25, help="rows of the slowest tests (25)")
    ap.add_argument("--json", action="store_true", help="the summary as JSON on stdout")
    args = ap.parse_args(own)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "suite_timeline_plugin.py").write_text(PLUGIN)
        env = dict(os.environ, SUITE_TIMELINE_DIR=str(folder),
                   PYTHONPATH=os.pathsep.join(filter(None, [str(folder),
                                                            os.environ.get("PYTHONPATH")])))
        t0 = time.time()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "suite_timeline_plugin",
                               *extra], cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.time() - t0
        rows = read_timeline(folder)
    tail = [ln for ln in proc.stdout.splitlines() if ln.strip()][-1:]
    summary = summarize(rows, wall, args.top)
    summary["pytest_exit_code"] = proc.returncode
    summary["pytest_last_line"] = tail[0] if tail else ""
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"pytest: {summary['pytest_last_line']} (exit code {proc.returncode})")
        print_summary(summary, args.top)
    return 0 if proc.returncode in (0, 5) else 1


if __name__ == "__main__":
    raise SystemExit(main())

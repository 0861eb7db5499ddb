"""Start-up: heavy libraries load only in the command that needs them (issue 11).

Each check runs a fresh interpreter and reads ``sys.modules`` at its end, so an import added
at the top of a shared module fails here rather than slowing every command down. The times
themselves are measured by ``benchmarks/bench_startup.py``, not here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("scipy", "scipy.signal", "matplotlib", "mavsdk", "rerun", "numba", "pymavlink",
         "mcap", "pyulog", "rotorpy")


def modules_after(code: str, tmp_path: Path) -> set[str]:
    """Top-level and heavy module names loaded once ``code`` has run in a new process."""
    probe = (f"import sys, json\n{code}\n"
             "print(json.dumps(sorted(m for m in sys.modules)))")
    env = dict(os.environ, PYTHONPATH=str(ROOT), RCAC_COMPANION_LOGS=str(tmp_path))
    done = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return set(json.loads(done.stdout.strip().splitlines()[-1]))


def test_help_loads_none_of_the_heavy_libraries(tmp_path):
    loaded = modules_after(
        "from rcac_companion.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass", tmp_path)
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_every_subcommand_help_loads_none_of_the_heavy_libraries(tmp_path):
    loaded = modules_after(
        "import argparse, contextlib, io\n"
        "from rcac_companion.cli import build_parser, main\n"
        "sub = next(a for a in build_parser()._actions\n"
        "           if isinstance(a, argparse._SubParsersAction))\n"
        "assert len(sub.choices) >= 8, sorted(sub.choices)\n"
        "for name in sub.choices:\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try:\n"
        "            main([name, '--help'])\n"
        "        except SystemExit:\n"
        "            pass\n", tmp_path)
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_learn_without_plots_loads_no_scipy_signal_matplotlib_or_flight_code(
        tmp_path):
    loaded = modules_after(
        "from rcac_companion.cli import main\n"
        f"main(['learn', '--duration', '1', '--no-plots', '--out', {str(tmp_path / 'g.toml')!r}])",
        tmp_path)
    # numba only when learn's kernels run just in time (not precompiled: sim/aot.py)
    from sim import aot

    precompiled = aot.status("rcac_companion.learning.learn").precompiled
    assert ("numba" in loaded) is not precompiled
    assert "rcac_companion.learning.learn" in loaded  # the probe sees what learn loads
    unwanted = {"scipy.signal", "matplotlib", "mavsdk", "rerun", "pymavlink", "mcap", "pyulog"}
    assert not loaded & unwanted, sorted(loaded & unwanted)

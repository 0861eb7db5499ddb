"""Install step: compile the closed loops ahead of time, so the first run does not (sim/aot.py).

hatchling runs this hook when pip builds the project, for ``pip install -e .`` and for a
wheel alike. Each group of :data:`KERNEL_GROUPS` is compiled in a process of its own (the
groups in parallel), with the numba of the build environment, into one extension module per
module, beside it. A build that fails (no C compiler, say) is reported and skipped, never an
install error: those kernels are then compiled just in time on first use, as numba always
did.

In a checkout, ``python hatch_build.py`` compiles them in place with this interpreter (after
editing a kernel's sources, for instance: the edited module runs just in time until then).
``RCAC_COMPANION_NO_AOT=1`` skips the step.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent
KERNEL_GROUPS = (
    # the simulated vehicle (fly, sim-vehicle, params), then validate's target flights, which
    # share the PX4-like cascade: one process compiles it once for both
    ("sim.vehicle_model", "rcac_companion.transfer.target"),
    ("rcac_companion.learning.learn",),  # learn, tune
)
"""Every module that declares kernels (``sim.aot.kernel``); tests/test_aot.py checks the list."""
KERNEL_MODULES = tuple(m for group in KERNEL_GROUPS for m in group)


def build_kernels(groups=KERNEL_GROUPS, workers: int | None = None, say=print) -> list[Path]:
    """Compile each group's kernels in a fresh process, the groups in parallel; returns the
    built extensions. A group that fails is reported through ``say`` and left to the
    just-in-time path."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env.pop("RCAC_COMPANION_JIT", None)

    def one(group: tuple[str, ...]) -> list[Path]:
        done = subprocess.run([sys.executable, "-m", "sim.aot", "--build", "--if-stale", *group],
                              cwd=ROOT, env=env, capture_output=True, text=True)
        # sim.aot prints "MODULE: FILE in N s" or "MODULE: FILE is current" per module built
        reports = dict(line.split(": ", 1) for line in done.stdout.splitlines() if ": " in line)
        built = [m for m in group if m in reports]
        for module in group:
            if module not in reports:
                last = (done.stderr.strip().splitlines() or ["no output"])[-1]
                say(f"rcac-companion: {module}: not precompiled ({last}); it compiles on "
                    "first use")
            elif reports[module].endswith("is current"):
                say(f"rcac-companion: {module}: current, not compiled again")
            else:
                say(f"rcac-companion: {module}: precompiled, {reports[module].split(' in ')[-1]}")
        return [_extension(m) for m in built]

    with ThreadPoolExecutor(max_workers=workers or min(len(groups), os.cpu_count() or 1)) as ex:
        return [p for paths in ex.map(one, groups) for p in paths]


def _extension(module: str) -> Path:
    """The extension built for ``module`` by this Python (its ABI suffix)."""
    package, _, leaf = module.rpartition(".")
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    return ROOT.joinpath(*package.split("."), f"_{leaf}_aot{suffix}")


try:
    from hatchling.builders.hooks.plugin.interface import BuildHookInterface
except ImportError:  # run as a script, outside a build
    BuildHookInterface = object


class KernelBuildHook(BuildHookInterface):
    """hatchling's build hook: precompile the kernels; a wheel then carries them."""

    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict) -> None:
        if os.environ.get("RCAC_COMPANION_NO_AOT", "") not in ("", "0"):
            return
        t0 = time.perf_counter()
        built = build_kernels(say=lambda line: print(line, file=sys.stderr, flush=True))
        print(f"rcac-companion: {len(built)} of {len(KERNEL_MODULES)} kernel modules "
              f"precompiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if version == "editable" or not built:
            return  # an editable install imports them from the checkout
        # a wheel: ship the extensions and their manifests (git ignores them) and say that
        # this wheel is for this platform and Python only
        for ext in built:
            for path in (ext, ext.parent / (ext.name.split(".")[0] + ".json")):
                build_data["force_include"][str(path)] = path.relative_to(ROOT).as_posix()
        build_data["pure_python"] = False
        build_data["infer_tag"] = True


if __name__ == "__main__":
    t0 = time.perf_counter()
    done = build_kernels(groups=tuple((m,) for m in sys.argv[1:]) or KERNEL_GROUPS)
    print(f"{len(done)} kernel modules precompiled in {time.perf_counter() - t0:.0f} s")

"""Kernels compiled ahead of time (sim/aot.py, hatch_build.py): the just-in-time numbers bit
for bit, never stale code, every kernel module built by the install, and no numba in a run
on precompiled kernels."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim import aot

ROOT = Path(__file__).resolve().parents[1]


def _hatch_build():
    spec = importlib.util.spec_from_file_location("hatch_build", ROOT / "hatch_build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(ROOT), **env))


def modules_declaring_kernels() -> set[str]:
    """Modules with a module-level ``... = kernel(...)`` (sim.aot's), read from the source."""
    found = set()
    for pkg in aot.PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in tree.body:
                if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Call)
                        and isinstance(node.value.func, ast.Name)
                        and node.value.func.id == "kernel"):
                    found.add(".".join(path.relative_to(ROOT).with_suffix("").parts))
    return found


def test_the_install_builds_every_module_that_declares_kernels():
    declared = modules_declaring_kernels()
    assert declared == set(_hatch_build().KERNEL_MODULES)
    assert len(declared) == 3  # learn, target, vehicle_model: the scan itself works


def test_kernel_modules_import_with_only_numpy_and_numba_as_in_the_build_environment():
    # pip builds in an isolated environment holding numba, numpy, setuptools and hatchling:
    # a kernel module that imports scipy, tomli_w or rich at its top would not be built
    blocker = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('scipy', 'tomli_w', 'rich', 'matplotlib'):\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n")
    imports = "".join(f"import {m}\n" for m in _hatch_build().KERNEL_MODULES)
    done = _run(blocker + imports + "print('ok')")
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


def test_stale_reason_names_the_source_that_changed(tmp_path):
    (tmp_path / "sim").mkdir()
    a, b = tmp_path / "sim" / "a.py", tmp_path / "sim" / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    old = sys.modules.copy()
    manifest = {"version": aot.MANIFEST_VERSION,
                "sources": {"sim/a.py": aot._sha256(a), "sim/b.py": aot._sha256(b)}}
    assert aot.stale_reason(manifest, tmp_path) == ""
    b.write_text("y = 3\n")
    assert aot.stale_reason(manifest, tmp_path) == "stale: sim/b.py changed since it was built"
    a.unlink()
    assert "sim/a.py and 1 more" in aot.stale_reason(manifest, tmp_path)
    assert "another version" in aot.stale_reason({**manifest, "version": 0}, tmp_path)
    assert sys.modules.keys() == old.keys()


def test_source_closure_lists_what_a_module_imports_and_nothing_else():
    # hatch_build.py lies under the root but in no package: not a source of a kernel
    done = _run("import sim.rotations, json, hatch_build\nfrom sim import aot\n"
                "print(json.dumps(aot.source_closure()))")
    assert done.returncode == 0, done.stderr
    closure = json.loads(done.stdout)
    assert set(closure) == {"sim/__init__.py", "sim/aot.py", "sim/rotations.py"}
    assert closure["sim/rotations.py"] == aot._sha256(ROOT / "sim" / "rotations.py")


def test_lazy_njit_imports_numba_only_when_a_function_is_first_needed():
    code = (
        "import sys, math\n"
        "from sim import rotations\n"
        "before = 'numba' in sys.modules\n"
        "r = rotations.quat_to_rotation(math.cos(0.3), 0.0, 0.0, math.sin(0.3))\n"
        "expected = rotations.quat_to_rotation.py_func(math.cos(0.3), 0.0, 0.0, "
        "math.sin(0.3))\n"
        "print(before, 'numba' in sys.modules, r == expected)\n")
    done = _run(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True", "True"]


def test_lazy_dispatcher_types_inlines_pickles_and_exposes_numbas_attributes():
    def _twice(x):
        return 2.0 * x

    twice = aot.njit(inline="always")(_twice)
    ns = {"twice": twice}
    exec("def quadruple(x):\n    return twice(twice(x))\n", ns)
    quadruple = aot.njit(ns["quadruple"])
    assert twice._dispatcher is None  # nothing made yet
    assert quadruple(1.5) == 6.0
    assert len(quadruple.signatures) == 1  # numba's attribute, through the lazy object
    assert twice.targetoptions == {"inline": "always"}
    # the inliner took twice's body: quadruple compiled without a call to twice's dispatcher
    assert twice._dispatcher is None or not twice._dispatcher.signatures
    from sim import rotations
    assert pickle.loads(pickle.dumps(rotations.quat_to_rotation)) is rotations.quat_to_rotation


def test_a_call_that_does_not_fit_the_signature_runs_just_in_time():
    def _add(a, b):
        return a + b

    jit = aot.njit(_add)
    k = aot.Kernel(jit, "f8(f8, f8)")

    def refuses(*args):
        raise TypeError("can't unbox")

    k._call = refuses
    assert k(1.0, 2.0) == 3.0
    assert k.fallbacks == 1


def test_forcing_jit_is_reported_by_status():
    done = _run("from sim import aot\nimport sim.vehicle_model\n"
                "s = aot.status('sim.vehicle_model')\nprint(s.precompiled, s.reason)",
                RCAC_COMPANION_JIT="1")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False RCAC_COMPANION_JIT is set"


def _require_precompiled(module: str):
    importlib.import_module(module)
    s = aot.status(module)
    if not s.precompiled:
        pytest.skip(f"{module} runs just in time here ({s.reason}); `pip install -e .` or "
                    "`python hatch_build.py` precompiles it (CI checks that it did)")


def _both_ways(kernels, run):
    """``run()`` once on the precompiled kernels and once with them forced just in time."""
    first = run()
    saved = [k._call for k in kernels]
    try:
        for k in kernels:
            k._call = k.jit
        second = run()
    finally:
        for k, call in zip(kernels, saved):
            k._call = call
    assert all(k.fallbacks == 0 for k in kernels)
    return first, second


@pytest.mark.slow
@pytest.mark.parametrize("integrator", ["dopri5", "rk4"])
def test_precompiled_learning_equals_just_in_time_bit_for_bit(integrator):
    _require_precompiled("rcac_companion.learning.learn")
    from rcac_companion.learning import learn
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    loop = learn.ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    kernels = [learn.dopri5_kernel, learn.rk4_kernel, learn.rhs_kernel]
    aot_run, jit_run = _both_ways(kernels, lambda: learn.simulate(loop, 10.0,
                                                                  integrator=integrator))
    assert np.array_equal(aot_run.outputs, jit_run.outputs)
    assert np.array_equal(aot_run.final_state, jit_run.final_state)
    x = loop.initial_state()
    a, j = _both_ways(kernels, lambda: loop.outputs(0.5, x))
    assert np.array_equal(a, j) and np.isfinite(a).all()


@pytest.mark.slow
def test_precompiled_target_flights_equal_just_in_time_bit_for_bit():
    _require_precompiled("rcac_companion.transfer.target")
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer import target
    from sim.vehicles import get_vehicle

    scenario = target.TargetScenario(load_mission("helix"), get_vehicle("x500"), duration_s=12.0)
    law_gains = np.array([[1.6, 2.4, 0.15], [1.6, 2.6, 0.17], [2.0, 2.8, 0.0],
                          [1.1, 0.11, 0.57], [1.1, 0.14, 0.33], [0.08, 0.07, 0.08]])
    for controller in (target.TargetController("baseline", target.ControllerKind.PX4, {}),
                       target.TargetController("law", target.ControllerKind.PPI,
                                               gains=law_gains)):
        a, j = _both_ways([target.target_loop_kernel],
                          lambda c=controller: target.fly_target(scenario, c, seed=1))
        assert np.array_equal(a.position, j.position) and a.t.size > 100


@pytest.mark.slow
def test_precompiled_vehicle_frames_equal_just_in_time_bit_for_bit():
    _require_precompiled("sim.vehicle_model")
    from sim import vehicle_model
    from sim.vehicles import get_vehicle

    def fly():
        m = vehicle_model.VehicleModel(get_vehicle("x500"), seed=3)
        m.set_active(True)
        m.set_setpoint(vehicle_model.Setpoint((0.5, 0.0, -2.0)))
        for _ in range(300):
            m.advance_frame()
        return m.x.copy()

    a, j = _both_ways([vehicle_model.advance_kernel], fly)
    assert np.array_equal(a, j) and a[2] < -0.5  # it climbed: the frames did fly


def test_learn_on_precompiled_kernels_never_imports_numba(tmp_path):
    _require_precompiled("rcac_companion.learning.learn")
    done = _run("import sys\nfrom rcac_companion.cli import main\n"
                f"main(['learn', '--duration', '2', '--no-plots', '--out', "
                f"{str(tmp_path / 'g.toml')!r}])\n"
                "print('numba' in sys.modules)", RCAC_COMPANION_LOGS=str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"


CALLER = '''from pkgx.callee import value
from sim.aot import njit


@njit(cache=True)
def total():
    return value() + 1
'''
CALLEE = '''from sim.aot import njit


@njit(cache=True, inline="always")
def value():
    return {}
'''
RUN_CALLER = ("import sys; sys.path.insert(0, {root!r}); from sim import aot; "
              "aot.ROOT = __import__('pathlib').Path({root!r}); aot.PACKAGES = ('pkgx',); "
              "from pkgx.caller import total; print(total())")


def test_a_cached_jit_function_recompiles_when_a_file_compiled_into_it_changes(tmp_path):
    """numba's cache checks only the cached function's own file; ours also stamps the files
    its module imports: the caller, cached with the callee inlined, must see the callee's
    edit (with numba's own stamp it printed the old 11 again)."""
    pkg = tmp_path / "pkgx"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(CALLER)
    (pkg / "callee.py").write_text(CALLEE.format(10))
    code = RUN_CALLER.format(root=str(tmp_path))
    first = _run(code, NUMBA_CACHE_DIR="")
    assert first.returncode == 0, first.stderr
    assert first.stdout.split() == ["11"]
    assert list((pkg / "__pycache__").glob("caller.total-*.nbi")), "nothing was cached"
    (pkg / "callee.py").write_text(CALLEE.format(20))
    second = _run(code, NUMBA_CACHE_DIR="")
    assert second.returncode == 0, second.stderr
    assert second.stdout.split() == ["21"]


def test_the_closure_digest_covers_what_a_module_imports_and_nothing_else(tmp_path,
                                                                           monkeypatch):
    pkg = tmp_path / "pkgx"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\nimport numpy\n")
    (pkg / "b.py").write_text("from pkgx.c import thing\n")
    (pkg / "c.py").write_text("thing = 1\n")
    (pkg / "d.py").write_text("other = 1\n")
    monkeypatch.setattr(aot, "PACKAGES", ("pkgx",))

    def digest():
        aot._CLOSURES.clear()
        aot._IMPORTS.clear()
        return aot.closure_digest(pkg / "a.py", tmp_path)

    before = digest()
    (pkg / "d.py").write_text("other = 2\n")      # not imported by a
    assert digest() == before
    (pkg / "c.py").write_text("thing = 2\n")      # imported through b
    assert digest() != before
    assert aot.closure_digest(Path(np.__file__), tmp_path) == ""

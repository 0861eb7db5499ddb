"""Ahead-of-time compiled kernels: the closed loops compiled at install, not at first use.

The closed loops of learning (``rcac_companion.learning.learn``), of ``validate``'s target
flights (``rcac_companion.transfer.target``) and of the simulated vehicle
(:mod:`sim.vehicle_model`) are numba functions. Compiled just in time, each costs 8-25 s
the first time it runs on a machine (a cold cache), which is the first run a new user
makes; afterwards numba loads it from its cache under ``__pycache__`` in about 0.5 s.

:func:`kernel` declares such a function, with the one type signature its callers use, as a
kernel of its module. The install (``hatch_build.py``; in a checkout ``python
hatch_build.py`` does the same in place) compiles each module's kernels with
``numba.pycc`` into an extension module beside the module, ``_<module>_aot.<abi>.so``,
and writes ``_<module>_aot.json``: the sha256 of every source file of this project that
the module imports, and the numba that compiled it. At run time a kernel calls the
precompiled function when that extension imports and every source it lists is unchanged;
otherwise (not built, a source edited since, an extension that will not load) it calls
the numba function, compiled just in time and cached as before, so an edited checkout
never runs stale code. numba's own cache checks only the file of the function it compiled,
not the files of the functions compiled into it (an edit to ``px4_ready.py`` left the
cached ``closed_loop_rhs`` of ``learn.py`` with the old projection inlined), so the
just-in-time functions of this project are cached with a stamp that also covers every
project source their module imports, directly or not (:func:`closure_digest`). The
precompiled kernels are the same numba code through the same compiler: their results are
bit for bit those of the just-in-time ones (tested).

``RCAC_COMPANION_JIT=1`` in the environment makes every kernel use the just-in-time
function (the mutation run; the tests of both paths).

The modules write their numba functions with this module's :func:`njit`, numba's own made
when first needed (called from Python, or compiled into another numba function), so that a
run on precompiled kernels never imports numba: numba's import and its CPU target's first
initialization are 0.6-0.7 s of every process that touches a numba function, more than a
whole learning run.

    python -m sim.aot [MODULE...]     # which kernels run precompiled, and why not
    python -m sim.aot --require MODULE...   # ... and exit 1 unless all of them do
    python -m sim.aot --build MODULE...     # compile their kernels (what the install runs)
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
"""Where the packages live (a checkout, or site-packages): source paths are relative to it."""
PACKAGES = ("rcac_companion", "sim")
FORCE_JIT_ENV = "RCAC_COMPANION_JIT"
MANIFEST_VERSION = 1


@dataclass(frozen=True)
class ExtensionStatus:
    """Whether a module's kernels run precompiled.

    Attributes:
        module: the source module (dotted name).
        precompiled: True when its extension is loaded and current.
        reason: why not ('' when precompiled): not built, stale (which file changed), the
            import error, or the environment variable.
    """

    module: str
    precompiled: bool
    reason: str = ""


class LazyDispatcher:
    """A function written with :func:`njit`: numba's dispatcher, made on first need.

    Python calls go to the dispatcher; numba, compiling a function that calls this one,
    types it through ``_numba_type_`` and inlines it through ``targetoptions`` and
    ``py_func`` as it would the dispatcher itself. Any other attribute (``signatures``,
    ``stats``, ...) is the dispatcher's.
    """

    def __init__(self, py_func: Callable, options: dict[str, Any]) -> None:
        self.py_func = py_func
        self.targetoptions = dict(options)  # numba's inliner reads "inline" here
        self._dispatcher = None
        for name in ("__module__", "__name__", "__qualname__", "__doc__"):
            setattr(self, name, getattr(py_func, name))

    @property
    def dispatcher(self):
        """The numba dispatcher (imports numba the first time); a cached one's cache is
        stamped with its module's import closure (:func:`closure_digest`)."""
        if self._dispatcher is None:
            from numba import config
            from numba import njit as numba_njit

            saved = getattr(config, "CACHE_LOCATOR_CLASSES", None)
            if self.targetoptions.get("cache") and saved is not None and not saved:
                config.CACHE_LOCATOR_CLASSES = STAMPED_LOCATORS
            try:
                self._dispatcher = numba_njit(**self.targetoptions)(self.py_func)
            finally:
                if saved is not None:
                    config.CACHE_LOCATOR_CLASSES = saved
        return self._dispatcher

    @property
    def _numba_type_(self):
        from numba import typeof

        return typeof(self.dispatcher)

    def __call__(self, *args, **kwargs):
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("_dispatcher", "py_func", "targetoptions"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __reduce__(self):  # pickled by name, as a module-level function is
        return (_module_attribute, (self.__module__, self.__qualname__))

    def __repr__(self) -> str:
        made = "made" if self._dispatcher is not None else "not made yet"
        return f"<numba function {self.__module__}.{self.__qualname__} ({made})>"


_CLOSURES: dict[Path, str] = {}   # per process: the sources do not change under a run
_IMPORTS: dict[Path, set[Path]] = {}


def _imported_files(path: Path, root: Path) -> set[Path]:
    """The project source files ``path`` imports (absolute or relative imports of modules of
    :data:`PACKAGES` under ``root``; a ``from a.b import c`` counts ``a/b/c.py`` when that is
    a module, else ``a/b``'s)."""
    import ast

    def resolve(dotted: str) -> Path | None:
        if not dotted or dotted.split(".")[0] not in PACKAGES:
            return None
        base = root.joinpath(*dotted.split("."))
        for candidate in (base.with_suffix(".py"), base / "__init__.py"):
            if candidate.is_file():
                return candidate
        return None

    try:
        tree = ast.parse(path.read_text(), str(path))
    except (OSError, SyntaxError, ValueError):
        return set()
    rel = path.relative_to(root).with_suffix("")
    package = list(rel.parts[:-1])  # a module's package; an __init__'s own
    out: set[Path] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = package[:len(package) - (node.level - 1)] if node.level > 1 else package
                module = ".".join([*head, *(node.module.split(".") if node.module else [])])
            else:
                module = node.module or ""
            names = [module] + [f"{module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            found = resolve(name)
            if found is not None:
                out.add(found)
    return out


def closure_digest(py_file: str | Path, root: Path | None = None) -> str:
    """sha256 over every project source that ``py_file`` imports, directly or through other
    project modules, itself included: what a numba function of that file may have compiled
    into it. '' for a file outside the project's packages (``root``: :data:`ROOT`)."""
    root = ROOT if root is None else root
    path = Path(py_file).resolve()
    if not (path.is_relative_to(root) and path.relative_to(root).parts[0] in PACKAGES):
        return ""
    if path in _CLOSURES:
        return _CLOSURES[path]
    seen, todo = set(), [path]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        if f not in _IMPORTS:
            _IMPORTS[f] = _imported_files(f, root)
        todo.extend(_IMPORTS[f] - seen)
    h = hashlib.sha256()
    for f in sorted(seen):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + _sha256(f).encode())
    _CLOSURES[path] = h.hexdigest()
    return _CLOSURES[path]


def _stamped(base: type) -> type:
    class Stamped(base):
        """numba's locator, with the source stamp extended by the import closure's digest:
        a cached function whose callees' files changed is stale, as when its own did."""

        def get_source_stamp(self):
            return (super().get_source_stamp(), closure_digest(self._py_file))

    Stamped.__name__ = Stamped.__qualname__ = f"Stamped{base.__name__}"
    return Stamped


def __getattr__(name: str):
    # the stamped locators, made on first need: numba resolves them by name
    # (STAMPED_LOCATORS) only while making a cached dispatcher, so numba is imported by then
    if name.startswith("Stamped") and name.endswith("Locator"):
        from numba.core import caching

        cls = _stamped(getattr(caching, name.removeprefix("Stamped")))
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


STAMPED_LOCATORS = ",".join(f"sim.aot.Stamped{name}" for name in (
    "UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")) + \
    ",IPythonCacheLocator,ZipCacheLocator"
"""numba's locator list (``NUMBA_CACHE_LOCATOR_CLASSES``) for this project's cached
functions: its first three stamped with the import closure, in numba's own order."""


def _module_attribute(module: str, qualname: str):
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def njit(function: Callable | None = None, **options: Any):
    """``numba.njit`` with the same options, deferred (see :class:`LazyDispatcher`):
    ``@njit`` or ``@njit(cache=True, inline="always")``."""
    if function is not None:
        return LazyDispatcher(function, options)
    return lambda f: LazyDispatcher(f, options)


_KERNELS: dict[str, list[Kernel]] = {}
_STATUS: dict[str, ExtensionStatus] = {}
_EXTENSIONS: dict[str, object | None] = {}


def extension_name(module: str) -> str:
    """The extension module that holds ``module``'s precompiled kernels
    (``a.b.learn`` -> ``a.b._learn_aot``)."""
    package, _, leaf = module.rpartition(".")
    return f"{package}._{leaf}_aot" if package else f"_{leaf}_aot"


def _manifest_path(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ImportError(f"no module {module}")
    leaf = module.rpartition(".")[2]
    return Path(spec.origin).with_name(f"_{leaf}_aot.json")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def stale_reason(manifest: dict, root: Path = ROOT) -> str:
    """Why an extension built with ``manifest`` may not run the sources under ``root`` now
    ('' if it may): another manifest format, or the first source that changed (or went)."""
    if manifest.get("version") != MANIFEST_VERSION:
        return "built by another version of this mechanism"
    changed = [rel for rel, digest in manifest["sources"].items()
               if not (root / rel).is_file() or _sha256(root / rel) != digest]
    if not changed:
        return ""
    more = f" and {len(changed) - 1} more" if len(changed) > 1 else ""
    return f"stale: {changed[0]}{more} changed since it was built"


def _load(module: str) -> object | None:
    """The current extension of ``module``, or None (the reason goes to ``_STATUS``)."""
    if module in _EXTENSIONS:
        return _EXTENSIONS[module]
    ext, reason = None, ""
    if os.environ.get(FORCE_JIT_ENV, "") not in ("", "0"):
        reason = f"{FORCE_JIT_ENV} is set"
    else:
        try:
            reason = stale_reason(json.loads(_manifest_path(module).read_text()))
            if not reason:
                ext = importlib.import_module(extension_name(module))
        except FileNotFoundError:
            reason = "not built"
        except Exception as exc:  # a broken or foreign extension: the JIT path still works
            reason = f"cannot load: {type(exc).__name__}: {exc}"
            ext = None
    _EXTENSIONS[module] = ext
    _STATUS[module] = ExtensionStatus(module, ext is not None, reason)
    return ext


class Kernel:
    """A numba function that runs precompiled when it can.

    Args:
        jit_function: the :func:`njit` function; numba code keeps calling it directly.
        signature: its one numba signature, e.g. ``"void(f8[::1], i8)"``: the types its
            Python callers pass (C-contiguous arrays, int64, float64, bool).

    Calling the kernel calls the precompiled function if its module's extension is current
    (see the module docstring), else ``jit_function``. A call whose arguments do not fit the
    signature falls back to ``jit_function`` and is counted in ``fallbacks``.
    """

    def __init__(self, jit_function, signature: str) -> None:
        self.jit = jit_function
        self.signature = " ".join(signature.split())
        self.name = jit_function.py_func.__name__
        self.module = jit_function.py_func.__module__
        self.fallbacks = 0
        self._call: Callable | None = None
        _KERNELS.setdefault(self.module, []).append(self)

    def __call__(self, *args):
        call = self._call if self._call is not None else self._resolve()
        if call is self.jit:
            return call(*args)
        try:
            return call(*args)
        except TypeError:
            # the arguments do not fit the compiled signature (a layout or type the install
            # did not compile for): numba compiles one that does
            self.fallbacks += 1
            return self.jit(*args)

    def _resolve(self) -> Callable:
        ext = _load(self.module)
        fn = getattr(ext, self.name, None) if ext is not None else None
        self._call = fn if fn is not None else self.jit
        return self._call

    @property
    def precompiled(self) -> bool:
        """True when calls go to the precompiled function."""
        return (self._call if self._call is not None else self._resolve()) is not self.jit

    def __repr__(self) -> str:
        state = "precompiled" if self.precompiled else "just in time"
        return f"<kernel {self.module}.{self.name} ({state})>"


def kernel(jit_function, signature: str) -> Kernel:
    """Declare ``jit_function`` a kernel of its module, compiled ahead of time for
    ``signature`` (see :class:`Kernel`)."""
    return Kernel(jit_function, signature)


def status(module: str) -> ExtensionStatus:
    """Whether ``module``'s kernels run precompiled, and why not (imports nothing else)."""
    _load(module)
    return _STATUS[module]


def jit_cache_warm(function: LazyDispatcher) -> bool | None:
    """Whether numba's cache holds a current compilation of ``function`` (so running it just
    in time loads rather than compiles); None if that cannot be told. Reads numba's cache
    index through numba's internals, so it is a hint for what to tell a user, never a
    condition for what to run."""
    try:
        return bool(function.dispatcher._cache._cache_file._load_index())
    except Exception:
        return None


def kernels(module: str) -> list[Kernel]:
    """The kernels ``module`` declared (the module must have been imported)."""
    return list(_KERNELS.get(module, []))


def source_closure(root: Path = ROOT) -> dict[str, str]:
    """sha256 of every source file of this project's packages imported so far, by path
    relative to ``root``: what an extension built now depends on."""
    out = {}
    for mod in list(sys.modules.values()):
        path = getattr(mod, "__file__", None)
        if not path:
            continue
        path = Path(path).resolve()
        if path.suffix == ".py" and path.is_relative_to(root) and \
                path.relative_to(root).parts[0] in PACKAGES:
            out[path.relative_to(root).as_posix()] = _sha256(path)
    return dict(sorted(out.items()))


def current_build(module: str) -> Path | None:
    """``module``'s extension if it was built from the sources as they are now, by the numba
    importable here (so building again would give the same); else None."""
    try:
        path = _manifest_path(module)
        manifest = json.loads(path.read_text())
        from numba import __version__ as numba_version
    except (FileNotFoundError, ImportError, ValueError):
        return None
    extension = path.with_name(manifest.get("extension", "?"))
    if stale_reason(manifest) or manifest.get("numba") != numba_version or \
            not extension.is_file():
        return None
    return extension


def build(module: str, cpu: str = "", verbose: bool = False) -> Path:
    """Compile ``module``'s kernels into its extension beside it; returns the extension's
    path. Run it in a fresh process (``python -m sim.aot --build MODULE...``): the manifest
    lists the sources imported so far, which in a fresh process are the module's own (and
    those of the modules built before it in that process: a superset, never too few).

    ``cpu``: LLVM's CPU name ('' for the architecture's generic baseline, which runs on any
    machine of that architecture; ``host`` for this machine's).
    """
    import warnings

    import numba
    from numba.core.errors import NumbaPendingDeprecationWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
        from numba.pycc import CC
        from numba.pycc.platform import external_compiler_works

    if not external_compiler_works():
        raise RuntimeError("no working C compiler (numba.pycc links the extension with one: "
                           "install gcc or clang)")

    mod = importlib.import_module(module)
    declared = kernels(module)
    if not declared:
        raise ValueError(f"{module} declares no kernels")
    sources = source_closure()
    out_dir = Path(mod.__file__).resolve().parent
    base = extension_name(module).rpartition(".")[2]
    cc = CC(base)
    cc.output_dir = str(out_dir)
    cc.target_cpu = cpu
    cc.verbose = verbose
    for k in declared:
        cc.export(k.name, k.signature)(k.jit.py_func)
    t0 = time.perf_counter()
    cc.compile()
    seconds = time.perf_counter() - t0
    extension = out_dir / cc.output_file
    manifest = {
        "version": MANIFEST_VERSION, "module": module, "extension": extension.name,
        "kernels": {k.name: k.signature for k in declared}, "sources": sources,
        "numba": numba.__version__, "python": sys.version.split()[0],
        "cpu": cpu or "generic", "compile_s": round(seconds, 2),
        "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = _manifest_path(module)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, path)
    return extension


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m sim.aot", description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help="modules to report (default: those built here)")
    ap.add_argument("--build", action="store_true", help="compile the modules' kernels")
    ap.add_argument("--if-stale", action="store_true",
                    help="with --build: skip a module whose extension is current")
    ap.add_argument("--cpu", default="", help="LLVM CPU name (default: generic)")
    ap.add_argument("--require", action="store_true",
                    help="exit 1 unless every module reported runs precompiled")
    args = ap.parse_args(argv)
    if args.build:
        for module in args.modules:
            t0 = time.perf_counter()
            path = current_build(module) if args.if_stale else None
            if path is not None:
                print(f"{module}: {path.name} is current", flush=True)
                continue
            try:
                path = build(module, args.cpu)
            except Exception as exc:  # one line: the install reports it and goes on
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                print(f"cannot precompile {module}: {first}", file=sys.stderr, flush=True)
                return 1
            print(f"{module}: {path.name} in {time.perf_counter() - t0:.1f} s", flush=True)
        return 0
    modules = args.modules or sorted(
        json.loads(p.read_text())["module"] for pkg in PACKAGES
        for p in (ROOT / pkg).rglob("_*_aot.json"))
    if not modules:
        print(f"no precompiled kernels under {ROOT} (pip install -e . builds them)")
    missing = 0
    for module in modules:
        s = status(module)
        missing += not s.precompiled
        print(f"{module}: " + ("precompiled" if s.precompiled else f"just in time ({s.reason})"))
    return 1 if args.require and (missing or not modules) else 0


if __name__ == "__main__":
    # the kernels register in sim.aot, not in this __main__ copy of it
    from sim import aot

    raise SystemExit(aot.main())

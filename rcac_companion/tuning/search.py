"""Hyperparameter search: which G_f, R_z, R_theta give good gains from one learning run.

A *search space* (TOML) names a base hyperparameter set and the dimensions that vary:

    base = "paper"                      # preset or path
    [dimensions.r_theta_xy]
    loops = ["x", "y"]
    field = "r_theta"                   # r_theta | r_z | pole_scale
    low = 1e1
    high = 1e6
    scale = "log"                       # log | linear
    points = 6                          # levels for the grid method
    [options]                           # fixed controller options (optional)
    velocity_feedforward = false

``pole_scale`` multiplies every pole of the loops' G_f (numerator unchanged).

Objectives (lower is better; a failed run scores ``inf`` with its reason, never crashes):

- ``source``: worst, over the missions and axes, of the learning run's RMS over its last
  20 s divided by the threshold (waypoint 5 cm per axis; helix and others 10 cm per axis and
  0.05 rad yaw). A score <= 1 meets every threshold.
- ``transfer``: worst, over the missions, of the frozen learned gains mapped to PX4
  parameters (matched, clamped) flown on the helix in the x500 target plant (60 s, seed 0),
  horizontal RMS after 10 s over the PX4 baseline's on the same flight.
- ``combined``: the larger of the source score and the transfer ratio / 1.3; a score <= 1
  meets the learning thresholds *and* transfers as PX4 parameters within 1.3x of the
  baseline.
- ``predicted-px4``: ``validate``'s prediction of the real flight: each mission is learned
  on the task's vehicle (its actuators, and the feedback lags of the task's environment,
  ``px4-gps`` by default; in the PX4-feasible set with ``px4_ready``), mapped as ``fly``
  applies it (matched, clamped where needed, the attitude margin step) and flown on the same
  mission in the target plant with that vehicle and environment (60 s, seed 0); the score is
  the worst, over the missions, of its horizontal RMS after 10 s over the PX4 baseline's on
  the same flight, both scored as a real flight's log is (PX4's estimate against the
  setpoint, as ``validate --against`` predicts real flights). How many values the mapping
  had to clamp, reverse or lower is recorded (``mapping_changes``).

Points are evaluated in chunks on an executor (serial, worker processes, or a Dask
cluster's Client); each result is appended to ``results.jsonl`` as it arrives, keyed by
the point, so a killed search resumes without redoing finished points. Evaluation is
deterministic, so every executor gives the same leaderboard.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.gains import LOOPS
from rcac_companion.learning.hyperparameters import (
    Hyperparameters,
    LoopHyperparameters,
    load_hyperparameters,
)
from sim.toml_fields import REQUIRED, Fields, read_toml

FIELDS = ("r_theta", "r_z", "pole_scale")
SCALES = ("log", "linear")
METHODS = ("grid", "random", "de")
OBJECTIVES = ("source", "transfer", "combined", "predicted-px4")
TRANSFER_TARGET = 1.3  # learned_px4 within 1.3x of the PX4 baseline's horizontal RMS
THRESHOLDS = {"waypoint": {"x": 0.05, "y": 0.05, "z": 0.05}}
DEFAULT_THRESHOLD = {"x": 0.10, "y": 0.10, "z": 0.10, "yaw": 0.05}
FAILED = math.inf
MAX_SEED = 2**32 - 1
"""Seeds are 32-bit: scipy's differential evolution seeds numpy's legacy generator."""
MAX_LEVELS = 1000
"""Most grid levels (``points``) of one dimension."""
DASK_CONNECT_TIMEOUT_S = 5.0  # Dask retries a refused connection until this passes [s]
MAX_GRID = 100_000
"""Most points of a whole grid searched without a budget (the CLI's largest --budget)."""


class SpaceError(RcacError, ValueError):
    """A search space file is missing, malformed or empty."""


@dataclass(frozen=True)
class Dimension:
    """One varying hyperparameter (see the module docstring)."""

    name: str
    loops: tuple[str, ...]
    field: str
    low: float
    high: float
    scale: str = "log"
    points: int = 5

    def value(self, u: float) -> float:
        """The value at ``u`` in [0, 1] of the range."""
        if self.scale == "log":
            lo, hi = math.log(self.low), math.log(self.high)
            return float(math.exp(lo + u * (hi - lo)))
        return float(self.low + u * (self.high - self.low))

    def levels(self) -> list[float]:
        return [self.value(u) for u in np.linspace(0.0, 1.0, self.points)]


@dataclass(frozen=True)
class SearchSpace:
    """Attributes: base hyperparameters, the dimensions, fixed controller options, source."""

    base: Hyperparameters
    dimensions: tuple[Dimension, ...]
    options: dict
    source: str

    def hyperparameters(self, values: dict[str, float], name: str = "tuned") -> Hyperparameters:
        """The base set with ``values`` (dimension name -> value) applied."""
        loops = dict(self.base.loops)
        for dim in self.dimensions:
            v = values[dim.name]
            for loop in dim.loops:
                lp = loops[loop]
                if dim.field == "r_theta":
                    loops[loop] = dataclasses.replace(lp, r_theta=(v, v, v))
                elif dim.field == "r_z":
                    loops[loop] = dataclasses.replace(lp, r_z=v)
                else:
                    loops[loop] = _scale_poles(lp, v)
        controller = dataclasses.replace(self.base.controller, **self.options)
        return dataclasses.replace(self.base, name=name, source=f"tune of {self.source}",
                                   description=f"found by rcac-companion tune in {self.source}",
                                   loops=loops, controller=controller, p0_reading="r_theta")


def _scale_poles(lp: LoopHyperparameters, factor: float) -> LoopHyperparameters:
    poles = np.roots(lp.gf_den) * factor
    den = np.real(np.poly(poles)) * lp.gf_den[0]
    return dataclasses.replace(lp, gf_den=tuple(float(c) for c in den))


def load_space(path: str | Path) -> SearchSpace:
    """Load and validate a search space file; raises :class:`SpaceError`."""
    path = Path(path)
    top = Fields(read_toml(path, SpaceError), str(path), SpaceError)
    base_name = top.string("base", "paper")
    dims_f = top.table_of("dimensions", REQUIRED)
    options_f = top.table_of("options")
    top.finish()
    try:
        base = load_hyperparameters(base_name)
    except RcacError as exc:
        raise SpaceError(f"{path}: base: {exc}") from None
    dims = []
    for name in dims_f.table:
        f = dims_f.table_of(name)
        loops = f.raw("loops", REQUIRED)
        if not isinstance(loops, list) or not loops or any(lp not in LOOPS for lp in loops):
            raise SpaceError(f"{f.where}: loops: expected a list of {', '.join(LOOPS)}, "
                             f"found {loops!r}")
        field = f.string("field", REQUIRED, choices=FIELDS)
        low = f.number("low", REQUIRED, positive=True)
        high = f.number("high", REQUIRED, positive=True)
        scale = f.string("scale", "log", choices=SCALES)
        points = f.number("points", 5.0, minimum=2.0)
        f.finish()
        if not low < high:
            raise SpaceError(f"{f.where}: empty range: low {low:g} must be below high {high:g}")
        if points != int(points):
            raise SpaceError(f"{f.where}: points: expected a whole number, found {points:g}")
        if points > MAX_LEVELS:
            raise SpaceError(f"{f.where}: points: at most {MAX_LEVELS}, found {points:g}")
        _check_range(f.where, field, low, high, [base.loops[lp] for lp in loops])
        dims.append(Dimension(name, tuple(loops), field, low, high, scale, int(points)))
    dims_f.finish()
    if not dims:
        raise SpaceError(f"{path}: [dimensions] is empty: nothing to search")
    options = {}
    if options_f is not None:
        for key in ("gravity_feedforward", "velocity_feedforward"):
            value = options_f.boolean(key)
            if value is not None:
                options[key] = value
        options_f.finish()
    return SearchSpace(base, tuple(dims), options, str(path))


def _check_range(where: str, field: str, low: float, high: float, loops) -> None:
    """A dimension's whole range must give hyperparameters that a file could hold (the
    sane bounds of :mod:`rcac_companion.learning.hyperparameters`)."""
    from rcac_companion.learning.hyperparameters import MAX_POLE_RAD_S, WEIGHT_RANGE

    if field in ("r_theta", "r_z"):
        lo, hi = WEIGHT_RANGE
        if low < lo or high > hi:
            raise SpaceError(f"{where}: {field} from {low:g} to {high:g} leaves the sane range "
                             f"[{lo:g}, {hi:g}]")
        return
    fastest = max(float(np.max(np.abs(np.roots(lp.gf_den)), initial=0.0)) for lp in loops)
    if fastest * high > MAX_POLE_RAD_S:
        raise SpaceError(f"{where}: pole_scale up to {high:g} puts a pole at "
                         f"{fastest * high:.4g} rad/s, faster than {MAX_POLE_RAD_S:g} rad/s")


def default_space_path() -> Path:
    from importlib import resources

    return Path(str(resources.files("rcac_companion") / "presets" / "space-default.toml"))


# ---------------------------------------------------------------- evaluation (workers)
@dataclass(frozen=True)
class Task:
    """What a worker needs to score points: plain, picklable data."""

    space_path: str
    missions: tuple[str, ...]
    objective: str
    duration_s: float = 100.0
    vehicle: str = "paper"
    environment: str = "px4-gps"
    px4_ready: bool = False


_CACHE: dict = {}


def _space(task: Task) -> SearchSpace:
    key = ("space", task.space_path)
    if key not in _CACHE:
        _CACHE[key] = load_space(task.space_path)
    return _CACHE[key]


def _baseline_rms(mission_name: str) -> float:
    key = ("baseline", mission_name)
    if key not in _CACHE:
        from rcac_companion.missions import load_mission
        from rcac_companion.transfer.target import (
            ControllerKind,
            TargetController,
            TargetScenario,
            fly_target,
        )
        from rcac_companion.transfer.validate import baseline_parameters
        from sim.vehicles import X500

        sc = TargetScenario(load_mission("helix"), X500, duration_s=60.0)
        run = fly_target(sc, TargetController("baseline", ControllerKind.PX4,
                                              baseline_parameters(sc)), 0)
        _CACHE[key] = run.metrics()["horizontal"]
    return _CACHE[key]


def _mission(name: str):
    key = ("mission", name)
    if key not in _CACHE:
        from rcac_companion.missions import load_mission

        _CACHE[key] = load_mission(name)
    return _CACHE[key]


def evaluate_point(task: Task, values: dict[str, float]) -> dict:
    """Score one point; never raises for a bad point (failures score inf with a reason)."""
    from rcac_companion.learning.learn import ClosedLoop, simulate
    from sim.vehicles import PAPER

    started = time.perf_counter()
    out: dict = {"values": values, "score": FAILED, "status": "ok", "reason": "", "rms": {}}
    if task.objective == "predicted-px4":
        return _evaluate_predicted(task, values, out, started)
    try:
        hp = _space(task).hyperparameters(values)
        worst = 0.0
        for name in task.missions:
            mission = _mission(name)
            run = simulate(ClosedLoop(mission, hp, PAPER), task.duration_s, chunks=1)
            if run.status != "ok" or not np.all(np.isfinite(run.gains)):
                raise _Failed(f"{name}: learning {run.message or 'ended with non-finite gains'}")
            rms = run.rms_last(20.0)
            out["rms"][name] = rms
            limits = THRESHOLDS.get(mission.name, DEFAULT_THRESHOLD)
            source = max(rms[a] / lim for a, lim in limits.items())
            if task.objective == "source":
                worst = max(worst, source)
                continue
            ratio = _transfer_score(run.gains, name)
            out.setdefault("transfer_ratio", {})[name] = ratio
            if task.objective == "transfer":
                worst = max(worst, ratio)
            else:
                worst = max(worst, source, ratio / TRANSFER_TARGET)
        out["score"] = float(worst)
    except _Failed as exc:
        out["status"], out["reason"] = "failed", str(exc)
    except Exception as exc:  # a bad point must not stop the search
        out["status"], out["reason"] = "failed", f"{type(exc).__name__}: {exc}"
    out["seconds"] = time.perf_counter() - started
    return out


class _Failed(Exception):
    pass


def _transfer_score(gains: np.ndarray, mission_name: str) -> float:
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.px4_mapping import gains_to_px4, with_phase_margin
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from rcac_companion.transfer.validate import baseline_parameters
    from sim.vehicles import X500

    sc = TargetScenario(load_mission("helix"), X500, duration_s=60.0)
    try:
        mapped = with_phase_margin(gains_to_px4(gains, X500, clamp=True), X500, sc.environment)
    except RcacError as exc:
        raise _Failed(f"{mission_name}: no PX4 mapping: {exc}") from None
    run = fly_target(sc, TargetController("learned_px4", ControllerKind.PX4,
                                          baseline_parameters(sc) | mapped.values), 0)
    if not run.stable:
        raise _Failed(f"{mission_name}: learned gains in the target: {run.message}")
    return run.metrics()["horizontal"] / _baseline_rms("helix")


def _vehicle_setup(task: Task):
    key = ("vehicle", task.vehicle, task.environment, task.px4_ready)
    if key not in _CACHE:
        from rcac_companion.transfer.px4_mapping import environment_named, learning_setup
        from sim.vehicles import get_vehicle

        try:
            vehicle = get_vehicle(task.vehicle)
        except ValueError as exc:  # VehicleError: one line naming the file and key
            raise RcacError(f"--vehicle: {exc}") from None
        probe = _space(task).base
        _, plant, feasible = learning_setup(probe, vehicle, "vehicle", task.environment,
                                            task.px4_ready)
        _CACHE[key] = (vehicle, plant, feasible, environment_named(task.environment))
    return _CACHE[key]


def predicted_px4(gains: np.ndarray, vehicle, environment, mission_name: str,
                  duration_s: float = 60.0, seeds: int = 1) -> dict:
    """``validate``'s prediction of learned gains flown by PX4: the mapping as ``fly`` applies
    it (matched, clamped where needed, the attitude margin step in ``environment``), flown on
    ``mission_name`` in the target plant with ``vehicle`` and ``environment`` against the
    PX4 baseline on the same seeds. Returns the mean horizontal RMS after 10 s of both [m],
    scored as a real flight's log is (PX4's estimate against the setpoint, as ``validate
    --against`` predicts real flights; ``*_truth_m``: the true position's), their ratio, and
    the names the mapping changed (``clamped``: out of range or sign
    reversed, ``margin``: lowered by the margin step); learned ``None`` if unstable."""
    from rcac_companion.gains import GainSet
    from rcac_companion.transfer.target import TargetScenario, fly_target
    from rcac_companion.transfer.validate import build_controllers

    sc = TargetScenario(_mission(mission_name), vehicle, environment, duration_s=duration_s)
    controllers, mapped = build_controllers(sc, GainSet(np.asarray(gains, dtype=float), {}, {}))
    out: dict = {"clamped": list(mapped.clamped), "margin": list(mapped.margin_limited),
                 "unstable": []}
    for label in ("baseline", "learned_px4"):
        est, truth = [], []
        for seed in range(seeds):
            run = fly_target(sc, controllers[label], seed)
            if not run.stable:
                out["unstable"].append(f"{label} seed {seed}: {run.message}")
                break
            est.append(run.metrics(of="estimate")["horizontal"])
            truth.append(run.metrics()["horizontal"])
        short = label.split("_")[0]
        ok = len(est) == seeds
        out[f"{short}_m"] = float(np.mean(est)) if ok else None
        out[f"{short}_truth_m"] = float(np.mean(truth)) if ok else None
    b, m = out["baseline_m"], out["learned_m"]
    out["ratio"] = (m / b) if (m is not None and b) else None
    return out


def _evaluate_predicted(task: Task, values: dict[str, float], out: dict,
                        started: float) -> dict:
    from rcac_companion.learning.learn import ClosedLoop, simulate

    try:
        vehicle, plant, feasible, env = _vehicle_setup(task)
        hp = _space(task).hyperparameters(values)
        if plant is not None and plant.actuators:
            from rcac_companion.learning.vehicle_plant import with_vehicle_limits

            hp = with_vehicle_limits(hp, vehicle)
        worst, changes = 0.0, 0
        for name in task.missions:
            run = simulate(ClosedLoop(_mission(name), hp, vehicle, plant=plant,
                                      feasible=feasible), task.duration_s, chunks=1)
            if run.status != "ok" or not np.all(np.isfinite(run.gains)):
                raise _Failed(f"{name}: learning {run.message or 'ended with non-finite gains'}")
            out["rms"][name] = run.rms_last(20.0)
            pred = predicted_px4(run.gains, vehicle, env, name)
            if pred["ratio"] is None:
                raise _Failed(f"{name}: learned gains as PX4 parameters: "
                              + "; ".join(pred["unstable"] or ["baseline unstable"]))
            out.setdefault("predicted", {})[name] = pred
            changes += len(pred["clamped"]) + len(pred["margin"])
            worst = max(worst, pred["ratio"])
        out["score"] = float(worst)
        out["mapping_changes"] = changes
    except _Failed as exc:
        out["status"], out["reason"] = "failed", str(exc)
    except Exception as exc:  # a bad point must not stop the search
        out["status"], out["reason"] = "failed", f"{type(exc).__name__}: {exc}"
    out["seconds"] = time.perf_counter() - started
    return out


def evaluate_chunk(task: Task, chunk: Sequence[dict[str, float]]) -> list[dict]:
    """Score several points in one task (amortizes the per-task cost of Dask and pools)."""
    return [evaluate_point(task, values) for values in chunk]


# ---------------------------------------------------------------- points
def point_key(values: dict[str, float]) -> str:
    """A stable key of a point (12 significant digits)."""
    return json.dumps({k: float(f"{v:.12g}") for k, v in sorted(values.items())})


def grid_points(space: SearchSpace, limit: int | None = None) -> list[dict[str, float]]:
    """The grid's points in order (the first ``limit`` of them, if given)."""
    import itertools

    levels = [d.levels() for d in space.dimensions]
    names = [d.name for d in space.dimensions]
    return [dict(zip(names, combo))
            for combo in itertools.islice(itertools.product(*levels), limit)]


def random_points(space: SearchSpace, n: int, seed: int) -> list[dict[str, float]]:
    """Latin hypercube sample (scipy.stats.qmc), seeded."""
    from scipy.stats import qmc

    u = qmc.LatinHypercube(d=len(space.dimensions), seed=seed).random(n)
    return [{d.name: d.value(ui) for d, ui in zip(space.dimensions, row)} for row in u]


# ---------------------------------------------------------------- executors
class Executor:
    """Runs chunks of points: ``map_chunks(task, chunks)`` yields results as they finish,
    each as ``(chunk_index, results)``."""

    def __init__(self, workers: int = 1, dask_address: str | None = None):
        self.workers = workers
        self.dask_address = dask_address
        self._pool = None
        self._client = None
        if dask_address:
            try:
                from distributed import Client
            except ImportError:
                raise RcacError("Dask is not installed: pip install 'rcac-companion[dask]'") \
                    from None
            try:
                self._client = Client(dask_address, timeout=DASK_CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise RcacError(f"cannot reach the Dask scheduler at {dask_address}: {exc}") \
                    from None
        elif workers > 1:
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(max_workers=workers)

    @property
    def label(self) -> str:
        if self._client is not None:
            return f"dask {self.dask_address}"
        return f"{self.workers} worker process(es)" if self._pool else "serial"

    def map_chunks(self, task: Task, chunks: list[list[dict]]) -> Iterable[tuple[int, list]]:
        if self._client is not None:
            from distributed import as_completed

            futures = {self._client.submit(evaluate_chunk, task, c, pure=False): i
                       for i, c in enumerate(chunks)}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        elif self._pool is not None:
            from concurrent.futures import as_completed

            futures = {self._pool.submit(evaluate_chunk, task, c): i for i, c in enumerate(chunks)}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        else:
            for i, c in enumerate(chunks):
                yield i, evaluate_chunk(task, c)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._client is not None:
            self._client.close()


# ---------------------------------------------------------------- the search
@dataclass
class SearchResult:
    results: list[dict]          # every evaluated point, in point order
    evaluated: int               # evaluated in this call
    reused: int                  # taken from a previous run's results file
    seconds: float

    def leaderboard(self) -> list[dict]:
        """Successful points, best first (ties by point order)."""
        ok = [r for r in self.results if r["status"] == "ok"]
        return sorted(ok, key=lambda r: (r["score"], r["index"]))

    @property
    def best(self) -> dict | None:
        board = self.leaderboard()
        return board[0] if board else None


class ResultsFile:
    """``results.jsonl``: one JSON object per evaluated point, appended as it finishes."""

    def __init__(self, path: Path, resume: bool):
        self.path = path
        self.appended = 0
        self.done: dict[str, dict] = {}
        if path.exists():
            if not resume:
                raise RcacError(f"{path} exists: pass --resume to continue that search, or "
                                "choose another --out")
            # undecodable bytes (a line cut by a kill, a damaged disk) fail json.loads below
            for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    self.done[rec["key"]] = rec
                except (json.JSONDecodeError, KeyError):
                    # a line cut by a kill: that point is simply evaluated again
                    continue
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, "a")

    def append(self, rec: dict) -> None:
        self._fh.write(json.dumps(rec) + "\n")
        self._fh.flush()
        self.appended += 1

    def close(self) -> None:
        self._fh.close()


def run_points(task: Task, points: list[dict], executor: Executor, results_file: ResultsFile,
               chunk_size: int = 8, progress: Callable[[float, float], None] | None = None,
               index_offset: int = 0) -> tuple[list[dict], int, int]:
    """Score ``points`` (cached ones reused); returns (results in point order, new, reused)."""
    out: list[dict | None] = [None] * len(points)
    todo = []
    for i, values in enumerate(points):
        key = point_key(values)
        if key in results_file.done:
            rec = dict(results_file.done[key])
            rec["index"] = index_offset + i
            out[i] = rec
        else:
            todo.append(i)
    reused = len(points) - len(todo)
    chunks = [todo[j:j + chunk_size] for j in range(0, len(todo), chunk_size)]
    best = min((r["score"] for r in out if r is not None), default=FAILED)
    done = reused
    for ci, results in executor.map_chunks(task, [[points[i] for i in c] for c in chunks]):
        for i, res in zip(chunks[ci], results):
            rec = res | {"index": index_offset + i, "key": point_key(points[i])}
            results_file.append(rec)
            results_file.done[rec["key"]] = rec
            out[i] = rec
            best = min(best, rec["score"])
            done += 1
        if progress is not None:
            progress(done / max(1, len(points)), best)
    return out, len(todo), reused


def search(space_path: str, missions: Sequence[str], method: str, budget: int | None,
           objective: str, executor: Executor, out_dir: Path, resume: bool = False,
           seed: int = 0, progress=None, chunk_size: int = 8, vehicle: str = "paper",
           environment: str = "px4-gps", px4_ready: bool = False) -> SearchResult:
    """Run a search; results stream to ``out_dir/results.jsonl``. ``vehicle``,
    ``environment`` and ``px4_ready`` are the ``predicted-px4`` objective's (see the module
    docstring)."""
    if method not in METHODS:
        raise RcacError(f"unknown method {method!r}; choices: {', '.join(METHODS)}")
    if objective not in OBJECTIVES:
        raise RcacError(f"unknown objective {objective!r}; choices: {', '.join(OBJECTIVES)}")
    if budget is not None and budget <= 0:
        raise RcacError(f"budget must be at least 1, got {budget}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise RcacError(f"seed must be a whole number from 0 to {MAX_SEED}, got {seed!r}")
    space = load_space(space_path)
    size = math.prod(d.points for d in space.dimensions)
    if method == "grid" and budget is None and size > MAX_GRID:
        raise RcacError(f"the grid of {space_path} has {size:g} points, more than {MAX_GRID}: "
                        "give a budget (--budget N searches its first N) or fewer points")
    task = Task(str(space_path), tuple(missions), objective, vehicle=vehicle,
                environment=environment, px4_ready=px4_ready)
    if objective == "predicted-px4":
        _vehicle_setup(task)  # a bad vehicle or set fails here, once, with its own line
    fresh = not (Path(out_dir) / "results.jsonl").exists()
    extra = ({"vehicle": vehicle, "environment": environment, "px4_ready": px4_ready}
             if objective == "predicted-px4" else {})
    _check_identity(Path(out_dir), space_path, missions, objective, resume, extra)
    results_file = ResultsFile(Path(out_dir) / "results.jsonl", resume)
    started = time.perf_counter()
    try:
        if method == "grid":
            points = grid_points(space, budget)
            results, new, reused = run_points(task, points, executor, results_file, chunk_size,
                                              progress)
        elif method == "random":
            points = random_points(space, budget or 100, seed)
            results, new, reused = run_points(task, points, executor, results_file, chunk_size,
                                              progress)
        else:
            results, new, reused = _differential_evolution(space, task, budget or 300, seed,
                                                           executor, results_file, progress,
                                                           chunk_size)
    except BaseException:
        results_file.close()
        if fresh and results_file.appended == 0:
            # nothing to resume: leave no results.jsonl / search.json asking for --resume
            (Path(out_dir) / "results.jsonl").unlink(missing_ok=True)
            (Path(out_dir) / "search.json").unlink(missing_ok=True)
        raise
    finally:
        results_file.close()
    return SearchResult(results, new, reused, time.perf_counter() - started)


def _check_identity(out_dir: Path, space_path: str, missions, objective: str,
                    resume: bool, extra: dict | None = None) -> None:
    """Results are reusable only by the same search: same space file content, missions and
    objective (``search.json`` beside ``results.jsonl`` records them)."""
    import hashlib

    identity = {
        "space_sha256": hashlib.sha256(Path(space_path).read_bytes()).hexdigest(),
        "missions": list(missions),
        "objective": objective,
    } | (extra or {})
    path = out_dir / "search.json"
    if resume and (out_dir / "results.jsonl").exists() and not path.exists():
        raise RcacError(f"{out_dir} has results but no search.json: cannot tell which search "
                        "made them; choose another --out")
    if resume and path.exists():
        try:
            before = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise RcacError(f"{path}: not a readable search.json: cannot tell which search "
                            "made these results; choose another --out") from None
        if not isinstance(before, dict):
            before = {}
        changed = [k for k in identity if before.get(k) != identity[k]]
        if changed:
            raise RcacError(f"{out_dir} holds a different search ({', '.join(changed)} "
                            "changed): its results cannot be reused; choose another --out")
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / "results.jsonl").exists() or resume:
        path.write_text(json.dumps(identity, indent=2))


def _differential_evolution(space, task, budget, seed, executor, results_file, progress,
                            chunk_size):
    """scipy.optimize.differential_evolution on the unit cube; each generation's population
    is scored through the executor (``workers=`` takes a map-like callable)."""
    from scipy.optimize import differential_evolution

    d = len(space.dimensions)
    popsize = 8
    per_gen = popsize * d
    maxiter = max(1, budget // per_gen - 1)
    collected: list[dict] = []
    counts = {"new": 0, "reused": 0}

    def values_of(u) -> dict[str, float]:
        return {dim.name: dim.value(float(np.clip(ui, 0.0, 1.0)))
                for dim, ui in zip(space.dimensions, u)}

    def mapper(func, population):
        pts = [values_of(u) for u in population]
        res, new, reused = run_points(task, pts, executor, results_file, chunk_size,
                                      index_offset=len(collected))
        counts["new"] += new
        counts["reused"] += reused
        collected.extend(res)
        if progress is not None:
            progress(min(1.0, len(collected) / budget),
                     min((r["score"] for r in collected), default=FAILED))
        return [r["score"] if math.isfinite(r["score"]) else 1e6 for r in res]

    differential_evolution(_never_called, [(0.0, 1.0)] * d, maxiter=maxiter, popsize=popsize,
                           seed=seed, workers=mapper, updating="deferred", polish=False,
                           tol=0.0, init="latinhypercube")
    return collected, counts["new"], counts["reused"]


def _never_called(u):  # pragma: no cover - DE calls our mapper instead
    raise AssertionError("differential_evolution must use the mapper")


def write_best(result: SearchResult, space_path: str, path: Path) -> Path | None:
    """Write the best point as a hyperparameter file that ``learn --hyperparameters`` takes."""
    import tomli_w

    best = result.best
    if best is None:
        return None
    hp = load_space(space_path).hyperparameters(best["values"], name="tuned")
    doc = hp.as_dict()
    doc.pop("source")
    for loop in doc["loops"].values():
        loop["r_theta"] = list(loop["r_theta"])
    header = (f"# Best point of rcac-companion tune (score {best['score']:.4g}).\n"
              f"# values: {json.dumps(best['values'])}\n")
    path.write_text(header + tomli_w.dumps(doc))
    return path

"""The figures docs/*.md print that this repository's code computes: check them, or rewrite them.

    python benchmarks/doc_figures.py --check [--quick] [--only NAME ...] [--json]
    python benchmarks/doc_figures.py --write [--quick] [--only NAME ...]
    python benchmarks/doc_figures.py --list

Each figure names a doc, a template that finds the printed value(s) in it (literal text, any
run of spaces also matching a line break, with ``{n}`` for a number, ``{cell}`` for a table
cell and ``{word}`` for a word; each placeholder is one printed field) and the function that
recomputes the fields through the package's API or its CLI (``--json``, in-process).

A field agrees when its text is the same apart from the numbers and every number is within
half a unit of the doc's last printed digit (2.246 agrees with a printed 2.25, 2.256 does
not): the figures here are deterministic (learning runs, seeded target flights, seeded
searches), so "exact at the printed digits" is the tolerance. ``--write`` replaces only the
fields that disagree, with the recomputed text.

Left out on purpose: every timing (run times, speed-ups, real-time factors, CPU shares come
from ``benchmarks/bench_*.py`` and vary from run to run and machine to machine); the flights
of docs/flight.md (a real MAVLink exchange whose setpoint timing is the wall clock's); the
integrator accuracy table of docs/learning.md (scipy at rtol 1e-13, a benchmark); RotorPy
(an optional extra, seconds per flight); figures of earlier code kept as history (the
"earlier default" columns, the paper's method.md trial).

``--quick`` keeps the figures that take a few seconds together (tests/test_doc_figures.py
runs them in the suite); the rest (searches, sensitivity, real-flight predictions) is marked
slow. The real-flight figures of docs/prediction.md need the SIH flights
(``../shared/data/px4-sitl/flights`` beside the checkout, or ``$RCAC_FLIGHTS_DIR``); without
them they are reported as skipped.
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import functools
import io
import json
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # transfer_study, when imported by the tests
MISSIONS = ("waypoint", "helix")
LOOPS = ("x", "y", "z", "roll", "pitch", "yaw")
FLIGHT_LABELS = ("baseline_1", "baseline_2", "degraded_1", "degraded_2", "learned_sih_1",
                 "learned_sih_2", "learned_x500_1", "learned_x500_2")


# ---------------------------------------------------------------- printed numbers
NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def printed_tolerance(token: str) -> float:
    """Half a unit of the last digit printed in ``token`` ("2.25" -> 0.005, "1.7e-4" ->
    5e-6, "12" -> 0.5)."""
    mantissa, _, exponent = token.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (int(exponent or 0) - decimals)


def number_mismatches(doc: str, computed: str) -> list[str] | None:
    """The numbers of ``doc`` that ``computed`` does not reproduce at the printed digits, as
    "doc -> computed"; None when the text around the numbers differs."""
    if NUMBER.sub("#", doc) != NUMBER.sub("#", computed):
        return None
    wrong = []
    for a, b in zip(NUMBER.findall(doc), NUMBER.findall(computed)):
        if abs(float(a) - float(b)) > printed_tolerance(a) * (1 + 1e-9) + 1e-300:
            wrong.append(f"{a} -> {b}")
    return wrong


def agrees(doc: str, computed: str) -> bool:
    """True when ``computed`` prints as ``doc`` does, at the doc's digits."""
    return number_mismatches(doc, computed) == []


# ---------------------------------------------------------------- formatting
CHECK_DIGITS = 4
"""Digits the check prints beyond a figure's own before comparing it with the doc."""

_EXTRA_DIGITS = [0]
"""Digits every helper below prints beyond the figure's own: 0 for the text written into a
doc, more while checking, so that a doc value is compared with the unrounded one."""


@contextlib.contextmanager
def extra_digits(n: int):
    """Print ``n`` more digits in every helper below inside the block."""
    _EXTRA_DIGITS.append(n)
    try:
        yield
    finally:
        _EXTRA_DIGITS.pop()


def fixed(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals (plus the extra digits of a check)."""
    return f"{value:.{decimals + _EXTRA_DIGITS[-1]}f}"


def sig(value: float, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits, short exponents ("1.7e-8", not 1.7e-08)."""
    return short_exponent(f"{value:.{digits + _EXTRA_DIGITS[-1]}g}")


def sci(value: float, digits: int = 2) -> str:
    """Scientific notation with ``digits`` significant digits: "1.7e-4"."""
    return short_exponent(f"{value:.{digits - 1 + _EXTRA_DIGITS[-1]}e}")


def short_exponent(text: str) -> str:
    """"1.7e-04" -> "1.7e-4"."""
    return re.sub(r"e([-+])0*(\d)", lambda m: f"e{'-' if m[1] == '-' else ''}{m[2]}", text)


def cm(metres: float, decimals: int = 2) -> str:
    return fixed(metres * 100, decimals)


def mm(metres: float, decimals: int = 2) -> str:
    return fixed(metres * 1000, decimals)


def signed_percent(ratio: float) -> str:
    """(ratio - 1) in whole percent with its sign: "+3", "-11"."""
    percent = (ratio - 1.0) * 100
    return ("+" if percent >= 0 else "") + fixed(percent, 0)


NUMBER_WORDS = dict(enumerate("zero one two three four five six seven eight nine ten eleven "
                              "twelve".split()))


# ---------------------------------------------------------------- the registry
PLACEHOLDERS = {"n": r"([-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)", "cell": r"([^|\n]+?)",
                "word": r"(\w+)"}


def template_regex(template: str) -> re.Pattern:
    """A template's regex: literal text (a run of spaces matches any whitespace, so a field
    may sit across a line break) with ``{n}``, ``{cell}``, ``{word}`` as capture groups."""
    parts = re.split(r"\{(n|cell|word)\}", template)
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(PLACEHOLDERS[part])
        else:
            out.append(r"\s+".join(re.escape(w) for w in re.split(r"\s+", part)))
    return re.compile("".join(out))


@dataclass(frozen=True)
class Figure:
    """A printed figure: where the doc prints it and how to recompute it."""

    name: str
    doc: str
    template: str
    compute: Callable[[], Sequence[str]]
    slow: bool = False
    needs_flights: bool = False
    about: str = ""

    @property
    def regex(self) -> re.Pattern:
        return template_regex(self.template)


FIGURES: list[Figure] = []

DOC_KEEP = "\0keep"
"""A computed field that is not recomputed here: the doc's text is kept as it is."""


def figure(name: str, doc: str, template: str, *, slow: bool = False,
           needs_flights: bool = False):
    """Register the decorated function as the computation of figure ``name``."""
    def register(compute: Callable[[], Sequence[str]]):
        about = (compute.__doc__ or "").strip().splitlines()[0] if compute.__doc__ else ""
        FIGURES.append(Figure(name, doc, template, compute, slow, needs_flights, about))
        return compute
    return register


# ---------------------------------------------------------------- shared computations
@functools.cache
def learning_run(preset: str, mission: str, duration_s: float = 100.0, gain_factor=None):
    """One learning run (as ``learn``: Dormand-Prince, the paper's vehicle); with
    ``gain_factor`` the default run's gains times it, frozen and flown again from rest."""
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.learning.learn import ClosedLoop, simulate
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    fixed = None
    if gain_factor is not None:
        fixed = learning_run(preset, mission, duration_s).gains * gain_factor
    loop = ClosedLoop(load_mission(mission), load_hyperparameters(preset), PAPER,
                      fixed_gains=fixed)
    return simulate(loop, duration_s)


def learned_rms(preset: str, mission: str, duration_s: float = 100.0, gain_factor=None):
    """RMS over the last 20 s (x, y, z [m], yaw [rad]) of :func:`learning_run`."""
    run = learning_run(preset, mission, duration_s, gain_factor)
    if run.status != "ok":
        raise FigureError(f"{preset} {mission}: {run.message}")
    return run.rms_last(20.0)


def diverged_at(preset: str, mission: str) -> str:
    """The time [s] printed in a diverged run's message ("diverged at t = 0.013 s: ...")."""
    run = learning_run(preset, mission)
    found = re.search(r"diverged at t = (\S+) s", run.message)
    if run.status != "diverged" or not found:
        raise FigureError(f"{preset} {mission} did not diverge ({run.status})")
    return found[1]


@functools.cache
def scratch_dir() -> Path:
    """A temporary folder for the gains files and outputs of the CLI calls, removed at exit."""
    import atexit
    import shutil

    folder = Path(tempfile.mkdtemp(prefix="doc-figures-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


@functools.cache
def default_gains_file(mission: str = "helix") -> str:
    """The default run's gains as ``learn`` writes them (the file later commands read)."""
    from rcac_companion.gains import save_gains
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.learning.learn import learn_gains
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    _, gains = learn_gains(load_mission(mission), load_hyperparameters("default"), PAPER)
    path = scratch_dir() / f"gains-{mission}.toml"
    save_gains(gains, path)
    return str(path)


@functools.cache
def cli_json(*argv: str) -> dict:
    """``rcac-companion ARGV --json`` run in this process; its JSON output."""
    from rcac_companion.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main([*argv, "--json"])
    if status != 0:
        raise FigureError(f"rcac-companion {' '.join(argv)}: exit {status}: "
                          f"{err.getvalue().strip().splitlines()[-1:]}")
    return json.loads(out.getvalue())


def validate(*extra: str) -> dict:
    """``validate`` of the default helix gains (x500, helix, 5 seeds) with ``extra``."""
    return cli_json("validate", default_gains_file(), "--no-plots",
                    "--out", str(scratch_dir() / "validate"), *extra)


def params_export(*extra: str) -> dict:
    """``params export --clamp`` of the default helix gains with ``extra``."""
    return cli_json("params", "export", default_gains_file(), "--clamp",
                    "--out", str(scratch_dir() / "params"), *extra)


@functools.cache
def clamp_mapping():
    """The default helix gains mapped to the x500 and clamped (before the margin step)."""
    from rcac_companion.gains import load_gains
    from rcac_companion.transfer.px4_mapping import gains_to_px4
    from sim.vehicles import X500

    return gains_to_px4(load_gains(default_gains_file()).values, X500, clamp=True)


def margin_line(report: list[str], name: str) -> tuple[str, str, str]:
    """From a ``MARGIN NAME: A -> B ... (was D deg`` report line: A, B, D."""
    for line in report:
        found = re.match(rf"MARGIN {name}: (\S+) -> (\S+) .*\(was (\S+) deg", line)
        if found:
            return found[1], found[2], found[3]
    raise FigureError(f"no MARGIN line for {name}")


class FigureError(Exception):
    """A figure that cannot be recomputed (one line: why)."""


# ================================================================ docs/learning.md
LEARNING = "docs/learning.md"


@figure("learning.literal-divergence", LEARNING,
        "the bounds at **t = {n} s** (waypoint) and diverges at **{n} s** (helix")
def literal_divergence():
    """paper-literal preset: when the waypoint and helix learning runs diverge [s]."""
    return [diverged_at("paper-literal", m) for m in MISSIONS]


def paper_row(mission: str, x_dec: int, z_dec: int, yaw_digits: int) -> list[str]:
    rms = learned_rms("paper", mission)
    return [f"{cm(rms['x'], x_dec)} cm", f"{cm(rms['y'], x_dec)} cm",
            f"{cm(rms['z'], z_dec)} cm", f"{sci(rms['yaw'], yaw_digits)} rad"]


@figure("learning.paper-waypoint-rms", LEARNING,
        "| waypoint, 100 s | {cell} | {cell} | {cell} | {cell} |")
def paper_waypoint_rms():
    """paper preset, waypoint, 100 s: RMS x, y, z, yaw over the last 20 s."""
    return paper_row("waypoint", 1, 2, 2)


@figure("learning.paper-waypoint-long-rms", LEARNING,
        "| waypoint, 200 s / 400 s | {cell} | {cell} | {cell} | {cell} |")
def paper_waypoint_long_rms():
    """paper preset, waypoint, 200 and 400 s: RMS x, y (cm), z (cm), yaw (rad)."""
    a, b = learned_rms("paper", "waypoint", 200.0), learned_rms("paper", "waypoint", 400.0)
    return [f"{cm(a['x'], 1)} / {cm(b['x'], 1)} cm", f"{cm(a['y'], 1)} / {cm(b['y'], 1)} cm",
            f"{cm(max(a['z'], b['z']), 1)}", fixed(max(a['yaw'], b['yaw']), 1)]


@figure("learning.paper-helix-rms", LEARNING,
        "| helix, 100 s | {cell} | {cell} | {cell} | {cell} |")
def paper_helix_rms():
    """paper preset, helix, 100 s: RMS x, y, z, yaw over the last 20 s."""
    return paper_row("helix", 1, 1, 1)


@figure("learning.default-preset", LEARNING,
        "**G_f = 1/(s + {n}) for x and y (the paper's 1/(s + {n}) otherwise kept), R_z {n}, "
        "R_theta {n} (x, y), {n} (z), {n} (roll, pitch, yaw)**")
def default_preset():
    """The default preset: x/y filter pole, the paper's pole, R_z, R_theta xy / z / inner."""
    default, paper = preset("default"), preset("paper")
    return [sig(-default['x'].poles[0], 6), sig(-paper['x'].poles[0], 6),
            sci(default["x"].r_z, 1), sci(default["x"].r_theta[0], 1),
            sci(default["z"].r_theta[0], 1), sci(default["roll"].r_theta[0], 1)]


def gains_row(loop: str) -> list[str]:
    from rcac_companion.learning.paper import PAPER_GAINS

    i = LOOPS.index(loop)
    ours = [", ".join(sig(float(k)) for k in learning_run("default", m).gains[i])
            for m in MISSIONS]
    paper = [", ".join(sig(k, 6) for k in PAPER_GAINS[m][loop]) for m in MISSIONS]
    return ours + paper


def register_gains_rows() -> None:
    """One figure per loop of the gains table."""
    for loop in LOOPS:
        def compute(loop=loop):
            return gains_row(loop)

        compute.__doc__ = (f"default preset, {loop}: [k_p1, k_p2, k_i] on waypoint and helix "
                           "(4 digits); the paper's table (learning/paper.py)")
        figure(f"learning.gains-{loop}", LEARNING,
               f"| {loop} | {{cell}} | {{cell}} | {{cell}} | {{cell}} |")(compute)


register_gains_rows()


def default_rms_row(mission: str) -> list[str]:
    from rcac_companion.tuning.search import DEFAULT_THRESHOLD, THRESHOLDS

    rms, refly = learned_rms("default", mission), learned_rms("default", mission, gain_factor=1.0)
    run = learning_run("default", mission)
    peak = float(abs(run.position - run.reference).max())
    limits = THRESHOLDS.get(mission, DEFAULT_THRESHOLD)
    threshold = f"{sig(limits['x'] * 100, 6)} cm"
    if "yaw" in limits:
        threshold += f", {sig(limits['yaw'], 6)} rad"
    return [f"{' / '.join(cm(rms[a]) for a in 'xyz')} cm, {sci(rms['yaw'], 1)} rad",
            f"{' / '.join(cm(refly[a]) for a in 'xyz')} cm", threshold, f"{fixed(peak, 2)} m"]


@figure("learning.default-waypoint-rms", LEARNING,
        "| waypoint | {cell} | {cell} | {cell} | {cell} |")
def default_waypoint_rms():
    """default preset, waypoint: learning RMS, frozen re-fly RMS, threshold, peak error."""
    return default_rms_row("waypoint")


@figure("learning.default-helix-rms", LEARNING, "| helix | {cell} | {cell} | {cell} | {cell} |")
def default_helix_rms():
    """default preset, helix: learning RMS, frozen re-fly RMS, threshold, peak error."""
    return default_rms_row("helix")


@functools.cache
def preset(name: str) -> dict:
    """A preset's loops by name, each with ``poles``, ``r_z``, ``r_theta`` as tuples."""
    import numpy as np

    from rcac_companion.learning.hyperparameters import load_hyperparameters

    hp = load_hyperparameters(name)
    out = {}
    for loop in LOOPS:
        lp = hp.loops[loop]
        poles = tuple(sorted(np.roots(lp.gf_den).real, reverse=True))
        out[loop] = argparse.Namespace(poles=poles, r_z=lp.r_z, r_theta=tuple(lp.r_theta))
    return out


# ================================================================ docs/mutation.md
MUTATION = "docs/mutation.md"


@figure("mutation.measured", MUTATION, "| learning run, measured | {cell} | {cell} |")
def mutation_measured():
    """default preset: learning RMS, waypoint x / y / z in mm, helix x / y / z in cm."""
    w, h = learned_rms("default", "waypoint"), learned_rms("default", "helix")
    return [f"{mm(w['x'])} mm / {mm(w['y'])} mm / {mm(w['z'], 1)} mm",
            f"{cm(h['x'])} / {cm(h['y'])} / {cm(h['z'])} cm"]


@figure("mutation.refly", MUTATION, "| frozen re-fly of the reported gains | {cell} | {cell} |")
def mutation_refly():
    """default preset, the reported gains frozen and flown again: waypoint x, helix x / y."""
    w, h = (learned_rms("default", m, gain_factor=1.0) for m in MISSIONS)
    return [f"x {mm(w['x'])} mm", f"x {cm(h['x'])}, y {cm(h['y'])} cm"]


@figure("mutation.halved", MUTATION, "| re-fly with every gain halved | {cell} | {cell} |")
def mutation_halved():
    """default preset, every reported gain halved and flown again: waypoint x, helix x / y."""
    w, h = (learned_rms("default", m, gain_factor=0.5) for m in MISSIONS)
    return [f"x {mm(w['x'])} mm (fails)", f"x {cm(h['x'])}, y {cm(h['y'])} cm (fails)"]


def pinned_constants() -> dict:
    """LEARNED, MARGIN, FLOOR_M, REFLY, REFLY_MARGIN of tests/test_pinned_learning.py."""
    import ast

    tree = ast.parse((ROOT / "tests" / "test_pinned_learning.py").read_text())
    wanted = {"LEARNED", "MARGIN", "FLOOR_M", "REFLY", "REFLY_MARGIN"}
    return {node.targets[0].id: ast.literal_eval(node.value) for node in tree.body
            if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)
            and node.targets[0].id in wanted}


@figure("mutation.limits", MUTATION,
        "| limit: {n} x measured, at least {n} mm | {cell} | {cell} |\n"
        "| frozen re-fly of the reported gains | {cell} | {cell} |\n"
        "| limit: {n} x measured | {cell} | {cell} |")
def mutation_limits():
    """The limits tests/test_pinned_learning.py asserts (margin x measured, floor)."""
    c = pinned_constants()
    w = {a: max(c["MARGIN"] * v, c["FLOOR_M"]) for a, v in c["LEARNED"]["waypoint"].items()}
    h = {a: c["MARGIN"] * v for a, v in c["LEARNED"]["helix"].items()}
    rw, rh = ({a: c["REFLY_MARGIN"] * v for a, v in c["REFLY"][m].items()} for m in MISSIONS)
    return [sig(c["MARGIN"], 6), sig(c["FLOOR_M"] * 1000, 6),
            " / ".join(sig(w[a] * 1000, 2) for a in "xyz") + " mm",
            " / ".join(sig(h[a] * 100, 3) for a in "xyz") + " cm",
            DOC_KEEP, DOC_KEEP, sig(c["REFLY_MARGIN"], 6),
            f"x {mm(rw['x'])} mm", f"x {cm(rh['x'])}, y {cm(rh['y'])} cm"]


# ================================================================ docs/transfer.md
TRANSFER = "docs/transfer.md"


@figure("transfer.comparison", TRANSFER,
        "| baseline | {cell} | {cell} | {cell} |\n| degraded | {cell} | {cell} | {cell} |\n"
        "| learned_px4 | {cell} | {cell} | {cell} |\n| learned_ppi | {cell} | {cell} | {cell} |")
def transfer_comparison():
    """validate (helix, x500, 5 seeds): horizontal RMS over the baseline's, our plant."""
    runs = validate()["runs"]
    base = runs["baseline"]["rms"]["horizontal"]
    rows = [f"1.00 ({fixed(base, 3)} m)"]
    for label in ("degraded", "learned_px4", "learned_ppi"):
        ratio = fixed(runs[label]['ratio_to_baseline_horizontal'], 2)
        rows.append(ratio if label == "degraded" else f"**{ratio}**")
    return [cell for row in rows for cell in (row, DOC_KEEP, DOC_KEEP)]



@figure("transfer.feedforward", TRANSFER,
        "With velocity feed-forward (`--feedforward`) PX4's baseline drops to {n} mm; "
        "learned_px4 is then {n}x and learned_ppi {n}x of it, degraded {n}x")
def transfer_feedforward():
    """validate --feedforward: baseline horizontal RMS [mm], ratios of the other three."""
    runs = validate("--feedforward")["runs"]
    return [fixed(runs['baseline']['rms']['horizontal'] * 1000, 0),
            *(fixed(runs[k]['ratio_to_baseline_horizontal'], 2)
              for k in ("learned_px4", "learned_ppi", "degraded"))]


@figure("transfer.clamp", TRANSFER,
        "(helix, `rcac-companion params export --clamp`) {word} values move: MPC_XY_P {n} -> {n} "
        "with MPC_XY_VEL_P_ACC and MPC_XY_VEL_I_ACC compensating, MPC_Z_VEL_P_ACC {n} -> {n} "
        "and MPC_Z_P {n} -> {n} with each other, MC_ROLL_P {n} -> {n} with MC_ROLLRATE_P "
        "and MC_ROLLRATE_I")
def transfer_clamp():
    """params export --clamp (x500): how many values move; the out-of-range ones, from/to."""
    clamped = params_export()["clamped"]
    m = clamp_mapping()
    moved = [sig(m.unclamped[n], 3) for n in
             ("MPC_XY_P", "MPC_Z_VEL_P_ACC", "MPC_Z_P", "MC_ROLL_P")]
    to = [sig(m.values[n], 6) for n in ("MPC_XY_P", "MPC_Z_VEL_P_ACC", "MPC_Z_P", "MC_ROLL_P")]
    return [NUMBER_WORDS.get(len(clamped), str(len(clamped))),
            *(v for pair in zip(moved, to) for v in pair)]


@figure("transfer.sign-flip", TRANSFER,
        "The learned z integral is negative (k_i = {n}, MPC_Z_VEL_I_ACC = {n}) and PX4's range "
        "[{n}, {n}] holds no such value: the clamp makes it {n},")
def transfer_sign_flip():
    """The learned helix z k_i, its unclamped MPC_Z_VEL_I_ACC, PX4's range, the clamp."""
    from sim.px4_parameters import PX4_PARAMETERS

    m = clamp_mapping()
    k_i = float(learning_run("default", "helix").gains[LOOPS.index("z"), 2])
    p = PX4_PARAMETERS["MPC_Z_VEL_I_ACC"]
    return [fixed(k_i, 3), sig(m.unclamped["MPC_Z_VEL_I_ACC"], 3), sig(p.minimum, 6),
            sig(p.maximum, 6),
            f"+{sig(params_export()['parameters']['MPC_Z_VEL_I_ACC'], 6)}"]


@figure("transfer.phase-margin", TRANSFER,
        "had {n}/{n} deg on the x500 and {n}/{n} deg on SIH, where real PX4 rang at 1.3 Hz "
        "(docs/prediction.md). On the x500 {n} -> {n} and {n} -> {n}; learned_px4's horizontal "
        "RMS stays {n} m")
def transfer_phase_margin():
    """The margin step: roll/pitch margins before it (x500, SIH), MC_ROLL_P and MC_PITCH_P
    from/to on the x500, learned_px4's horizontal RMS in validate."""
    x500, sih = params_export()["report"], sih_export()["report"]
    roll, pitch = margin_line(x500, "MC_ROLL_P"), margin_line(x500, "MC_PITCH_P")
    learned = validate()["runs"]["learned_px4"]["rms"]["horizontal"]
    return [roll[2], pitch[2], margin_line(sih, "MC_ROLL_P")[2],
            margin_line(sih, "MC_PITCH_P")[2], roll[0], sig(float(roll[1]), 3), pitch[0],
            sig(float(pitch[1]), 3), fixed(learned, 4)]


def sih_export() -> dict:
    """params export --clamp of the default helix gains on sih-quadx in px4-gps."""
    return params_export("--vehicle", "sih-quadx", "--environment", "px4-gps")


@figure("transfer.xy-shared", TRANSFER,
        "the discarded difference reported (here {n}% on k_p1, {n}% on k_p2, {n}% on k_i)")
def transfer_xy_shared():
    """params export: the x/y difference discarded by the mean, per gain [%]."""
    d = clamp_mapping().xy_discarded
    return [fixed(100 * d[k], 0) for k in ("k_p1", "k_p2", "k_i")]


@figure("transfer.structure-aware-roll", TRANSFER,
        "by (1 + k_p2) / k_p2 ({n}x for the learned roll loop, k_p2 = {n})")
def transfer_structure_aware_roll():
    """Structure-aware mapping: the factor on the roll loop's integral term, its k_p2."""
    k_p2 = float(learning_run("default", "helix").gains[LOOPS.index("roll"), 1])
    return [fixed((1 + k_p2) / k_p2, 0), fixed(k_p2, 2)]


@figure("transfer.px4-defaults-physical", TRANSFER,
        "PX4 defaults in physical units (m = {n} kg): XY velocity P {n} N s/m, I {n} N/m; Z P "
        "{n} N s/m, I {n} N/m")
def transfer_px4_defaults_physical():
    """PX4's default velocity gains in physical units on the paper's vehicle."""
    from rcac_companion.transfer.px4_mapping import px4_physical
    from sim.px4_parameters import px4_defaults
    from sim.vehicles import PAPER

    p = px4_physical(px4_defaults(), PAPER)
    return [sig(PAPER.mass_kg, 6), *(fixed(p[n], d) for n, d in (
        ("MPC_XY_VEL_P_ACC", 2), ("MPC_XY_VEL_I_ACC", 2), ("MPC_Z_VEL_P_ACC", 2),
        ("MPC_Z_VEL_I_ACC", 2)))]


@functools.cache
def transfer_study(seeds: int = 2) -> dict:
    """benchmarks/transfer_study.py's mapping and sensitivity tables (no timing)."""
    import transfer_study as study

    from rcac_companion.gains import load_gains

    gains = load_gains(default_gains_file())
    return {"mappings": study.mapping_table(gains, seeds),
            "sensitivity": study.sensitivity_table(gains, seeds)}


@figure("transfer.mappings", TRANSFER,
        "(horizontal RMS [m], 2 seeds; the learned law itself: {n}, baseline {n}):\n\n"
        "| mapping | unclamped (values outside PX4 ranges) | clamped into PX4's ranges |\n"
        "|---|---|---|\n"
        "| **matched** (default): P = k_p2, K and I solved so all three coefficients agree "
        "| {cell} | {cell} |\n"
        "| structure-aware (px4.md): P = k_p2, I = k_i, K = k_p1 (1 + k_p2) / k_p2 | {cell} "
        "| {cell} |\n"
        "| one-to-one: K = k_p1, P = k_p2, I = k_i | {cell} | {cell} |", slow=True)
def transfer_mappings():
    """transfer_study.py: the three mappings, unclamped and clamped, 2 seeds."""
    t = transfer_study()["mappings"]
    bold = [f"**{v}**" for v in t["matched"]]
    return [t["learned_ppi"], t["baseline"], *bold, *t["structure-aware"], *t["one-to-one"]]


SENSITIVITY_ROWS = [(lag, delay) for lag in (12.5, 25, 50) for delay in (0, 10, 20)]


@figure("transfer.sensitivity", TRANSFER, "\n".join(
    f"| {lag:g} ms | {delay:g} ms | {{cell}} | {{cell}} | {{cell}} | {{cell}} |"
    for lag, delay in SENSITIVITY_ROWS), slow=True)
def transfer_sensitivity():
    """transfer_study.py: horizontal RMS against motor lag and delay, 2 seeds."""
    rows = transfer_study()["sensitivity"]
    return [row[k] for row in rows
            for k in ("baseline", "degraded", "learned_px4", "learned_ppi")]


# ================================================================ docs/prediction.md
PREDICTION = "docs/prediction.md"


def flights_dir() -> Path:
    """Where the real PX4 SITL flights are: $RCAC_FLIGHTS_DIR or ../shared beside ROOT."""
    env = os.environ.get("RCAC_FLIGHTS_DIR")
    return Path(env) if env else ROOT.parent / "shared" / "data" / "px4-sitl" / "flights"


@functools.cache
def predictions(estimator: str) -> dict:
    """validate --against every flight, sih-quadx, px4-gps, 4 seeds, as the slow test does."""
    files = [str(flights_dir() / f"{label}.npz") for label in FLIGHT_LABELS]
    doc = cli_json("validate", "--against", *files, "--vehicle", "sih-quadx", "--environment",
                   "px4-gps", "--seeds", "4", "--estimator", estimator)
    return doc


def prediction_by_label(estimator: str) -> dict:
    return {f["label"]: f for f in predictions(estimator)["flights"]}


@figure("prediction.horizontal", PREDICTION, "\n".join(
    f"| {label} | {{n}} | {{n}} | **{{n}}** | {{n}} | {{n}} |" if label == "degraded_1" else
    f"| {label} | {{n}} | {{n}} | {{n}} | {{n}} | {{n}} |" for label in FLIGHT_LABELS),
    slow=True, needs_flights=True)
def prediction_horizontal():
    """validate --against: horizontal RMS real, drawn and recorded, each ratio to the real."""
    drawn, recorded = prediction_by_label("drawn"), prediction_by_label("recorded")
    out = []
    for label in FLIGHT_LABELS:
        d, r = drawn[label], recorded[label]
        out += [fixed(d['real']['horizontal'], 3), fixed(d['predicted']['horizontal'], 3),
                fixed(d['ratio']['horizontal'], 2), fixed(r['predicted']['horizontal'], 3),
                fixed(r['ratio']['horizontal'], 2)]
    return out


def ratio_fields(group: str) -> list[str]:
    drawn = predictions("drawn")["ratios_to_baseline"][group]
    recorded = predictions("recorded")["ratios_to_baseline"][group]
    return [fixed(drawn['real'], 2), fixed(drawn['predicted'], 2),
            signed_percent(drawn["predicted"] / drawn["real"]), fixed(recorded['predicted'], 2),
            signed_percent(recorded["predicted"] / recorded["real"])]


@figure("prediction.ratios", PREDICTION,
        "Ratios to the baseline (horizontal): degraded real {n}, drawn {n} ({n} %), recorded {n} "
        "({n} %); learned_sih real {n}, drawn {n} ({n} %), recorded {n} ({n} %); learned_x500 "
        "real {n}, drawn {n} ({n} %), recorded {n} ({n} %).", slow=True, needs_flights=True)
def prediction_ratios():
    """validate --against: each parameter set's horizontal RMS over the baseline's."""
    return [v for g in ("degraded", "learned_sih", "learned_x500") for v in ratio_fields(g)]


ATTITUDE_LABELS = ("learned_sih_1", "learned_sih_2", "learned_x500_1", "learned_x500_2",
                   "baseline_1")


@figure("prediction.attitude", PREDICTION, "\n".join(
    f"| {label} | {{n}} / {{n}} | {{n}} / {{n}} | {{n}} / {{n}} |" for label in ATTITUDE_LABELS),
    slow=True, needs_flights=True)
def prediction_attitude():
    """validate --against, drawn: roll std, tilt max [deg], roll-rate RMS, real / predicted."""
    drawn = prediction_by_label("drawn")
    out = []
    for label in ATTITUDE_LABELS:
        real, pred = drawn[label]["real"], drawn[label]["predicted"]
        out += [fixed(real['roll_std_deg'], 1), fixed(pred['roll_std_deg'], 1),
                fixed(real['tilt_max_deg'], 0), fixed(pred['tilt_max_deg'], 0),
                fixed(real['roll_rate_rms'], 2), fixed(pred['roll_rate_rms'], 2)]
    return out


@figure("prediction.margin-step", PREDICTION,
        "On sih-quadx: MC_ROLL_P {n} -> {n}, MC_PITCH_P {n} -> {n}.")
def prediction_margin_step():
    """params export --clamp on sih-quadx, px4-gps: the margin step's MC_ROLL_P, MC_PITCH_P."""
    report = sih_export()["report"]
    roll, pitch = margin_line(report, "MC_ROLL_P"), margin_line(report, "MC_PITCH_P")
    return [roll[0], fixed(float(roll[1]), 2), pitch[0], fixed(float(pitch[1]), 2)]


@functools.cache
def learned_sih_with_margin() -> dict:
    """learned_sih_1 predicted (drawn, 4 seeds) with MC_ROLL_P and MC_PITCH_P as the margin
    step sets them on sih-quadx in px4-gps, the rest of the flight's parameters kept."""
    import dataclasses

    from rcac_companion.transfer.real_flights import load_real_flight, predict
    from sim.environment import ENVIRONMENTS
    from sim.vehicles import SIH_QUADX

    flight = load_real_flight(flights_dir() / "learned_sih_1.npz")
    margin = {n: sih_export()["parameters"][n] for n in ("MC_ROLL_P", "MC_PITCH_P")}
    lowered = dataclasses.replace(flight, parameters=flight.parameters | margin)
    return predict(lowered, SIH_QUADX, ENVIRONMENTS["px4-gps"], seeds=4)


@figure("prediction.margin-step-effect", PREDICTION,
        "Predicted with learned_sih's setpoints: roll std {n} -> {n} deg, tilt {n} -> {n} deg, "
        "roll-rate RMS {n} -> {n} rad/s, horizontal RMS {n} -> {n} m ({n}x the baseline's {n}).",
        slow=True, needs_flights=True)
def prediction_margin_step_effect():
    """learned_sih_1 predicted as flown and with the margin step's attitude P (drawn)."""
    before = prediction_by_label("drawn")["learned_sih_1"]["predicted"]
    after = learned_sih_with_margin()
    baseline = prediction_by_label("drawn")["baseline_1"]["predicted"]["horizontal"]
    return [fixed(before["roll_std_deg"], 1), fixed(after["roll_std_deg"], 1),
            fixed(before["tilt_max_deg"], 0), fixed(after["tilt_max_deg"], 1),
            fixed(before["roll_rate_rms"], 2), fixed(after["roll_rate_rms"], 2),
            fixed(before["horizontal"], 3), fixed(after["horizontal"], 3),
            fixed(after["horizontal"] / baseline, 2), fixed(baseline, 3)]


@figure("prediction.margin-step-x500", PREDICTION,
        "On the x500 (validate's default): {n} -> {n}, {n} -> {n}, learned_px4 {n} m either way")
def prediction_margin_step_x500():
    """params export --clamp on the x500: the margin step; validate's learned_px4 RMS."""
    report = params_export()["report"]
    roll, pitch = margin_line(report, "MC_ROLL_P"), margin_line(report, "MC_PITCH_P")
    learned = validate()["runs"]["learned_px4"]["rms"]["horizontal"]
    return [roll[0], fixed(float(roll[1]), 2), pitch[0], fixed(float(pitch[1]), 2),
            fixed(learned, 4)]


# ================================================================ docs/tuning.md
TUNING = "docs/tuning.md"


@functools.cache
def tune(method: str, budget: int, objective: str) -> dict:
    """A seeded search (seed 0, both missions, the default space) as ``tune`` runs it;
    identical on any number of workers (the search is deterministic)."""
    from rcac_companion.tuning.search import Executor, default_space_path, search

    executor = Executor(max(1, min(2, os.cpu_count() or 1)))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            result = search(str(default_space_path()), list(MISSIONS), method, budget,
                            objective, executor, Path(tmp), seed=0)
    finally:
        executor.close()
    ok = [r for r in result.results if r["status"] == "ok"]
    return {"best": result.best, "points": len(result.results),
            "meeting": sum(r["score"] <= 1.0 for r in ok),
            "failed": len(result.results) - len(ok)}


@figure("tuning.random-200-source", TUNING,
        "with `--objective source` the best of {n} random points scores {n} (waypoint RMS at "
        "most {n} cm, helix at most {n} cm)", slow=True)
def tuning_random_200_source():
    """tune --objective source --budget 200 (seed 0): best score, its worst RMS per mission."""
    best = tune("random", 200, "source")["best"]
    worst = {m: max(best["rms"][m][a] for a in "xyz") for m in MISSIONS}
    return ["200", fixed(best['score'], 2), fixed(worst['waypoint'] * 100, 2),
            fixed(worst['helix'] * 100, 1)]


@figure("tuning.de-320-combined", TUNING,
        "`--objective combined --method de --budget 320` (seed 0): best {n}, learned_px4 at "
        "{n}x the PX4 baseline", slow=True)
def tuning_de_320_combined():
    """tune --objective combined --method de --budget 320 (seed 0): best, its transfer ratio."""
    best = tune("de", 320, "combined")["best"]
    return [fixed(best['score'], 2), fixed(max(best['transfer_ratio'].values()), 2)]


@figure("tuning.preset-table", TUNING,
        "| x, y | 1/(s+{n}) | {n} | {n} | 1/(s+{n}) | {n} | {n} |\n"
        "| z | 1/((s+{n})(s+{n})) | {n} | {n} | 1/((s+{n})(s+{n})) | {n} | {n} |\n"
        "| roll, pitch, yaw | 1/(s+{n}) | {n} | {n} | 1/(s+{n}) | {n} | {n} |")
def tuning_preset_table():
    """presets paper.toml and default.toml: G_f poles, R_z, R_theta per loop group."""
    paper, default = preset("paper"), preset("default")
    out = []
    for loop in ("x", "z", "roll"):
        for p in (paper, default):
            out += [sig(-pole, 6) for pole in sorted(p[loop].poles, reverse=True)]
            out += [sci(p[loop].r_z, 1), sci(p[loop].r_theta[0], 1)]
    return out


METHOD_ROWS = [("grid (the paper's)", "grid", 864), ("random (Latin hypercube, scipy.stats.qmc)",
               "random", 864), ("differential evolution (scipy.optimize)", "de", 864),
               ("random", "random", 200), ("differential evolution", "de", 200)]


@figure("tuning.methods", TUNING, "\n".join(
    f"| {label} | {{cell}} | {{cell}} | {{cell}} | {{cell}} | {{cell}} |"
    for label, _, _ in METHOD_ROWS),
    slow=True)
def tuning_methods():
    """bench_tune.py's comparison (source objective, seed 0): best, meeting, failed; the
    winners at the full grid's budget in bold."""
    rows = [tune(method, budget, "source") for _, method, budget in METHOD_ROWS]
    full = [r for r, (_, _, budget) in zip(rows, METHOD_ROWS) if budget == METHOD_ROWS[0][2]]
    best_score = min(r["best"]["score"] for r in full)
    most_meeting = max(r["meeting"] for r in full)
    out = []
    for r in rows:
        score, meeting = fixed(r["best"]["score"], 3), str(r["meeting"])
        if r in full:
            score = f"**{score}**" if r["best"]["score"] == best_score else score
            meeting = f"**{meeting}**" if r["meeting"] == most_meeting else meeting
        out += [DOC_KEEP, score, meeting, str(r["failed"]), DOC_KEEP]
    return out



# ---------------------------------------------------------------- checking and writing
@dataclass
class Outcome:
    """What became of one figure: ok, drifted, skipped or error, with the fields."""

    figure: Figure
    status: str
    fields: list[dict] = field(default_factory=list)
    message: str = ""
    seconds: float = 0.0


def locate(fig: Figure, text: str) -> re.Match:
    """The one place ``fig`` is printed in its doc (FigureError when none or several)."""
    matches = list(fig.regex.finditer(text))
    if len(matches) != 1:
        raise FigureError(f"its template matches {len(matches)} times in {fig.doc}")
    return matches[0]


def evaluate(fig: Figure, root: Path = ROOT) -> Outcome:
    """Recompute ``fig`` and compare it, field by field, with what its doc (under ``root``)
    prints."""
    started = time.perf_counter()
    if fig.needs_flights and not flights_dir().is_dir():
        return Outcome(fig, "skipped", message=f"no real flights at {flights_dir()}")
    try:
        match = locate(fig, (root / fig.doc).read_text())
        printed = list(fig.compute())
        with extra_digits(CHECK_DIGITS):
            precise = list(fig.compute())
        if len(printed) != len(match.groups()):
            raise FigureError(f"{len(printed)} values for {len(match.groups())} fields")
    except FigureError as exc:
        return Outcome(fig, "error", message=str(exc))
    except Exception as exc:  # a figure whose code broke is reported, the others still run
        return Outcome(fig, "error", message=f"{type(exc).__name__}: {exc}")
    fields = []
    for i, (doc, new, exact) in enumerate(zip(match.groups(), printed, precise), start=1):
        if new == DOC_KEEP:
            continue
        wrong = number_mismatches(doc, exact)
        if wrong is None:  # more digits changed the text (an exponent): compare as printed
            wrong = number_mismatches(doc, new)
        fields.append({"field": i, "doc": doc, "computed": new, "agrees": wrong == [],
                       "span": match.span(i), "numbers": wrong})
    status = "ok" if all(f["agrees"] for f in fields) else "drifted"
    return Outcome(fig, status, fields, seconds=time.perf_counter() - started)


def rewrite(outcomes: list[Outcome], root: Path = ROOT) -> list[str]:
    """Replace every drifted field in its doc (under ``root``) with the recomputed text;
    returns the docs changed."""
    by_doc: dict[str, list[dict]] = {}
    for o in outcomes:
        if o.status == "drifted":
            by_doc.setdefault(o.figure.doc, []).extend(f for f in o.fields if not f["agrees"])
    for doc, fields in by_doc.items():
        text = (root / doc).read_text()
        for f in sorted(fields, key=lambda f: f["span"][0], reverse=True):
            start, end = f["span"]
            text = text[:start] + f["computed"] + text[end:]
        (root / doc).write_text(text)
    return sorted(by_doc)


def selected(only: Sequence[str] | None, quick: bool, slow: bool = False) -> list[Figure]:
    """The figures named by ``only`` (fnmatch patterns), the quick ones with ``quick``, the
    slow ones with ``slow``."""
    figs = [f for f in FIGURES if not (quick and f.slow) and not (slow and not f.slow)]
    if only:
        figs = [f for f in figs if any(fnmatch.fnmatchcase(f.name, p) for p in only)]
        if not figs:
            raise SystemExit(f"doc_figures: no figure matches {', '.join(only)} (see --list)")
    return figs


def describe(o: Outcome) -> list[str]:
    """Lines for one figure that did not agree (nothing for one that did)."""
    head = f"{o.figure.doc}: {o.figure.name}"
    if o.status in ("error", "skipped"):
        return [f"{head}: {o.status}: {o.message}"]
    lines = []
    for f in o.fields:
        if not f["agrees"]:
            what = ", ".join(f["numbers"]) if f["numbers"] else "text differs"
            lines.append(f"{head} field {f['field']}: doc {f['doc']!r}, recomputed "
                         f"{f['computed']!r} ({what})")
    return lines


def as_json(outcomes: list[Outcome], seconds: float) -> dict:
    return {"seconds": seconds, "figures": [
        {"name": o.figure.name, "doc": o.figure.doc, "status": o.status, "message": o.message,
         "seconds": o.seconds,
         "fields": [{k: v for k, v in f.items() if k != "span"} for f in o.fields]}
        for o in outcomes]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 if any figure drifted")
    mode.add_argument("--write", action="store_true", help="rewrite drifted fields in place")
    mode.add_argument("--list", action="store_true", help="list the figures")
    ap.add_argument("--only", action="append", metavar="NAME",
                    help="only this figure (fnmatch pattern, e.g. 'learning.*'; repeatable)")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--quick", action="store_true", help="leave out the slow figures")
    which.add_argument("--slow", action="store_true",
                       help="only the slow figures (what CI checks beside the suite)")
    ap.add_argument("--json", action="store_true", help="print the outcome as JSON")
    args = ap.parse_args(argv)
    figs = selected(args.only, args.quick, args.slow)
    if args.list:
        for f in figs:
            print(f"{f.name:34} {f.doc:20} {'slow ' if f.slow else 'quick'} {f.about}")
        return 0
    started = time.perf_counter()
    outcomes = [evaluate(f) for f in figs]
    seconds = time.perf_counter() - started
    if args.json:
        print(json.dumps(as_json(outcomes, seconds), indent=2))
    else:
        for o in outcomes:
            for line in describe(o):
                print(line)
    bad = [o for o in outcomes if o.status in ("drifted", "error")]
    if args.write:
        for doc in rewrite(outcomes):
            print(f"rewrote {doc}", file=sys.stderr)
    counts = {s: sum(o.status == s for o in outcomes) for s in ("ok", "drifted", "error",
                                                                 "skipped")}
    print(f"{len(outcomes)} figures: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
          + f" ({seconds:.1f} s)", file=sys.stderr if args.json else sys.stdout)
    return 1 if bad and args.check else (1 if any(o.status == "error" for o in bad) else 0)


if __name__ == "__main__":
    sys.exit(main())

"""Every table the command prints shows each number whole (issue 16, part 6).

Piped to a file, rich renders at 80 columns (or ``COLUMNS``) and used to fit a wide table by
cutting its cells: ``validate --against`` printed ``171…`` for 171.5 mrad and ``pre…`` for
"predicted", the replay's segment table wrapped "initial parameters (19 changed)" over two
lines. Each table here is rendered from realistic inputs (the figures of the shared PX4 SITL
flights and of this tool's own runs) at 80 and 60 columns and checked: every number of the
input is a whole word of the output, every row label is whole on one line, no line is wider
than the console and no ellipsis appears; on a wide console the table is one table. The
real command is run piped for ``validate --against``, ``report`` and ``replay``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections import Counter
from io import StringIO
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rich.console import Console

from rcac_companion.fitted_tables import FittedTable, natural_width

PX4_SITL = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl"
WIDTHS = (80, 60)
WIDE = 250


def render(print_table, *args, width: int) -> str:
    """What ``print_table(*args, console=...)`` prints on a ``width``-column console."""
    console = Console(file=StringIO(), width=width)
    print_table(*args, console=console)
    return console.file.getvalue()


def words(text: str) -> Counter:
    """The words of ``text`` (box-drawing characters are spaces), counted."""
    return Counter(re.sub("[\u2500-\u257f]", " ", text).split())


def assert_whole(out: str, width: int, numbers: list[str], labels: list[str] = ()) -> None:
    """Every number in ``numbers`` is a word of ``out`` (as often as listed), every label is
    whole on one line, no line is wider than ``width``, and nothing is cut with an ellipsis."""
    widest = max(out.splitlines(), key=len)
    assert len(widest) <= width, f"{len(widest)} > {width}: {widest!r}\n{out}"
    assert "…" not in out, out
    missing = Counter(numbers) - words(out)
    assert not missing, f"not printed whole: {sorted(missing)}\n{out}"
    lines = out.splitlines()
    for label in labels:
        assert any(re.search(rf"(^|\s){re.escape(label)}(\s|$)", line) for line in lines), \
            f"label {label!r} not whole on one line\n{out}"


def continued(out: str) -> int:
    """How many tables were continued (parts after the first)."""
    return out.count("(continued)")


def flights_or_skip() -> Path:
    if not PX4_SITL.is_dir():
        pytest.skip(f"shared PX4 SITL flights not present ({PX4_SITL})")
    return PX4_SITL


# --- the mechanism -----------------------------------------------------------------------

def grid(n_values: int = 9, groups: tuple[str, ...] = ()) -> FittedTable:
    table = FittedTable(title="grid")
    table.add_column("name", justify="left", key=True)
    for i in range(n_values):
        table.add_column(f"c{i}\nunit", group=groups[i] if groups else "")
    table.add_row("first_row", *(f"{1000.25 + i:.2f}" for i in range(n_values)))
    table.add_row("second_row", *(f"{-0.0001234 * (i + 1):.4g}" for i in range(n_values)))
    return table


def header_words(table) -> list[str]:
    return [c.header.split("\n")[0] for c in table.columns]


def test_a_table_that_fits_is_one_table_with_every_column():
    console = Console(file=StringIO(), width=WIDE)
    parts = grid().parts(console)
    assert len(parts) == 1
    assert header_words(parts[0]) == ["name", *(f"c{i}" for i in range(9))]


@pytest.mark.parametrize("width", (80, 60, 40))
def test_a_wide_table_is_split_into_parts_that_fit_each_with_the_key_column(width):
    console = Console(file=StringIO(), width=width)
    table = grid()
    parts = table.parts(console)
    assert len(parts) > 1
    shown = []
    for part in parts:
        assert natural_width(part, console) <= width
        assert header_words(part)[0] == "name"
        shown += header_words(part)[1:]
    assert shown == [f"c{i}" for i in range(9)]  # every value column once, in order
    console.print(table)
    out = console.file.getvalue()
    numbers = [f"{1000.25 + i:.2f}" for i in range(9)] + [f"{-0.0001234 * (i + 1):.4g}"
                                                          for i in range(9)]
    assert_whole(out, width, numbers, ["first_row", "second_row"])
    assert continued(out) == len(parts) - 1


def test_columns_of_a_group_stay_in_one_part_when_the_group_fits():
    console = Console(file=StringIO(), width=80)
    groups = ("a", "a", "a", "a", "b", "b", "b", "b", "b")
    parts = grid(groups=groups).parts(console)
    assert [header_words(p)[1:] for p in parts] == [["c0", "c1", "c2", "c3"],
                                                    ["c4", "c5", "c6", "c7", "c8"]]
    # without groups the first part is filled as far as it goes
    assert len(header_words(grid().parts(console)[0])) > 5


def test_a_group_wider_than_the_console_is_split_column_by_column():
    console = Console(file=StringIO(), width=50)
    parts = grid(groups=("a",) * 9).parts(console)
    assert len(parts) > 1 and all(natural_width(p, console) <= 50 for p in parts)


def test_below_the_narrowest_part_cells_fold_but_are_never_cut():
    console = Console(file=StringIO(), width=12)
    table = grid(n_values=2)
    console.print(table)
    out = console.file.getvalue()
    assert "…" not in out
    assert max(len(line) for line in out.splitlines()) <= 12
    printed = Counter(re.sub(r"[\s\u2500-\u257f]", "", out))
    assert not Counter("first_row second_row 1000.25 1001.25 -0.0001234 -0.0002468"
                       .replace(" ", "")) - printed, out  # every character is printed


def test_a_row_with_the_wrong_number_of_cells_is_refused():
    table = grid(n_values=2)
    with pytest.raises(ValueError, match="3 cells for 3 columns|2 cells"):
        table.add_row("x", "1")


# --- validate --against --------------------------------------------------------------------

AGAINST_COLUMNS = (("horizontal", 100, ".1f"), ("x", 100, ".1f"), ("y", 100, ".1f"),
                   ("z", 100, ".1f"), ("yaw", 1e3, ".1f"), ("roll_std_deg", 1, ".1f"),
                   ("tilt_max_deg", 1, ".0f"), ("roll_rate_rms", 1, ".2f"))


def against_row(values: tuple) -> dict:
    return dict(zip((k for k, _, _ in AGAINST_COLUMNS), values))


# the shared PX4 SITL flights predicted with sih-quadx, px4-gps, 1 seed (learned_sih_1's
# predicted yaw 171.5 mrad was printed "171…"), and a ULog-named flight (a long label)
AGAINST = {
    "vehicle": "sih-quadx", "environment": "px4-gps", "seeds": 1,
    "flights": [
        {"label": "baseline_1",
         "real": against_row((0.3119, 0.1903, 0.2471, 0.1138, 0.02151, 1.31, 4.86, 0.1104)),
         "predicted": against_row((0.3033, 0.1431, 0.2674, 0.1202, 0.000214, 1.38, 4.2,
                                   0.0871)),
         "ratio": {"horizontal": 0.9725}},
        {"label": "learned_sih_1",
         "real": against_row((0.18788, 0.09035, 0.16473, 0.14794, 0.028149, 11.044, 24.319,
                              1.5373)),
         "predicted": against_row((0.16526, 0.07719, 0.14612, 0.15579, 0.17151, 14.970,
                                   28.874, 2.0654)),
         "ratio": {"horizontal": 0.87959}},
        {"label": "fsyrh_log_61_2024-2-6-16-27-02",
         "real": against_row((1.2345, 0.7123, 1.0083, 0.2231, 0.3142, 3.2, 12.6, 0.4321)),
         "predicted": {**against_row((None,) * 8), "unstable": ["seed 0: diverged at 12.3 s"]},
         "ratio": {"horizontal": None}},
    ],
    "ratios_to_baseline": {"learned_sih": {"real": 0.6074, "predicted": 0.5231}},
}


def against_numbers(doc: dict) -> list[str]:
    out = []
    for f in doc["flights"]:
        for which in ("real", "predicted"):
            out += [format(f[which][k] * s, fmt) for k, s, fmt in AGAINST_COLUMNS
                    if f[which][k] is not None]
        if f["ratio"]["horizontal"] is not None:
            out.append(f"{f['ratio']['horizontal']:.2f}")
    return out


@pytest.mark.parametrize("width", WIDTHS)
def test_against_prints_every_figure_whole(width):
    from rcac_companion.cli.tables import print_against

    out = render(print_against, AGAINST, width=width)
    assert "171.5" in words(out)
    assert_whole(out, width, against_numbers(AGAINST),
                 [f["label"] for f in AGAINST["flights"]] + ["predicted"])


def test_against_of_the_shared_flights_is_one_table_at_80_columns():
    from rcac_companion.cli.tables import print_against

    doc = dict(AGAINST, flights=AGAINST["flights"][:2])
    assert continued(render(print_against, doc, width=80)) == 0
    assert continued(render(print_against, AGAINST, width=WIDE)) == 0


# --- report and replay -------------------------------------------------------------------

def report_flight(position_m: tuple, yaw_rad: float, actuation: tuple | None = None,
                  unit: str = "normalized") -> dict:
    rms = dict(zip(("x", "y", "z", "horizontal"), position_m), yaw=yaw_rad)
    keys = ("thrust", "tau_x", "tau_y", "tau_z")
    rms |= dict(zip(keys, actuation or (None,) * 4))
    units = {k: "m" for k in ("x", "y", "z", "horizontal")} | {"yaw": "rad"}
    if actuation:
        units |= {k: unit for k in keys}
    unavailable = {} if actuation else {k: "no /samples/actuation channel" for k in keys}
    return {"rms": rms, "units": units, "unavailable": unavailable, "recovery_note": None}


# report of the shared fly/ recordings (ours, no actuation) and a PX4 ULog (normalized)
REPORT = {"flights": {
    "baseline": report_flight((0.23877, 0.30206, 0.07649, 0.38504), 0.018607),
    "degraded": report_flight((0.41471, 0.85077, 0.31076, 0.94646), 0.015381),
    "learned_sih": report_flight((0.08897, 0.21347, 0.07043, 0.23127), 0.009735),
    "baseline.ulg": report_flight((0.22424, 0.30921, 0.09313, 0.38196), 0.019119,
                                  (0.48359, 0.083387, 0.031769, 0.0080701)),
    "x500 [sim]": report_flight((0.0392, 0.0341, 0.0611, 0.0518), 0.00018,
                                (20.26, 0.00534, 0.00497, 0.00014), unit="N"),
}}


def report_numbers(doc: dict) -> list[str]:
    out = []
    for row in doc["flights"].values():
        rms = row["rms"]
        out += [f"{rms[a] * 100:.2f}" for a in ("x", "y", "z", "horizontal")]
        out.append(f"{rms['yaw'] * 1e3:.2f}")
        out += [f"{rms[a]:.3g}" for a in ("thrust", "tau_x", "tau_y", "tau_z")
                if rms[a] is not None]
    return out


@pytest.mark.parametrize("width", WIDTHS)
def test_report_prints_every_figure_and_label_whole(width):
    from rcac_companion.records.tables import print_report

    out = render(print_report, REPORT, "OUT", 0, width=width)
    assert_whole(out, width, report_numbers(REPORT), list(REPORT["flights"]))
    assert words(out)["normalized"] >= 1


def test_report_is_one_table_on_a_wide_console():
    from rcac_companion.records.tables import print_report

    out = render(print_report, REPORT, "OUT", 0, width=WIDE)
    assert continued(out) == 0
    assert_whole(out, WIDE, report_numbers(REPORT), list(REPORT["flights"]))


def stats_numbers(stats: dict, units: dict) -> list[str]:
    from rcac_companion.records.tables import SCALE

    out = []
    for axis in stats["rms"]:
        scale = SCALE.get(units[axis], (1.0,))[0]
        fmt = ".2f" if units[axis] in SCALE else ".4g"
        out += [format(stats[k][axis] * scale, fmt) for k in ("rms", "max", "p95")
                if stats[k][axis] is not None]
        out.append(str(stats["samples_per_axis"][axis]))
    return out


@pytest.mark.parametrize("width", WIDTHS)
def test_replay_of_a_px4_ulog_prints_every_figure_and_segment_whole(width, tmp_path):
    from rcac_companion.records.replay import replay
    from rcac_companion.records.tables import print_replay

    result = replay(flights_or_skip() / "fly" / "baseline.ulg.gz", tmp_path, plots=False)
    out = render(print_replay, result, tmp_path, 0, width=width)
    position = {a: "m" for a in ("x", "y", "z", "horizontal")} | {"yaw": "rad"}
    numbers = stats_numbers(result, position)
    for key in ("attitude", "rates"):
        numbers += stats_numbers(result[key], result[key]["units"])
    labels = ["x [cm]", "horizontal [cm]", "yaw [mrad]", "p [mrad/s]", "initial"]
    for s in result["segments"]:
        if not s["samples"]:
            continue
        numbers += [f"{s['start_s']:.1f}", f"{s['end_s']:.1f}", str(s["samples"])]
        numbers += [f"{s['rms'][a] * 100:.2f}" for a in ("x", "y", "z", "horizontal")
                    if s["rms"][a] is not None]
        if s["rms"]["yaw"] is not None:
            numbers.append(f"{s['rms']['yaw'] * 1e3:.2f}")
        if s["kind"] == "mode":
            labels.append(s["name"])
        else:
            numbers.append(str(len(s["changed"])))
    assert_whole(out, width, numbers, labels)


# --- learn, validate, params, tune, fly ----------------------------------------------------

LEARN = {"gains": {"x": [1.633, 2.436, 0.1535], "y": [1.56, 2.625, 0.1736],
                   "z": [1.963, 2.814, -0.0402], "roll": [1.088, 0.1099, 0.5735],
                   "pitch": [1.095, 0.138, 0.3302], "yaw": [0.07578, 0.07092, -1.234e-05]},
         "rms_last_20s": {"x": 0.029, "y": 0.0379, "z": 0.0453, "yaw": 9.1e-05},
         "duration_s": 100.0, "hyperparameters": "default", "gains_file": "logs/gains.toml",
         "plots": [], "compute_s": 0.53}


@pytest.mark.parametrize("width", WIDTHS)
def test_learn_prints_every_gain_whole(width):
    from rcac_companion.cli.tables import print_learning_summary
    from rcac_companion.learning.paper import PAPER_GAINS

    out = render(print_learning_summary, LEARN, "waypoint", width=width)
    numbers = [f"{v:.4g}" for gains in LEARN["gains"].values() for v in gains]
    assert_whole(out, width, numbers, list(LEARN["gains"]))
    flat = out.replace(" ", "")
    for loop, paper in PAPER_GAINS["waypoint"].items():
        assert "[" + ",".join(f"{v:.4g}" for v in paper) + "]" in flat, (loop, out)


VALIDATION = {  # helix on x500, 5 seeds (mean, std), from `rcac-companion validate`
    "baseline": ((0.0784, 0.0667, 0.0989, 0.1029, 0.000538, 20.257, 0.04137, 0.04133, 0.00065),
                 (0.0004, 0.0002, 0.00044, 0.0004, 3.2e-05, 0.00017, 0.00053, 0.00043, 7e-06)),
    "degraded": ((0.1552, 0.1312, 0.1983, 0.2033, 0.00023, 20.257, 0.00428, 0.00428, 9e-05),
                 (0.0006, 0.0004, 0.0008, 0.0006, 3e-05, 0.00017, 7e-05, 3e-05, 1e-06)),
    "learned_px4": None,  # unstable
    "learned_ppi": ((1.2363, 0.0329, 0.0251, 1.049, 0.00033, 20.257, 0.00643, 0.00523, 0.0001),
                    (0.0003, 0.0002, 0.0002, 0.0002, 0.00012, 0.00017, 0.00021, 0.00011, 2e-06)),
}


def fake_comparison(feedforward: bool):
    """The attributes of a transfer Comparison that the validate table reads."""
    from rcac_companion.transfer.validate import METRICS

    def summary(label):
        if VALIDATION[label] is None:
            return {"stable": False, "rms": None, "spread": None,
                    "unstable": ["seed 0: diverged at 3.1 s"]}
        mean, std = VALIDATION[label]
        return {"stable": True, "rms": dict(zip(METRICS, mean)),
                "spread": dict(zip(METRICS, std)), "unstable": []}

    def ratio(label):
        a, b = summary(label), summary("baseline")
        return a["rms"]["horizontal"] / b["rms"]["horizontal"] if a["stable"] else None

    scenario = SimpleNamespace(mission=SimpleNamespace(name="helix"),
                               vehicle=SimpleNamespace(name="x500"), duration_s=60.0,
                               settle_s=10.0, feedforward=feedforward)
    mapping = SimpleNamespace(report=lambda: ["CLAMPED MPC_XY_P: 2.24612 -> 2"],
                              mapping=SimpleNamespace(value="matched"))
    return SimpleNamespace(scenario=scenario, seeds=(0, 1, 2, 3, 4),
                           runs={k: [] for k in VALIDATION}, mapping=mapping,
                           summary=summary, ratio_to_baseline=ratio)


@pytest.mark.parametrize("width", WIDTHS)
@pytest.mark.parametrize("feedforward", (False, True))
def test_validate_prints_every_mean_and_spread_whole(width, feedforward):
    from rcac_companion.cli.tables import print_validation
    from rcac_companion.transfer.validate import METRICS

    out = render(print_validation, fake_comparison(feedforward), "OUT", 0, width=width)
    scale = {"yaw": 1e3, "thrust": 1.0, "tau_x": 1e3, "tau_y": 1e3, "tau_z": 1e3}
    numbers = [f"{v * scale.get(m, 100.0):.2f}" for row in VALIDATION.values() if row
               for values in row for m, v in zip(METRICS, values)]
    assert_whole(out, width, numbers, list(VALIDATION))
    # every part of a split table says that learned_px4 was unstable
    assert words(out)["unstable"] >= 1 + continued(out)


def test_validate_is_one_table_on_a_wide_console():
    from rcac_companion.cli.tables import print_validation

    assert continued(render(print_validation, fake_comparison(True), "OUT", 0,
                            width=WIDE)) == 0


@pytest.mark.parametrize("width", WIDTHS)
def test_params_export_and_diff_print_every_value_whole(width):
    from rcac_companion.cli.tables import print_parameter_diff, print_params
    from rcac_companion.gains import LOOPS
    from rcac_companion.transfer.px4_mapping import Mapping, gains_to_px4
    from sim.px4_parameters import px4_defaults
    from sim.vehicles import get_vehicle

    x500 = get_vehicle("x500")
    gains = np.array([LEARN["gains"][loop] for loop in LOOPS])
    mapped = gains_to_px4(gains, x500, Mapping.MATCHED, clamp=True)
    out = render(print_params, mapped, "x500.params", "x500.json", width=width)
    numbers = [f"{v:.6g}" for v in mapped.values.values()]
    numbers += [f"{mapped.unclamped[n]:.6g}" for n, v in mapped.values.items()
                if mapped.unclamped[n] != v]
    assert_whole(out, width, numbers, list(mapped.values))

    defaults = px4_defaults(x500.px4_airframe)
    rows = [{"name": n, "current": defaults.get(n), "target": v,
             "changes": defaults.get(n) != v} for n, v in mapped.values.items()]
    out = render(print_parameter_diff, rows, "logs/gains.toml", width=width)
    numbers = [f"{r['target']:.6g}" for r in rows]
    numbers += [f"{r['current']:.6g}" for r in rows if r["current"] is not None]
    assert_whole(out, width, numbers, [r["name"] for r in rows])


TUNE = {"method": "de", "objective": "combined", "missions": ["waypoint", "helix"],
        "points": 320, "evaluated": 320, "reused": 0, "failed": 12, "seconds": 412.3,
        "executor": "process pool (2 workers)", "best_hyperparameters": None,
        "results": "logs/tune/results.jsonl",
        "leaderboard": [{"index": i, "score": 0.3397 + 0.0123 * i,
                         "values": {"r_theta_xy": 209155.2 / (i + 1), "r_theta_z": 12.0548,
                                    "r_theta_inner": 1.69896 * (i + 1),
                                    "pole_scale_xy": 3.99431, "pole_scale_z": 0.76751,
                                    "p0_inner": 1.2e-07 * (i + 1)}}
                        for i in (17, 203, 4, 88, 150)]}


@pytest.mark.parametrize("width", WIDTHS)
def test_tune_prints_every_point_whole(width):
    from rcac_companion.cli.tables import print_tune

    out = render(print_tune, TUNE, width=width)
    numbers = []
    for rank, row in enumerate(TUNE["leaderboard"], 1):
        numbers += [str(rank), str(row["index"]), f"{row['score']:.4g}"]
        numbers += [f"{v:.4g}" for v in row["values"].values()]
    assert_whole(out, width, numbers, list(TUNE["leaderboard"][0]["values"]))


@pytest.mark.parametrize("width", WIDTHS)
def test_fly_summary_prints_every_figure_whole(width, capsys, monkeypatch):
    """The flight's table (flight/display.py), from the shared learned_sih flight's summary."""
    import json

    from rcac_companion.flight.display import print_flight_summary

    summary = json.loads((flights_or_skip() / "fly" / "learned_sih.fly.json").read_text())
    monkeypatch.setenv("COLUMNS", str(width))
    print_flight_summary(summary)
    out = capsys.readouterr().out
    numbers = [f"{summary['stats'][k][a] * (1e3 if a == 'yaw' else 100):.2f}"
               for k in ("rms", "max", "p95")
               for a in ("x", "y", "z", "horizontal", "yaw")]
    assert_whole(out, width, numbers, ["rms", "max", "p95"])
    assert "cm" in out and "mrad" in out  # the units (once eaten as rich markup)


# --- the real command, piped ---------------------------------------------------------------

def run_piped(*args: str, tmp_path: Path, columns: int | None = None) -> str:
    """``rcac-companion ARGS`` with stdout to a pipe (rich: 80 columns, or ``columns``)."""
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    env.pop("COLUMNS", None)
    if columns is not None:
        env["COLUMNS"] = str(columns)
    proc = subprocess.run([sys.executable, "-m", "rcac_companion.cli", *args],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_validate_against_piped_prints_every_figure_whole(tmp_path):
    import json

    flights = [str(flights_or_skip() / "flights" / f"{n}.npz")
               for n in ("baseline_1", "learned_sih_1")]
    args = ("validate", "--against", *flights, "--vehicle", "sih-quadx", "--environment",
            "px4-gps", "--seeds", "1")
    doc = json.loads(run_piped(*args, "--json", tmp_path=tmp_path))
    for columns in (None, 60):  # 80 fits the two flights in one table; 60 splits it
        out = run_piped(*args, tmp_path=tmp_path, columns=columns)
        assert_whole(out, columns or 80, against_numbers(doc),
                     ["baseline_1", "learned_sih_1", "predicted"])
        assert continued(out) == (1 if columns else 0)


@pytest.mark.parametrize("columns", (None, 60))
def test_report_and_replay_piped_print_every_figure_whole(tmp_path, columns):
    import json

    fly = flights_or_skip() / "fly"
    files = [str(fly / "learned_sih.mcap"), str(fly / "baseline.ulg.gz")]
    width = columns or 80
    doc = json.loads(run_piped("report", *files, "--no-plots", "--json", tmp_path=tmp_path))
    out = run_piped("report", *files, "--no-plots", tmp_path=tmp_path, columns=columns)
    assert_whole(out, width, report_numbers(doc), list(doc["flights"]))

    result = json.loads(run_piped("replay", files[1], "--no-plots", "--json",
                                  tmp_path=tmp_path))
    out = run_piped("replay", files[1], "--no-plots", tmp_path=tmp_path, columns=columns)
    sets = [s for s in result["segments"] if s["kind"] != "mode"]
    assert_whole(out, width, [str(len(s["changed"])) for s in sets] +
                 [f"{s['rms']['horizontal'] * 100:.2f}" for s in result["segments"]
                  if s["samples"]], ["initial", "Offboard"])

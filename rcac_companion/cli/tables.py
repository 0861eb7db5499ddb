"""Terminal tables of results (rich; plain text when stdout is not a terminal), each a
:class:`~rcac_companion.fitted_tables.FittedTable`: split, never cut, when the console is narrow."""

from __future__ import annotations

from rich.console import Console
from rich.markup import escape

from rcac_companion.fitted_tables import FittedTable
from rcac_companion.gains import LOOPS
from rcac_companion.learning.paper import PAPER_GAINS


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def print_learning_summary(summary: dict, mission_name: str,
                           console: Console | None = None) -> None:
    """The 18 learned gains next to the paper's table, the final errors, and where files went."""
    console = console or Console()
    paper = PAPER_GAINS.get(mission_name)
    table = FittedTable(title=f"learned gains, {mission_name} ({summary['duration_s']:g} s, "
                        f"hyperparameters {summary['hyperparameters']})")
    table.add_column("loop", justify="left", key=True)
    for g in ("k_p1", "k_p2", "k_i"):
        table.add_column(g, group="learned")
    if paper:
        table.add_column(f"paper ({mission_name})\n\\[k_p1, k_p2, k_i]", group="paper")
    for loop in LOOPS:
        row = [loop, *(_fmt(v) for v in summary["gains"][loop])]
        if paper:
            row.append("\\[" + ", ".join(_fmt(v) for v in paper[loop]) + "]")
        table.add_row(*row)
    console.print(table)
    key = next(k for k in summary if k.startswith("rms_last_"))
    rms = summary[key]
    window = key.removeprefix("rms_last_")
    console.print(
        f"RMS error over the last {window}: x {rms['x'] * 100:.2f} cm, y {rms['y'] * 100:.2f} cm, "
        f"z {rms['z'] * 100:.2f} cm, yaw {rms['yaw']:.2g} rad"
    )
    # soft_wrap: a path is never broken over lines (it is copied from here)
    console.print(f"compute {summary['compute_s']:.2f} s; gains written to {summary['gains_file']}",
                  soft_wrap=True)
    if summary["plots"]:
        console.print(f"{len(summary['plots'])} figures in {summary['plots'][0].rsplit('/', 1)[0]}",
                      soft_wrap=True)


def print_validation(cmp, out_dir, n_plots: int, console: Console | None = None) -> None:
    """RMS table of a transfer comparison: mean (and std below) over seeds, ratio to
    baseline. Position in cm, yaw in mrad, thrust in N, torque in mN m, to fit a terminal."""
    from rich import box

    from rcac_companion.transfer.validate import METRICS

    console = console or Console()
    sc = cmp.scenario
    setpoints = "velocity feed-forward" if sc.feedforward else "position-only setpoints"
    table = FittedTable(title=f"{sc.mission.name} on {sc.vehicle.name}, {sc.duration_s:g} s, "
                        f"RMS after {sc.settle_s:g} s, mean / std over {len(cmp.seeds)} seeds, "
                        f"{setpoints}",
                        box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    scale = {"yaw": (1e3, "mrad"), "thrust": (1.0, "N"), "tau_x": (1e3, "mNm"),
             "tau_y": (1e3, "mNm"), "tau_z": (1e3, "mNm")}
    table.add_column("controller", justify="left", key=True)
    groups = [("error" if m in ("x", "y", "z", "horizontal", "yaw") else "actuation")
              for m in METRICS]
    for m, group in zip(METRICS, groups):
        name = {"horizontal": "xy", "thrust": "T"}.get(m, m)
        table.add_column(f"{name}\n{scale.get(m, (100.0, 'cm'))[1]}", group=group, min_width=5)
    ratios = []
    for label in cmp.runs:
        s = cmp.summary(label)
        if not s["stable"]:  # "unstable" opens each group, so that every part says it
            table.add_row(label, *("unstable" if i == 0 or groups[i - 1] != g else ""
                                   for i, g in enumerate(groups)))
            continue
        table.add_row(label, *(f"{s['rms'][m] * scale.get(m, (100.0,))[0]:.2f}" for m in METRICS))
        table.add_row("", *(f"[dim]{s['spread'][m] * scale.get(m, (100.0,))[0]:.2f}[/dim]"
                            for m in METRICS))
        if label != "baseline" and cmp.ratio_to_baseline(label) is not None:
            ratios.append(f"{label} {cmp.ratio_to_baseline(label):.2f}")
    console.print(table)
    if ratios:
        console.print("horizontal RMS / baseline: " + ", ".join(ratios))
    for label in cmp.runs:
        for line in cmp.summary(label)["unstable"]:
            console.print(f"{label} unstable: {line}")
    report = cmp.mapping.report()
    if report:
        console.print(f"learned_px4 ({cmp.mapping.mapping.value} mapping):")
        for line in report:
            console.print(f"  {line}")
    console.print(f"comparison.json and {n_plots} figures in {out_dir}", soft_wrap=True)


def print_params(mapped, params_file, json_file, console: Console | None = None) -> None:
    """The mapped PX4 parameters and the mapping's report."""
    console = console or Console()
    table = FittedTable(title=f"PX4 parameters ({mapped.mapping.value} mapping)")
    table.add_column("parameter", justify="left", key=True)
    table.add_column("value")
    table.add_column("before clamping")
    for name, value in mapped.values.items():
        before = mapped.unclamped[name]
        table.add_row(name, f"{value:.6g}", "" if before == value else f"{before:.6g}")
    console.print(table)
    for line in mapped.report():
        console.print(line)
    console.print(f"written: {params_file} and {json_file}")


def print_tune(summary: dict, console: Console | None = None) -> None:
    """Leaderboard of a hyperparameter search."""
    from rich import box

    console = console or Console()
    board = summary["leaderboard"]
    table = FittedTable(title=f"tune {summary['method']}, objective {summary['objective']}, "
                        f"{', '.join(summary['missions'])}: best of {summary['points']} points",
                        box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    for key in ("rank", "point", "score"):
        table.add_column(key, key=True)
    names = list(board[0]["values"]) if board else []
    for name in names:
        table.add_column(escape(name))
    for rank, row in enumerate(board, 1):
        table.add_row(str(rank), str(row["index"]), f"{row['score']:.4g}",
                      *(f"{row['values'][n]:.4g}" for n in names))
    console.print(table)
    console.print(f"{summary['evaluated']} evaluated, {summary['reused']} reused from a previous "
                  f"run, {summary['failed']} failed, {summary['seconds']:.1f} s on "
                  f"{summary['executor']}")
    if summary["best_hyperparameters"]:
        console.print(f"best point written to {summary['best_hyperparameters']} "
                      f"(rcac-companion learn --hyperparameters {summary['best_hyperparameters']})")
    console.print(f"results: {summary['results']}")


def print_parameter_diff(rows: list[dict], label: str,
                         console: Console | None = None) -> None:
    """The parameters an upload would change: name, the vehicle's value, the new one."""
    from rich import box

    console = console or Console()
    table = FittedTable(title=f"parameters: vehicle -> {escape(label)}", box=box.SIMPLE_HEAD)
    table.add_column("parameter", justify="left", key=True)
    for col in ("vehicle", "new", ""):
        table.add_column(col)
    for r in rows:
        cur = "-" if r["current"] is None else f"{r['current']:.6g}"
        table.add_row(r["name"], cur, f"{r['target']:.6g}", "changes" if r["changes"] else "")
    console.print(table)
    n = sum(r["changes"] for r in rows)
    console.print(f"{n} of {len(rows)} parameters would change")


def print_against(doc: dict, console: Console | None = None) -> None:
    """Real vs predicted figures per real flight, the real row and the prediction below it:
    mission flights (position cm, yaw mrad, attitude; the prediction's ratio to the real
    horizontal RMS; each parameter set over the baseline) in one table, attitude-setpoint
    flights (``fly identify``'s: attitude figures and the time-history fit) in another."""

    console = console or Console()
    missions = [f for f in doc["flights"] if f.get("kind") != "attitude"]
    attitude = [f for f in doc["flights"] if f.get("kind") == "attitude"]
    head = f"({doc['vehicle']}, environment {doc['environment']}, {doc['seeds']} seeds)"
    if missions:
        columns = (("horizontal", "xy\ncm", 100, ".1f", "error"),
                   ("x", "x\ncm", 100, ".1f", "error"), ("y", "y\ncm", 100, ".1f", "error"),
                   ("z", "z\ncm", 100, ".1f", "error"),
                   ("yaw", "yaw\nmrad", 1e3, ".1f", "error"),
                   ("roll_std_deg", "roll\nsd\ndeg", 1.0, ".1f", "attitude"),
                   ("tilt_max_deg", "tilt\nmax\ndeg", 1.0, ".0f", "attitude"),
                   ("roll_rate_rms", "p\nRMS\nrad/s", 1.0, ".2f", "attitude"))
        _against_table(console, f"real PX4 flights and the target model {head}: RMS of "
                       "estimate minus setpoint, each flight and its prediction below",
                       missions, columns, "horizontal")
    for group, r in doc.get("ratios_to_baseline", {}).items():
        console.print(f"{group} / baseline (horizontal): real {r['real']:.2f}, predicted "
                      f"{r['predicted']:.2f}")
    if attitude:
        columns = (("roll_std_deg", "roll\nsd\ndeg", 1.0, ".2f", "attitude"),
                   ("pitch_std_deg", "pitch\nsd\ndeg", 1.0, ".2f", "attitude"),
                   ("tilt_max_deg", "tilt\nmax\ndeg", 1.0, ".1f", "attitude"),
                   ("roll_rate_rms", "p\nRMS\nrad/s", 1.0, ".3f", "rates"),
                   ("pitch_rate_rms", "q\nRMS\nrad/s", 1.0, ".3f", "rates"),
                   ("yaw_rate_rms", "r\nRMS\nrad/s", 1.0, ".3f", "rates"),
                   ("roll_fit_pct", "roll\nfit\n%", 1.0, ".0f", "fit"),
                   ("pitch_fit_pct", "pitch\nfit\n%", 1.0, ".0f", "fit"),
                   ("yaw_rate_fit_pct", "r\nfit\n%", 1.0, ".0f", "fit"))
        _against_table(console, f"attitude-setpoint flights and the model {head}: the "
                       "spans replayed from the flight's state; fit: 100 % = the flight, "
                       "0 % = its mean", attitude, columns, "roll_std_deg")
    for f in doc["flights"]:
        if f["predicted"].get("unstable"):
            console.print(f"{f['label']}: predicted unstable: "
                          f"{'; '.join(f['predicted']['unstable'])}")


def _against_table(console: Console, title: str, flights: list[dict], columns: tuple,
                   ratio_key: str) -> None:
    from rich import box

    table = FittedTable(title=title, box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    table.add_column("flight", justify="left", key=True)
    for _, head, _, _, group in columns:
        table.add_column(head, group=group)
    table.add_column("pred/\nreal", group="ratio")
    for f in flights:
        for which in ("real", "predicted"):
            row = f[which]
            cells = ["-" if row.get(k) is None else f"{row[k] * s:{fmt}}"
                     for k, _, s, fmt, _ in columns]
            ratio = f["ratio"].get(ratio_key) if which == "predicted" else None
            table.add_row(escape(f["label"]) if which == "real" else "  predicted", *cells,
                          "" if ratio is None else f"{ratio:.2f}",
                          end_section=which == "predicted")
    console.print(table)

"""Tables that print every number whole (issue 16, part 6): the FittedTable mechanism.

At a console narrower than a table, its value columns are split over parts that fit, each
with the key columns; no cell is cut with an ellipsis or wrapped.
"""

from __future__ import annotations

import re
from collections import Counter
from io import StringIO
from pathlib import Path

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
    return out.count("(continued)")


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

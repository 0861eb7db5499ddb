"""Terminal tables that print every number whole, at any console width.

rich fits a table wider than the console by shrinking its columns: a number then loses its
last digits to an ellipsis (``38…``) and a label wraps mid-label. A :class:`FittedTable` is
declared like rich's ``Table`` (columns, then rows of already formatted cells) and, when it
is rendered, measures the width its cells need on one line each. If that is more than the
console has (80 columns when stdout is a file or a pipe, or ``COLUMNS``), its value columns
are split over several tables, each repeating the key columns (the row's name) and titled
"... (continued)"; columns of one ``group`` stay in one table while the group fits. A wide
console gets the whole table.

No cell is ever wrapped or cut (a header may hold its own line breaks, ``"x\\ncm"``). Only
when the key columns and a single value column are wider than the console (about 30
characters for this tool's tables) are cells folded onto further lines, still whole.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console, ConsoleOptions
from rich.measure import Measurement
from rich.table import Table

UNBOUNDED = 100_000  # console width [characters] at which a table is measured unconstrained


@dataclass(frozen=True)
class _Column:
    header: str
    justify: str
    key: bool
    group: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Row:
    cells: tuple[str, ...]
    end_section: bool


class FittedTable:
    """A rich table whose value columns are split over as many tables as the console width
    needs, so that no cell is ever cut or wrapped.

    ``title`` and ``table_options`` (``box``, ``padding``, ...) are rich ``Table``'s; cells
    are rich markup, as there (escape text that may hold ``[``).
    """

    def __init__(self, title: str | None = None, **table_options: Any) -> None:
        self.title = title
        self.table_options = table_options
        self.columns: list[_Column] = []
        self.rows: list[_Row] = []

    def add_column(self, header: str = "", *, justify: str = "right", key: bool = False,
                   group: str = "", **options: Any) -> None:
        """A column: ``key`` columns name the row and are repeated in every part; value
        columns of one ``group`` (consecutive) are kept in one part while they fit."""
        self.columns.append(_Column(header, justify, key, group, options))

    def add_row(self, *cells: str, end_section: bool = False) -> None:
        """One row, a formatted cell per column in the order they were added."""
        if len(cells) != len(self.columns):
            raise ValueError(f"{len(cells)} cells for {len(self.columns)} columns")
        self.rows.append(_Row(tuple(cells), end_section))

    def table(self, values: Sequence[int], *, fold: bool = False,
              title: str | None = None) -> Table:
        """The rich table of the key columns and the value columns ``values`` (indices into
        the columns added); ``fold``: let cells fold onto further lines (never cut)."""
        keys = [i for i, c in enumerate(self.columns) if c.key]
        shown = keys + list(values)
        table = Table(title=self.title if title is None else title, **self.table_options)
        for i in shown:
            c = self.columns[i]
            # a part that fits is never cut: an ellipsis here is a measuring bug, and shows
            table.add_column(c.header, justify=c.justify, no_wrap=not fold,
                             overflow="fold" if fold else "ellipsis", **c.options)
        for row in self.rows:
            table.add_row(*(row.cells[i] for i in shown), end_section=row.end_section)
        return table

    def parts(self, console: Console, width: int | None = None) -> list[Table]:
        """The tables to print at ``width`` characters (default the console's): one when the
        whole table fits, else the value columns split over several (see the module)."""
        width = console.width if width is None else width
        values = [i for i, c in enumerate(self.columns) if not c.key]
        whole = self.table(values)
        if natural_width(whole, console) <= width:
            return [whole]
        packs: list[list[int]] = [[]]
        for group in self._groups(values):
            if packs[-1] and self._fits(packs[-1] + group, console, width):
                packs[-1] += group
                continue
            if packs[-1]:  # the group opens a new part, split column by column if wider
                packs.append([])
            for i in group:
                if packs[-1] and not self._fits(packs[-1] + [i], console, width):
                    packs.append([])
                packs[-1].append(i)
        tables = []
        for n, pack in enumerate(packs):
            title = self.title if n == 0 or self.title is None else f"{self.title} (continued)"
            table = self.table(pack, title=title)
            if natural_width(table, console) > width:
                table = self.table(pack, fold=True, title=title)
            tables.append(table)
        return tables

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> Iterator[Table]:
        yield from self.parts(console, options.max_width)

    def _fits(self, values: list[int], console: Console, width: int) -> bool:
        return natural_width(self.table(values), console) <= width

    def _groups(self, values: list[int]) -> list[list[int]]:
        groups: list[list[int]] = []
        for i in values:
            if groups and self.columns[groups[-1][-1]].group == self.columns[i].group:
                groups[-1].append(i)
            else:
                groups.append([i])
        return groups


def natural_width(table: Table, console: Console) -> int:
    """The width [characters] ``table`` needs with every cell on one line: its columns'
    widest cells, padding and borders (the title is wrapped to whatever width it gets)."""
    options = console.options.update_width(UNBOUNDED)
    return Measurement.get(console, options, table).maximum

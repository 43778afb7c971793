"""A run's tables in a terminal (``bench run``): whole where they fit, else the columns that
decide each one (:data:`bench.reporting.table_text.COMPACT_COLUMNS`), headers wrapped and cells
whole, never an ellipsis."""

from __future__ import annotations

from bench.cli.render import plain, rich_table


def tables_width() -> int | None:
    """The width ``bench run``'s tables must fit: ``COLUMNS`` where it is set (a pipe too, so
    ``COLUMNS=120 bench run ... | tee run.log`` fits 120), else the terminal's where stdout is
    one. None, no bound, for a pipe or a log file without ``COLUMNS``: every table whole, each
    line as long as its table, since a log is read later in a pager (``less -S``) or an editor,
    grepped and diffed, where a left-out column or a cell folded at rich's 80 columns would
    be worse than a long line."""
    import os

    from rich.console import Console

    if os.environ.get("COLUMNS", "").strip().isdigit() or Console().is_terminal:
        return Console().width
    return None


def print_tables(tables: list[tuple[str, list[str], list[list[str]]]],
                 wide: bool = False) -> int | None:
    """A run's tables, each under its title: whole where they fit :func:`tables_width` (or
    with ``wide``, however wide they are); a table wider than that shows its deciding columns
    (:data:`bench.reporting.table_text.COMPACT_COLUMNS`, as many as fit), its headers wrapped
    to fit and its cells whole, never cut with an ellipsis. Returns the width columns were
    left out to fit, None where every column was shown (so the caller can say where the full
    tables are)."""
    import textwrap

    from bench.cli.render import console

    room = None if wide else tables_width()
    # unbounded: rich would fold cells at its default 80 columns; this wide, it never has to
    out = console(width=room or 100_000)
    out.soft_wrap = False
    left_out = None
    for title, header, cells in tables:
        widths = None  # rich's own: the natural widths, where the table fits
        if room is not None and _width(_natural_widths(header, cells)) > room:
            title, shown, cells = _compact(title, header, cells, room)
            if len(shown) < len(header):
                title += f" ({len(shown)} of its {len(header)} columns)"
                left_out = room
            header, widths = shown, _fitted_widths(shown, cells, room)
        # wrapped here, not by rich, whose wrapped lines keep a trailing space
        shown_title = "\n".join(textwrap.wrap(title, room)) if room else title
        out.print(shown_title, style="table.title", markup=False, highlight=False)
        table = rich_table("", tuple(plain(h) for h in header))
        for i, column in enumerate(table.columns):
            column.overflow = "fold"  # a cell wider than the room folds, never an ellipsis
            if widths is not None:
                column.width = widths[i]
        for row in cells:  # a variant's name, NAME[LABEL], is text, not markup
            table.add_row(*map(plain, row))
        out.print(table)
    return left_out


def _compact(title: str, header: list[str], cells: list[list[str]],
             room: int) -> tuple[str, list[str], list[list[str]]]:
    """The table's deciding columns, as many of them (most deciding first, at least
    :data:`MIN_COMPACT`) as fit ``room`` with no cell folded."""
    from bench.reporting.table_text import compact_table

    shown = compact_table((title, header, cells))
    count = len(shown[1])
    while count > MIN_COMPACT and _width(_fitted_widths(shown[1], shown[2], room)) > room:
        count -= 1
        shown = compact_table((title, header, cells), count)
    return shown


MIN_COMPACT = 3  # e.g. Table 2's generator, refiner, success %: a narrower room folds them


def _natural_widths(header: list[str], cells: list[list[str]]) -> list[int]:
    """Each column's width (without padding) with nothing wrapped."""
    from rich.cells import cell_len

    return [max([cell_len(h), *(cell_len(row[i]) for row in cells)])
            for i, h in enumerate(header)]


def _width(widths: list[int]) -> int:
    """A table's width in rich's default box: a space each side of a cell, a rule between."""
    return sum(widths) + 3 * len(widths) + 1


def _fitted_widths(header: list[str], cells: list[list[str]], room: int) -> list[int]:
    """Column widths that fit ``room`` by wrapping the headers, the widest column first, never
    narrower than a cell or a header's longest word (so cells stay one line each)."""
    from rich.cells import cell_len

    widths = _natural_widths(header, cells)
    floors = [max([*map(cell_len, h.split()), *(cell_len(row[i]) for row in cells)], default=0)
              for i, h in enumerate(header)]
    while _width(widths) > room:
        narrowable = [i for i, w in enumerate(widths) if w > floors[i]]
        if not narrowable:  # the cells alone are too wide: rich folds them (no ellipsis)
            break
        widths[max(narrowable, key=lambda i: widths[i])] -= 1
    return widths

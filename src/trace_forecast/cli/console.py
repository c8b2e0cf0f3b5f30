"""Printing rich tables that are never cut.

Rich sizes a console to the terminal, or to 80 columns (``$COLUMNS``) when output is not a terminal
(a pipe, a file, CI); a wider table then loses its cells to ``…``. :func:`print_wide` measures the
table first and prints it on a console at least that wide: on a narrow terminal the lines wrap,
in a file they are whole; no number is ever replaced by an ellipsis.
"""

from __future__ import annotations

from typing import Any


def print_wide(renderable: Any, *, stderr: bool = False) -> None:
    """Print ``renderable`` (a rich Table...) without truncating it, whatever the console width."""
    from rich.console import Console
    from rich.measure import Measurement

    con = Console(stderr=stderr)
    need = Measurement.get(con, con.options.update_width(10_000), renderable).maximum
    if need > con.width:
        con = Console(stderr=stderr, width=need)
    con.print(renderable)

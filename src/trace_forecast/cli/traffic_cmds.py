"""CLI command ``traffic``: the world model's verdict on every recorded vehicle of a CommonRoad file."""

from __future__ import annotations

from pathlib import Path

import typer

from .main import app


@app.command()
def traffic(
    file: Path = typer.Argument(..., help="a CommonRoad XML file with recorded traffic"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
    raw: bool = typer.Option(False, "--raw", help="judge the tracks as recorded (no smoothing)"),
    plot: Path | None = typer.Option(
        None, "--plot", help="PNG of the rejected vehicles (the worst cases) to write"
    ),
) -> None:
    """Judge every recorded vehicle's trajectory with the world model (docs/real-traffic.md)."""
    from ..errors import InputError, check_writable
    from ..world.traffic import MIN_STEPS, draw_worst, judge_traffic

    check_writable(plot, "--plot", "file")

    if not str(file).lower().endswith(".xml"):
        raise InputError(f"{file}: traffic reads a CommonRoad .xml file; pass one")
    res = judge_traffic(file, raw=raw)
    if plot is not None:
        draw_worst(file, res, plot)
    if as_json:
        from ..bench.single import dumps_json

        typer.echo(dumps_json(res))  # strict JSON: no NaN
        return
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    t = Table("id", "type", "steps", "feasible", "first violation", "reasons",
              title=f"{res['file']} ({'raw' if raw else 'smoothed'} tracks, dt {res['dt_s']:g} s)")  # fmt: skip
    for r in res["vehicles"]:
        ok = r["feasible"]
        mark = Text("yes", style="green") if ok else Text("no" if ok is False else "-", style="red")
        t.add_row(
            str(r["id"]), Text(r["type"]), str(r["steps"]), mark,
            "" if r["first_violation_step"] < 0 else str(r["first_violation_step"]),
            Text(", ".join(r["reasons"])),
        )  # fmt: skip
    con = Console()
    con.print(t)
    share = res["accepted_share"]
    con.print(
        f"accepted (vehicles with >= {MIN_STEPS} states): "
        + (f"{share:.1%}" if share is not None else f"- (no vehicle has {MIN_STEPS} states)")
    )
    if plot is not None:
        con.print(f"worst cases drawn: {plot}")

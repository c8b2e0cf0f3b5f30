"""CLI commands of the check stage: ``trace-forecast check TASK FILE.json``."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from .main import app

if TYPE_CHECKING:
    from ..core import Verdict

_JSON_ROWS = 4096  # verdicts per write when streaming --json


def load_trajectory_file(path: str | Path, t0_s: float | None = None) -> dict[str, Any]:
    """Read and validate a whole trajectory FILE into memory: ``{"t0_s", "dt_s", "trajectories"}``
    with one ``(T, D)`` float array per trajectory (see :mod:`trace_forecast.world.trajectory_file`;
    :func:`check_file` streams instead, for files of any size)."""
    from ..world.trajectory_file import read_trajectory_file

    header, arrays = read_trajectory_file(path, t0_s)
    return {"t0_s": header.t0_s, "dt_s": header.dt_s, "trajectories": arrays}


def check_verdicts(task: str, path: str | Path, t0_s: float | None = None) -> Verdict:
    """Judge every trajectory in a FILE against scenario ``task``: one :class:`Verdict` over all of
    them, in file order. The file is streamed in batches (bounded memory) and fully validated
    before anything is returned; ``t0_s`` overrides the file's.

    Raises:
        TrajectoryFileError: the file is unusable, or its ``dt_s`` is not the scenario's.
    """
    import numpy as np

    from ..core import Verdict
    from ..errors import TrajectoryFileError
    from ..scenario.registry import make_scenario
    from ..world.model import WorldModel
    from ..world.trajectory_file import iter_batches

    sc = make_scenario(task)
    header, batches = iter_batches(path, t0_s)
    if abs(header.dt_s - sc.dt_s) > 1e-9 * max(1.0, sc.dt_s):
        raise TrajectoryFileError(
            str(path),
            "dt_s",
            f"dt_s = {header.dt_s} does not match scenario {sc.id} (dt_s = {sc.dt_s}); resample"
            " the trajectories onto the scenario's grid",
        )
    wm = WorldModel(sc)
    idx, feas, first, reasons = [], [], [], []
    interned: dict[tuple[str, ...], list[str]] = {}
    for b in batches:
        v = wm.check(b.array, t0_s=header.t0_s)
        idx.append(b.index)
        feas.append(v.feasible)
        first.append(v.first_violation_step)
        # One shared list per distinct reason set: 10^6 verdicts hold a few lists, not 10^6.
        reasons.extend(interned.setdefault(tuple(r), list(r)) for r in v.reasons)
    if not idx:
        return Verdict(np.zeros(0, bool), np.zeros(0, np.int64), [])
    order = np.argsort(np.concatenate(idx), kind="stable")
    return Verdict(
        feasible=np.concatenate(feas)[order],
        first_violation_step=np.concatenate(first)[order],
        reasons=[reasons[i] for i in order.tolist()],
    )


def check_file(task: str, path: str | Path, t0_s: float | None = None) -> list[dict[str, Any]]:
    """Judge every trajectory in a FILE against scenario ``task``; one verdict dict per trajectory
    (``feasible``, ``reasons``, ``first_violation_step``), in file order."""
    return check_verdicts(task, path, t0_s).to_json()


def _json_chunks(v: Verdict) -> Iterator[str]:
    """``json.dumps(v.to_json())``, byte for byte, in pieces of :data:`_JSON_ROWS` verdicts."""
    from ..core import Verdict as _V

    n = len(v)
    yield "["
    for s in range(0, n, _JSON_ROWS):
        part = _V(
            v.feasible[s : s + _JSON_ROWS],
            v.first_violation_step[s : s + _JSON_ROWS],
            v.reasons[s : s + _JSON_ROWS],
        )
        yield (", " if s else "") + json.dumps(part.to_json())[1:-1]
    yield "]"


@app.command()
def check(
    task: str = typer.Argument(..., help="Built-in scenario id (T1..T5) or a scenario YAML path."),
    file: Path = typer.Argument(..., help='Trajectory JSON: {"t0_s", "dt_s", "trajectories"}.'),
    as_json: bool = typer.Option(False, "--json", help="Print the verdicts as JSON."),
    t0: float | None = typer.Option(
        None, "--t0", help="Time of the first waypoint [s] (overrides t0_s)."
    ),
) -> None:
    """Judge trajectories with the world model: feasible, reason codes, first violating step."""
    verdicts = check_verdicts(task, file, t0)
    if as_json:
        for piece in _json_chunks(verdicts):
            sys.stdout.write(piece)
        sys.stdout.write("\n")
        sys.stdout.flush()
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    n_ok = int(verdicts.feasible.sum())
    table = Table(title=f"{escape(task)}: {n_ok}/{len(verdicts)} feasible")
    for col in ("#", "feasible", "first violation", "reasons"):
        table.add_column(col)
    for i, v in enumerate(verdicts.to_json()):
        step = v["first_violation_step"]
        table.add_row(
            str(i),
            "[green]yes[/]" if v["feasible"] else "[red]no[/]",
            "" if step < 0 else str(step),
            escape(", ".join(v["reasons"])),
        )
    Console().print(table)

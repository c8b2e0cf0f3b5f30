"""CLI commands of the check stage: ``trace-forecast check TASK FILE.json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from .main import app


def load_trajectory_file(path: str | Path) -> dict[str, Any]:
    """Read a trajectory FILE: ``{"t0_s", "dt_s", "trajectories": [[[x, y, (heading, speed)], ...]]}``."""
    from ..errors import TrajectoryError

    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as e:
        raise TrajectoryError(f"{p}: cannot read the file: {e.strerror}") from e
    except json.JSONDecodeError as e:
        raise TrajectoryError(
            f"{p}: not valid JSON (line {e.lineno}, column {e.colno}): {e.msg}"
        ) from e
    if not isinstance(data, dict) or not isinstance(data.get("trajectories"), list):
        raise TrajectoryError(
            f'{p}: expected an object {{"t0_s": 0.0, "dt_s": ..., "trajectories": [[[x, y, heading, '
            f"speed], ...], ...]}}"
        )
    return data


def check_file(task: str, path: str | Path, t0_s: float | None = None) -> list[dict[str, Any]]:
    """Judge every trajectory in a FILE against scenario ``task``; one verdict dict per trajectory
    (``feasible``, ``reasons``, ``first_violation_step``), in file order."""
    import numpy as np

    from ..errors import TrajectoryError
    from ..scenario.registry import make_scenario
    from ..world.model import WorldModel

    sc = make_scenario(task)
    data = load_trajectory_file(path)
    dt = data.get("dt_s", sc.dt_s)
    if not isinstance(dt, (int, float)) or abs(float(dt) - sc.dt_s) > 1e-9 * max(1.0, sc.dt_s):
        raise TrajectoryError(
            f"{path}: dt_s = {dt} does not match scenario {sc.id} (dt_s = {sc.dt_s}); resample the"
            f" trajectories onto the scenario's grid"
        )
    t0 = float(data.get("t0_s", 0.0)) if t0_s is None else float(t0_s)
    wm = WorldModel(sc)
    out: list[dict[str, Any] | None] = [None] * len(data["trajectories"])
    groups: dict[tuple[int, ...], list[int]] = {}
    arrays = []
    for i, t in enumerate(data["trajectories"]):
        try:
            a = np.asarray(t, dtype=float)
        except (TypeError, ValueError) as e:
            raise TrajectoryError(f"{path}: trajectories[{i}] is not a list of numeric rows") from e
        if a.ndim != 2 or a.shape[1] not in (2, 4) or a.shape[0] < 2:
            raise TrajectoryError(
                f"{path}: trajectories[{i}] must have >= 2 rows of [x, y] or [x, y, heading, speed],"
                f" got shape {a.shape}"
            )
        arrays.append(a)
        groups.setdefault(a.shape, []).append(i)
    for idx in groups.values():  # one batch per (T, D) so ragged files work
        verdicts = wm.check(np.stack([arrays[i] for i in idx]), t0_s=t0).to_json()
        for i, v in zip(idx, verdicts, strict=True):
            out[i] = v
    return [v for v in out if v is not None]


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
    verdicts = check_file(task, file, t0)
    if as_json:
        typer.echo(json.dumps(verdicts))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{task}: {sum(v['feasible'] for v in verdicts)}/{len(verdicts)} feasible")
    for col in ("#", "feasible", "first violation", "reasons"):
        table.add_column(col)
    for i, v in enumerate(verdicts):
        step = v["first_violation_step"]
        table.add_row(
            str(i),
            "[green]yes[/]" if v["feasible"] else "[red]no[/]",
            "" if step < 0 else str(step),
            ", ".join(v["reasons"]),
        )
    Console().print(table)

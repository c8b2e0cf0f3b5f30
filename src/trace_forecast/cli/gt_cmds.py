"""CLI commands of the evaluation stage: ``trace-forecast groundtruth``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from .main import app


def run_groundtruth(
    task: str,
    *,
    update: int = 0,
    seed: int = 0,
    out: Path | None = None,
    use_cache: bool = True,
    show_progress: bool = False,
) -> dict[str, Any]:
    """Γ* for update ``update`` (0 = M1) of the seeded episode of ``task``.

    Returns ``{"size", "epsilon_m", "seconds"}`` (``seconds``: wall time of this call, a cache hit
    only loads) plus ``task, seed, update, t0_s, cached, build_seconds, position_offset_m``. With
    ``out``, writes the trajectories in the DESIGN.md FILE format (``t0_s, dt_s, trajectories``).
    """
    from ..errors import InputError
    from ..evaluate.groundtruth import ground_truth
    from ..scenario.registry import make_scenario
    from ..sim.episode import make_episode

    sc = make_scenario(task)
    ep = make_episode(sc, seed)
    if not 0 <= update < ep.n_updates:
        raise InputError(
            f"--update {update} is out of range: this episode has updates 0..{ep.n_updates - 1}"
            f" (M1..M{ep.n_updates})"
        )
    est = ep.estimate(update)
    if show_progress:
        from rich.markup import escape
        from rich.progress import Progress

        with Progress(transient=True, console=_stderr()) as bar:
            job = bar.add_task(  # a user file's id may hold "[...]": not markup
                f"Γ* {escape(sc.id)} M{update + 1}", total=sc.spec.evaluation.lattice.segments
            )

            def tick(level: int, n_levels: int, nodes: int) -> None:
                bar.update(
                    job,
                    completed=level,
                    total=n_levels,
                    description=f"Γ* level {level}: {nodes} nodes",
                )

            gt = ground_truth(sc, est, use_cache=use_cache, progress=tick)
    else:
        gt = ground_truth(sc, est, use_cache=use_cache)
    result: dict[str, Any] = {
        "size": len(gt),
        "epsilon_m": gt.epsilon_m,
        "seconds": round(gt.seconds, 4),
        "task": sc.id,
        "seed": seed,
        "update": update,
        "t0_s": gt.t0_s,
        "cached": gt.cached,
        "build_seconds": round(gt.build_seconds, 4),
        "position_offset_m": list(gt.position_offset_m),
    }
    if out is not None:
        from ..world.trajectory_file import write_trajectory_file

        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        # Full precision: lattice members sit exactly at the kinematic limits (levels ±1), and the
        # world model's tolerances are ~1e-6 relative, so rounded rows could read as infeasible.
        write_trajectory_file(out, gt.t0_s, gt.dt_s, gt.trajectories)
    return result


def _stderr():
    from rich.console import Console

    return Console(stderr=True)


@app.command()
def groundtruth(
    task: str = typer.Argument(
        ..., help="Built-in id (T1..T5 or full id) or a scenario YAML path."
    ),
    update: int = typer.Option(0, "--update", "-u", help="Measurement update, 0-based (0 = M1)."),
    seed: int = typer.Option(0, "--seed", "-s", help="Episode seed."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    out: Path | None = typer.Option(
        None, "-o", "--out", help="Write the trajectories to this JSON file."
    ),
    no_cache: bool = typer.Option(
        False, "--no-cache", help="Enumerate even if a cached Γ* exists."
    ),
) -> None:
    """Enumerate the ground-truth set Γ* for one update of a seeded episode (cached on disk)."""
    from ..errors import check_writable

    check_writable(out, "--out", "file")
    res = run_groundtruth(
        task, update=update, seed=seed, out=out, use_cache=not no_cache, show_progress=not as_json
    )
    if as_json:
        typer.echo(json.dumps({k: res[k] for k in ("size", "epsilon_m", "seconds")} | res))
        return
    where = "cache" if res["cached"] else f"enumerated in {res['build_seconds']:.2f} s"
    typer.echo(
        f"{res['task']} seed {seed} M{update + 1} (t0 = {res['t0_s']:g} s): |Γ*| = {res['size']}, "
        f"ε = {res['epsilon_m']:g} m, {res['seconds']:.2f} s ({where})"
        + (f"; trajectories written to {out}" if out else "")
    )

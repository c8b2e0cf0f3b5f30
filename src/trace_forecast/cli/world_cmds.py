"""CLI commands of the world stage: ``scenarios``, ``show``, ``render`` (thin over library calls)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from .main import app


def scenario_geojson(scenario: Any) -> dict[str, Any]:
    """The map as one GeoJSON FeatureCollection per layer: navigable, obstacles, restricted, lanes."""
    from shapely.geometry import mapping

    def coll(features: list[dict[str, Any]]) -> dict[str, Any]:
        return {"type": "FeatureCollection", "features": features}

    def polys(geoms: list[Any], layer: str) -> list[dict[str, Any]]:
        return [
            {"type": "Feature", "geometry": mapping(g), "properties": {"layer": layer}}
            for g in geoms
            if not g.is_empty
        ]

    nav = scenario.navigable
    nav_parts = list(getattr(nav, "geoms", [nav]))
    lanes = [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": lane.centerline.tolist()},
            "properties": {
                "layer": "lanes",
                "id": lane.id,
                "kind": lane.kind,
                "width_m": lane.width_m,
                "direction": lane.direction,
                "speed_limit_mps": lane.speed_limit_mps,
                "junction": lane.junction,
            },
        }
        for lane in scenario.lanes
    ]
    return {
        "navigable": coll(polys(nav_parts, "navigable")),
        "obstacles": coll(polys(scenario.obstacles, "obstacles")),
        "restricted": coll(polys(scenario.restricted, "restricted")),
        "lanes": coll(lanes),
    }


def show_dict(scenario: Any, seed: int = 0) -> dict[str, Any]:
    """What ``trace-forecast show TASK --json`` prints (docs/DESIGN.md, CLI contract)."""
    from ..sim.episode import make_episode

    ep = make_episode(scenario, seed)
    lim = scenario.limits
    length, width = scenario.footprint
    d = scenario.to_dict()
    d.update(
        {
            "map": {**d["map"], **scenario_geojson(scenario)},
            "map_spec": d["map"],
            "dt_s": scenario.dt_s,
            "horizon_s": scenario.horizon_s,
            "limits": {
                "max_speed_mps": lim.max_speed_mps,
                "max_accel_mps2": lim.max_accel_mps2,
                "min_turn_radius_m": lim.min_turn_radius_m,
                "max_yaw_rate_radps": lim.max_yaw_rate_radps,
                "max_decel_mps2": lim.max_decel_mps2,
                "min_speed_mps": lim.min_speed_mps,
                "footprint_length_m": length,
                "footprint_width_m": width,
            },
            "seed": seed,
            "behaviour": ep.behaviour,
            "target_initial_state": ep.target[0].tolist(),
            "observer_initial_state": ep.observer[0].tolist(),
            "observation_times_s": [o.t_s for o in ep.observations],
            "observations": [
                {"t_s": o.t_s, "xy": list(o.xy), "sigma_m": o.sigma_m} for o in ep.observations
            ],
            "update_times_s": ep.update_times_s.tolist(),
            "true_trajectory": {
                "t0_s": 0.0,
                "dt_s": scenario.dt_s,
                "trajectories": [ep.target.tolist()],
            },
        }
    )
    return d


@app.command()
def scenarios(as_json: bool = typer.Option(False, "--json", help="print JSON")) -> None:
    """List the built-in scenarios."""
    from ..scenario.registry import list_scenarios

    rows = [{"id": s.id, "domain": s.domain, "summary": s.summary} for s in list_scenarios()]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    t = Table("id", "domain", "summary")
    for r in rows:
        t.add_row(*(Text(r[k]) for k in ("id", "domain", "summary")))  # text, not markup
    Console().print(t)


@app.command()
def show(
    task: str = typer.Argument(..., help="built-in id (T3 or T3-crossing-v1) or a YAML path"),
    seed: int = typer.Option(0, "--seed", help="episode seed"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
    target: int | None = typer.Option(
        None, "--target", help="CommonRoad file: the recorded vehicle id to forecast"
    ),
) -> None:
    """Show a scenario, its map layers and one seeded episode."""
    from ..scenario.registry import make_scenario

    sc = make_scenario(task, target_id=target)
    d = show_dict(sc, seed)
    if as_json:
        typer.echo(json.dumps(d))
        return
    typer.echo(f"{sc.id} ({sc.domain}): {sc.spec.summary}")
    typer.echo(f"dt {sc.dt_s:g} s, horizon {sc.horizon_s:g} s, limits {d['limits']}")
    typer.echo(
        f"episode seed {seed}: behaviour {d['behaviour']}, updates at {d['update_times_s']} s"
    )
    typer.echo("rules:\n" + sc.describe_rules())


@app.command()
def render(
    task: str = typer.Argument(..., help="built-in id or a YAML path"),
    output: Path = typer.Option(..., "-o", "--output", help="PNG file to write"),
    seed: int = typer.Option(0, "--seed", help="episode seed"),
    update: int = typer.Option(-1, "--update", help="update index (0 = M1; -1 = the last)"),
    no_ground_truth: bool = typer.Option(False, "--no-ground-truth", help="skip Γ*"),
    target: int | None = typer.Option(
        None, "--target", help="CommonRoad file: the recorded vehicle id to forecast"
    ),
) -> None:
    """Render the map, agents, observations, the true future and (if available) Γ* to a PNG."""
    from ..errors import check_writable
    from ..scenario.registry import make_scenario
    from ..sim.episode import make_episode
    from ..viz.render import render_scene

    check_writable(output, "--output", "file")
    sc = make_scenario(task, target_id=target)
    ep = make_episode(sc, seed)
    ui = ep.n_updates - 1 if update < 0 else update
    ep.update_step(ui)  # clear error for an out-of-range index
    gt = None
    if not no_ground_truth:
        try:
            from ..evaluate.groundtruth import ground_truth
        except ImportError:
            ground_truth = None  # the evaluation stage is optional here
        if ground_truth is not None:
            gt = ground_truth(sc, ep.estimate(ui)).trajectories
    render_scene(
        sc,
        episode=ep,
        update_index=ui,
        ground_truth=gt,
        show_truth=True,
        out=output,
        title=f"{sc.id}  seed {seed}  M{ui + 1}  t = {ep.update_times_s[ui]:g} s  ({ep.behaviour})",
    )
    typer.echo(str(output))

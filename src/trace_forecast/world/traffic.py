"""The world model's verdict on recorded traffic: is every real driver feasible?

``judge_traffic(path)`` judges every recorded vehicle's (smoothed, or ``raw``) trajectory with the
world model of an imported CommonRoad file, the vehicle as the target and every other recorded
vehicle as a moving agent (``sep.observer`` / ``sep.agent``). The planning problem's ego is left
out here: its trajectory is not recorded (only its start and goal), so a guessed ego path would
judge the guess, not the drivers. ``trace-forecast traffic FILE.xml`` prints it.

Recorded tracks are judged with the track tolerances of :func:`recorded_world_config`: a track is
feasible when a trajectory within those tolerances of it passes every check.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .model import WorldConfig, WorldModel

# Track tolerances for judging smoothed recorded tracks: the median posterior standard deviation of
# the smoother's estimates on the three NGSIM files (position 0.050-0.055 m, heading 0.015-0.016
# rad, speed 0.153-0.158 m/s; docs/real-traffic.md, "Judging recorded tracks"), rounded up.
TRACK_POS_TOL_M = 0.06
TRACK_ANGLE_TOL_RAD = 0.016
TRACK_SPEED_TOL_MPS = 0.16
MIN_STEPS = 20  # vehicles with at least this many recorded states count in accepted_share


def recorded_world_config(dt_s: float = 0.1) -> WorldConfig:
    """The world model's tolerances for judging recorded tracks on a ``dt_s`` grid [s]: a track
    passes when a trajectory within ``TRACK_*_TOL`` of it (each position, heading, speed) passes.

    The speed column is then checked against the step lengths with the slack those tolerances
    imply: each step length may be off by two position tolerances (``2 pos / dt`` as a speed),
    the mean of two speeds by one speed tolerance."""
    return WorldConfig(
        pos_tol_m=TRACK_POS_TOL_M,
        angle_tol_rad=TRACK_ANGLE_TOL_RAD,
        speed_tol_mps=TRACK_SPEED_TOL_MPS,
        speed_consistency_mps=2.0 * TRACK_POS_TOL_M / dt_s + TRACK_SPEED_TOL_MPS,
    )


def judge_traffic(path: str | Path, raw: bool = False) -> dict[str, Any]:
    """Every recorded vehicle of a CommonRoad file judged by the world model.

    Args:
        path: the CommonRoad XML file.
        raw: judge the tracks as recorded instead of smoothed.

    Returns:
        ``{"file", "dt_s", "vehicles": [{"id", "type", "steps", "feasible", "reasons",
        "first_violation_step"}], "accepted_share"}`` (DESIGN.md). ``steps`` is the number of
        recorded states; ``first_violation_step`` counts from the vehicle's first state (-1 when
        feasible); ``accepted_share`` is over the vehicles with at least :data:`MIN_STEPS` states,
        None where there is none. ``feasible`` is None for a vehicle not judged: fewer than two
        states, or a file's only vehicle (no recorded vehicle to observe it).
    """
    from ..scenario.commonroad import imported_file, load_commonroad

    p = str(path)
    _, rec, _, _ = imported_file(p)
    cfg = recorded_world_config(rec.dt_s)
    rows = []
    for v in rec.vehicles:
        # The observer is another recorded vehicle, never the planning problem's ego (its path is
        # a guess, and judging a driver against it would judge the guess): a file's only
        # vehicle is not judged.
        other = next((u.id for u in rec.vehicles if u.id != v.id), None)
        if v.n_steps < 2 or other is None:
            rows.append(_row(v, None, [], -1))
            continue
        sc = load_commonroad(p, target_id=v.id, observer_id=other)  # a target: nothing to announce
        verdict = WorldModel(sc, cfg).check(
            (v.raw if raw else v.states)[None], t0_s=v.t0_step * rec.dt_s
        )
        rows.append(
            _row(
                v,
                bool(verdict.feasible[0]),
                list(verdict.reasons[0]),
                int(verdict.first_violation_step[0]),
            )
        )
    counted = [r for r in rows if r["steps"] >= MIN_STEPS and r["feasible"] is not None]
    share = float(np.mean([r["feasible"] for r in counted])) if counted else None
    return {"file": Path(p).name, "dt_s": rec.dt_s, "vehicles": rows, "accepted_share": share}


def _row(v: Any, feasible: bool | None, reasons: list[str], first: int) -> dict[str, Any]:
    return {
        "id": v.id,
        "type": v.type,
        "steps": v.n_steps,
        "feasible": feasible,
        "reasons": reasons,
        "first_violation_step": first,
    }


def draw_worst(
    path: str | Path,
    result: dict[str, Any],
    out: str | Path,
    n: int = 4,
    at: dict[int, int] | None = None,
) -> Path:
    """A PNG of the map with the rejected vehicles (up to ``n``; the earliest violations first):
    smoothed track, raw track, the footprint at the first violation and the other vehicles there.
    Junction lanes (undirected, drawn with two-headed arrows) are shaded.

    ``at``: instead, draw these vehicles (id → step counted from the vehicle's first state),
    whatever their verdict (e.g. an accepted turn through a junction)."""
    from ..scenario.commonroad import imported_file, load_commonroad, target_chosen_elsewhere
    from ..viz.layers import STYLE, draw_footprint, draw_map
    from ..viz.render import _mpl

    Figure, Canvas, patches = _mpl()
    p = str(path)
    _, rec, _, _ = imported_file(p)
    if at is not None:
        rows = {r["id"]: r for r in result["vehicles"]}
        bad = [{**rows[i], "draw_step": int(k)} for i, k in at.items()]
    else:
        bad = [r for r in result["vehicles"] if r["feasible"] is False]
        bad.sort(key=lambda r: (r["first_violation_step"], r["id"]))
        bad = bad[:n]
    k = max(len(bad), 1)
    fig = Figure(figsize=(6.5 * k, 6.5))
    Canvas(fig)
    for i in range(k):
        ax = fig.add_subplot(1, k, i + 1)
        with target_chosen_elsewhere():  # only the map is drawn when nothing was rejected
            sc = load_commonroad(p, target_id=bad[i]["id"] if bad else None)
        ax.set_facecolor(STYLE["road"]["land"])
        draw_map(ax, patches, sc, STYLE["road"])
        for lane in sc.lanes:
            if lane.junction:  # a junction lanelet (scenario/commonroad/roadmap.py)
                g = lane.polygon
                for part in getattr(g, "geoms", [g]):
                    ax.add_patch(
                        patches.Polygon(np.asarray(part.exterior.coords), closed=True,
                                        facecolor="#f2c14e", alpha=0.18, edgecolor="none",
                                        zorder=2.3)
                    )  # fmt: skip
        if not bad:
            ax.set_title(f"{result['file']}: every vehicle accepted")
            continue
        r = bad[i]
        v = rec.vehicle(r["id"])
        j = max(r.get("draw_step", r["first_violation_step"]), 0)
        ax.plot(*v.raw[:, :2].T, ".", ms=3, color="#ff8c00", label="raw", zorder=6)
        ax.plot(*v.states[:, :2].T, "-", lw=1.5, color="#d62728", label="smoothed", zorder=7)
        draw_footprint(ax, patches, v.states[j], v.length_m, v.width_m, "#d62728", str(v.id), 0.0)
        t = (v.t0_step + j) * rec.dt_s
        for u in rec.vehicles:
            if u.id == v.id or not (u.t0_step <= v.t0_step + j <= u.last_step):
                continue
            draw_footprint(
                ax, patches, u.states[v.t0_step + j - u.t0_step], u.length_m, u.width_m,
                "#1565c0", str(u.id), 0.0,
            )  # fmt: skip
        c = v.states[j, :2]
        ax.set_xlim(c[0] - 20, c[0] + 20)
        ax.set_ylim(c[1] - 20, c[1] + 20)
        ax.set_aspect("equal")
        ax.legend(loc="lower left", fontsize=8)
        verdict = ", ".join(r["reasons"]) if r["reasons"] else "accepted"
        when = "first violation at" if "draw_step" not in r else "drawn at"
        ax.set_title(
            f"{result['file']} vehicle {v.id}: {verdict}\n{when} step {j} (t = {t:.1f} s)",
            fontsize=9,
        )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    return out

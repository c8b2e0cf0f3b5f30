"""CommonRoad scenarios with recorded traffic → :class:`~trace_forecast.scenario.scenario.Scenario`.

``load_commonroad(path, target_id=None, observer_id=None)`` reads the file with the project's own
safe reader (both 2018b and 2020a; no optional package needed), builds the map
(:mod:`.roadmap`), smooths every recorded track (:mod:`trace_forecast.observe.smooth`) and returns a
regular scenario whose ``recording`` holds every recorded vehicle. docs/real-traffic.md describes
what is imported and why.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ScenarioError
from ..recording import RecordedPath, RecordedVehicle, Recording
from ..scenario import ObserverPath, Scenario
from .limits import limits_for
from .reader import CRFile, read_commonroad
from .roadmap import (
    MapTolerance,
    lane_items,
    navigable_road,
    obstacle_polygon,
    polygon_spec,
    tolerance_for,
)

log = logging.getLogger(__name__)

# The planning problem's ego has no shape in the file; CommonRoad's default ego vehicle is
# parameters_vehicle2 (BMW 320i): 4.508 m x 1.610 m.
EGO_FOOTPRINT_M = (4.508, 1.610)

# (file, target) pairs whose default choice was already named in this process: the bench and the
# CLI load one file several times (resolving tasks, budgets, each run), and one line says it.
_ANNOUNCED: set[tuple[str, int]] = set()
# False inside :func:`target_chosen_elsewhere`: the caller re-targets the scenario itself (``run
# --target``, the bench's run-i vehicle), so "chosen by default" would name a vehicle not used.
_NAME_DEFAULT: ContextVar[bool] = ContextVar("trace_forecast_name_default_target", default=True)


@contextmanager
def target_chosen_elsewhere() -> Iterator[None]:
    """Within this block, loading a file without a target does not log the default choice: for
    callers that go on to pick the target themselves (and say which, e.g. ``target_id`` in
    results.csv)."""
    token = _NAME_DEFAULT.set(False)
    try:
        yield
    finally:
        _NAME_DEFAULT.reset(token)


__all__ = [
    "imported_file",
    "is_commonroad_path",
    "load_commonroad",
    "read_commonroad",
    "target_chosen_elsewhere",
]


def is_commonroad_path(name: str | Path) -> bool:
    """True for a path that names a CommonRoad XML file (by its ``.xml`` suffix)."""
    return str(name).lower().endswith(".xml")


@lru_cache(maxsize=8)
def _imported(path: str, mtime_ns: int) -> tuple[CRFile, Recording, MapTolerance, tuple]:
    """Read, smooth and build the map once per file version (cached on path and mtime)."""
    from ...observe.smooth import smooth_tracks

    cr = read_commonroad(path)
    dyn = [o for o in cr.obstacles if o.role == "dynamic"]
    if not dyn:
        raise ScenarioError(
            path, "dynamicObstacle", "the file has no dynamic obstacle to forecast or judge"
        )
    smoothed = smooth_tracks([o.states for o in dyn], cr.dt_s)
    vehicles = tuple(
        RecordedVehicle(
            id=o.id,
            type=o.type,
            length_m=o.shape.length_m,
            width_m=o.shape.width_m,
            t0_step=int(o.steps[0]),
            raw=o.states,
            states=s,
        )
        for o, s in zip(dyn, smoothed, strict=True)
    )
    tol = tolerance_for(_source_attr(path))
    nav = tuple(navigable_road(cr, tol))
    rec = Recording(source=Path(path).name, dt_s=cr.dt_s, vehicles=vehicles)
    return cr, rec, tol, nav


def _source_attr(path: str) -> str:
    from .reader import parse_xml

    return parse_xml(path).get("source", "")


def imported_file(path: str | Path) -> tuple[CRFile, Recording, MapTolerance, tuple]:
    """The parsed file, its recording (smoothed), its map tolerance and navigable polygons."""
    p = Path(path)
    try:
        mtime = p.stat().st_mtime_ns
    except OSError as e:
        raise ScenarioError(str(p), "<file>", f"cannot read the file: {e.strerror}") from e
    return _imported(str(p), mtime)


def default_target(rec: Recording, exclude: int | None) -> tuple[int, str]:
    """The default target: the vehicle with the longest track (first in file order on a tie)."""
    cands = [v for v in rec.vehicles if v.id != exclude]
    if not cands:
        raise ScenarioError(rec.source, "--target", "no recorded vehicle is left to be the target")
    best = max(cands, key=lambda v: v.n_steps)  # max keeps the first of equals
    return best.id, f"the longest recorded track ({best.n_steps} states)"


def load_commonroad(
    path: str | Path, target_id: int | None = None, observer_id: int | None = None
) -> Scenario:
    """A scenario from a CommonRoad XML file.

    Args:
        path: the file (2018a/b or 2020a).
        target_id: the recorded dynamic obstacle to forecast; default: the longest track (the
            choice is logged, once per file and process).
        observer_id: a recorded vehicle as the observer; default: the planning problem's ego (if
            the file has one, moving in a straight line from its initial state to the centre of
            its goal, at the speed that arrives at the middle of the goal's time interval), else
            the longest track other than the target.

    Raises:
        ScenarioError: malformed XML, an unknown version, an unknown target / observer id.
    """
    p = str(path)
    cr, rec, tol, nav = imported_file(p)
    if observer_id is not None:
        rec.vehicle(observer_id)  # a clear error naming the known ids
    if target_id is None:
        target_id, why = default_target(rec, observer_id)
        said = (str(Path(p).resolve()), int(target_id))
        if _NAME_DEFAULT.get() and said not in _ANNOUNCED:
            _ANNOUNCED.add(said)
            log.warning("%s: target %d chosen by default: %s", Path(p).name, target_id, why)
    tgt = rec.vehicle(target_id)
    if observer_id is not None and int(observer_id) == tgt.id:
        raise ScenarioError(p, "--observer", "the observer must be another vehicle than the target")
    ego = cr.planning_problems[0] if cr.planning_problems and observer_id is None else None
    if ego is None and observer_id is None:
        observer_id, _ = default_target(rec, tgt.id)
    observer, obs_spec = _observer(cr, rec, ego, observer_id)
    spec = _spec(cr, rec, tol, nav, tgt, obs_spec)
    from ..registry import load_spec

    return Scenario(
        load_spec(spec, p),
        source=p,
        recording=rec,
        target_id=tgt.id,
        observer_path=observer,
    )


def _observer(cr: CRFile, rec: Recording, ego: Any, observer_id: int | None):
    if ego is not None:
        x0 = ego.initial[:2]
        goal = _goal_point(cr, ego)
        t_goal = (
            0.5 * (ego.goal_step[0] + ego.goal_step[1]) * cr.dt_s - ego.initial_step * cr.dt_s
            if ego.goal_step
            else 0.0
        )
        dist = float(np.hypot(*(goal - x0))) if goal is not None else 0.0
        if goal is None or dist < 0.5 or t_goal <= 0:
            # No usable goal: keep the initial heading and speed.
            speed = max(float(ego.initial[3]), 0.01)
            goal = x0 + 10.0 * np.array([math.cos(ego.initial[2]), math.sin(ego.initial[2])])
        else:
            speed = max(dist / t_goal, 0.01)
        wp = np.vstack([x0, goal])
        path = ObserverPath(wp, speed)
        fp = EGO_FOOTPRINT_M
    else:
        v = rec.vehicle(observer_id)
        path = RecordedPath(v, rec.dt_s)
        wp = v.states[:, :2]
        keep = np.r_[True, np.hypot(*np.diff(wp, axis=0).T) > 1e-3]
        wp = wp[keep] if keep.sum() >= 2 else np.vstack([wp[0], wp[0] + [1e-3, 0.0]])
        speed = max(path.speed_mps, 0.01)
        fp = (v.length_m, v.width_m)
    spec = {
        "footprint": {"length_m": fp[0], "width_m": fp[1]},
        "plan": {"waypoints": [[float(a), float(b)] for a, b in wp], "speed_mps": float(speed)},
    }
    return path, spec


def _goal_point(cr: CRFile, ego: Any) -> np.ndarray | None:
    if ego.goal_center is not None:
        return np.asarray(ego.goal_center, dtype=float)
    if ego.goal_lanelets:
        by_id = {ll.id: ll for ll in cr.lanelets}
        pts = [by_id[i].center for i in ego.goal_lanelets if i in by_id]
        if pts:
            # The goal lanelet point nearest the ego: a goal region is reached at its entry.
            allp = np.vstack(pts)
            return allp[np.argmin(np.hypot(*(allp - ego.initial[:2]).T))]
    return None


def _spec(cr, rec, tol, nav, tgt: RecordedVehicle, obs_spec: dict) -> dict[str, Any]:
    from ...sim.recorded import forecast_settings

    navigable = [polygon_spec(q, f"road-{i}") for i, q in enumerate(nav)]
    static = [
        polygon_spec(obstacle_polygon(o), f"obstacle-{o.id}")
        for o in cr.obstacles
        if o.role == "static"
    ]
    xs = np.concatenate([np.asarray(q.exterior.coords) for q in nav])
    allst = np.concatenate([v.states[:, :2] for v in rec.vehicles])
    lo = np.minimum(xs.min(axis=0), allst.min(axis=0)) - 20.0
    hi = np.maximum(xs.max(axis=0), allst.max(axis=0)) + 20.0
    s0 = tgt.states[0]
    name = Path(cr.path).name
    return {
        "id": cr.benchmark_id,
        "domain": "road",
        "summary": f"CommonRoad {cr.version} {cr.benchmark_id}: recorded traffic, target {tgt.id}",
        "description": (
            f"Imported from {name}: {len(cr.lanelets)} lanelets, {len(rec.vehicles)} recorded "
            f"vehicles at {rec.dt_s:g} s. Map tolerance {tol.tolerance_m:g} m, slivers < "
            f"{2 * tol.sliver_m:g} m closed, open ends extended by {tol.open_end_m:g} m."
        ),
        **forecast_settings(),
        "map": {
            "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])],
            "navigable": navigable,
            "obstacles": static,
            "lanes": lane_items(cr),
        },
        "target": {
            "limits": limits_for(tgt.type, tgt.length_m),
            "footprint": {"length_m": tgt.length_m, "width_m": tgt.width_m},
            "initial": {
                "x": float(s0[0]),
                "y": float(s0[1]),
                "heading_deg": math.degrees(float(s0[2])),
                "speed_mps": float(s0[3]),
            },
            "behaviours": [{"name": "recorded", "weight": 1.0}],
        },
        "observer": obs_spec,
        "rules": [
            {
                "id": "road.wrong_way",
                "text": "drive along the lanelets' driving direction",
            }
        ],
    }

"""Reading the structured scene for one request: routes, rules and the encounter with the observer."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Point

from .encounter import classify_encounter
from .prior import PRIOR
from .routes import (
    Route,
    _allowed_orders,
    _branch,
    _extend,
    _fork_route,
    _tail_from,
    successor_chains,
)

_S = PRIOR.scene


@dataclass(frozen=True)
class SceneContext:
    """What the offline proposer reads from the structured scene for one request."""

    start: np.ndarray  # (4,) [x m, y m, heading rad, speed m/s]
    start_t_s: float
    duration_s: float
    routes: tuple[Route, ...]  # routes[0] is straight on along the current lane / course
    lane_id: str | None  # the lane / channel the target is in, None in open water
    rule_ids: tuple[str, ...]
    observer_bearing_rad: float  # bearing of the observer relative to the target's bow (+ = port)
    observer_range_m: float
    head_on: bool
    give_way: bool  # observer on the target's starboard side in a crossing (target gives way)
    marine: bool
    heading_sigma_rad: float = 0.0  # 1-std uncertainty of the estimated heading
    # The speed the prior's speed changes scale with [m/s]: the target's limit, except for a
    # recorded road vehicle (see :func:`speed_scale`); 0 = the limit.
    speed_scale_mps: float = 0.0
    speed_sigma_mps: float = 0.0  # 1-std uncertainty of the estimated speed (recorded only)


def read_scene(request, start: np.ndarray, start_t_s: float, duration_s: float) -> SceneContext:
    """Routes and rule context for continuing from ``start`` for ``duration_s`` seconds."""
    sc = request.scenario
    x, y, h, v = (float(c) for c in start)
    p = Point(x, y)
    reach_m = (
        max(v, _S.reach_speed_fraction * sc.limits.max_speed_mps) * duration_s * _S.reach_factor
        + _S.reach_extra_m
    )
    ext_m = sc.limits.max_speed_mps * duration_s * _S.extend_factor + _S.extend_extra_m

    # The lane / channel the target is in: containing the start, travel direction closest to h.
    best, best_cos, best_pts = None, -2.0, None
    for lane in sc.lanes:
        if not lane.polygon.buffer(_S.lane_buffer_widths * lane.width_m).contains(p):
            continue
        for pts in _allowed_orders(lane):
            line = LineString(pts)
            s = line.project(p)
            q0 = np.asarray(line.interpolate(max(s - _S.probe_m, 0)).coords[0])
            q1 = np.asarray(line.interpolate(min(s + _S.probe_m, line.length)).coords[0])
            c = math.cos(math.atan2(*(q1 - q0)[::-1]) - h)
            if c > best_cos and c > 0.0:
                best, best_cos, best_pts = lane, c, pts

    routes: list[Route] = []
    if best is not None:
        line = LineString(best_pts)
        s0 = line.project(p)
        ahead = _tail_from(line, s0)
        # A road network in short pieces (CommonRoad lanelets, 7-90 m): continue the lane through
        # the pieces that start where it ends, so the route follows the road's curve and every
        # fork (a turn lane at a junction) is a branch of its own.
        chains = successor_chains(sc, ahead, best.id, reach_m)
        main = LineString(_extend(chains[0][0], ext_m))
        name = f"follow {best.kind} {best.id}"
        routes.append(Route(name, np.asarray(main.coords), 0, best.width_m / 2))
        for pts, via in chains[1:]:
            routes.append(_fork_route(pts, via, ext_m))
        for lane in sc.lanes:
            # Cheap first: a lane farther than the reach (plus the lanes' widths, where _branch
            # may join it) can give no branch; real maps have ~10^2 lanes.
            far = reach_m + 2.0 * (lane.width_m + best.width_m)
            if lane.id == best.id or lane.polygon.distance(p) > far:
                continue
            for pts in _allowed_orders(lane):
                r = _branch(main, LineString(pts), p, reach_m, ext_m, lane)
                if r is not None:
                    routes.append(r)
        if sc.domain == "marine":
            # A boat may hold its course rather than follow the channel's centre line (a stand-on
            # vessel should: Rule 17); the straight course line is a route of its own.
            d = np.array([math.cos(h), math.sin(h)])
            pts = np.vstack([[x, y], np.array([x, y]) + d * ext_m])
            routes.append(Route("keep course", pts, 0, best.width_m / 2))
    else:
        d = np.array([math.cos(h), math.sin(h)])
        pts = np.vstack([[x, y], np.array([x, y]) + d * ext_m])
        routes.append(Route("keep course", pts, 0, math.inf))

    # The observer where it is when this continuation starts: the request's state is at t0_s; a
    # deeper node starts later, and the observer's plan is known, so read it off the plan.
    obs = request.observer_state
    if obs is None or len(np.asarray(obs)) < 4 or abs(start_t_s - request.t0_s) > 1e-9:
        obs = sc.observer.states(start_t_s)
    enc = classify_encounter(np.asarray(start, float), np.asarray(obs, float), PRIOR.encounter)
    return SceneContext(
        start=np.asarray(start, dtype=float),
        start_t_s=start_t_s,
        duration_s=duration_s,
        routes=tuple(routes),
        lane_id=best.id if best is not None else None,
        rule_ids=tuple(r.id for r in sc.rules),
        observer_bearing_rad=enc.bearing_rad,
        observer_range_m=enc.range_m,
        head_on=enc.head_on,
        give_way=enc.give_way,
        marine=sc.domain == "marine",
        heading_sigma_rad=float(getattr(request.estimate, "heading_sigma_rad", 0.0)),
        **_recorded_speed(sc, duration_s, request.estimate),
    )


COMFORT_ACCEL_MPS2 = PRIOR.speed_scale.comfort_accel_mps2  # firm but comfortable, a car [m/s²]


def speed_scale(sc, duration_s: float) -> float:
    """The speed [m/s] the prior's speed changes scale with: the target's max speed, or for a
    recorded vehicle ``COMFORT_ACCEL_MPS2 · duration_s / 0.6`` (its largest speed-up)."""
    vmax = float(sc.limits.max_speed_mps)
    if getattr(sc, "recording", None) is None:
        return vmax
    q = PRIOR.speed_scale
    return min(vmax, max(COMFORT_ACCEL_MPS2 * float(duration_s) / q.largest_speed_up, q.min_mps))


def _recorded_speed(sc, duration_s: float, estimate) -> dict[str, float]:
    if getattr(sc, "recording", None) is None:
        return {}  # built-in tasks: unchanged (their numbers are published in docs/results.md)
    return {
        "speed_scale_mps": speed_scale(sc, duration_s),
        "speed_sigma_mps": float(getattr(estimate, "speed_sigma_mps", 0.0)),
    }

"""Manoeuvres of the offline proposer: reading the structured scene, sampling parameters, rolling out.

A manoeuvre is a small parameter vector turned into a trajectory by one closed-loop integrator
over :func:`trace_forecast.sim.kinematics.arc_step` (the project's one kinematic model):

* ``family``: what kind of manoeuvre (keep, slow, speed up, stop, shift, alter course, take a
  branch, imitate a feedback example) — see :data:`FAMILIES`;
* ``route``: which reference path it follows (the current lane / channel / course line, or a
  branch into another lane at a junction), tracked by pure pursuit with ``lookahead_m``;
* ``offset_m``: the lateral offset it ends at, relative to the route, positive to port / left;
* ``dv_mps``: the speed change it ends at; ``turn_rad``: an open-loop course alteration
  (positive to port); ``t_on``/``ramp``: when the change starts and how long it takes, as
  fractions of the segment;
* ``slop``: how far the "believed" limits exceed the true ones (1 = exact). Like a VLM that
  reads "min turn radius 4 m" but draws a tighter turn, a sloppy candidate is integrated with
  looser limits, so it can break kin.curvature / kin.accel / kin.speed. Nothing here consults
  the world model: the integrator only clips to the believed limits.

Everything is vectorised over the candidate batch; the only Python loop is over time steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString, Point

from ..scenario.scenario import Limits
from ..sim.kinematics import arc_step, wrap_angle

# Manoeuvre families; the index is stored per candidate.
FAMILIES: tuple[str, ...] = (
    "keep",  # keep lane / channel / course and speed
    "slow",  # slow down on the same path
    "speed_up",  # speed up on the same path
    "stop",  # come to (near) standstill
    "shift_starboard",  # lateral shift to starboard / right, same path
    "shift_port",  # lateral shift to port / left, same path
    "alter_starboard",  # open-loop course alteration to starboard
    "alter_port",  # open-loop course alteration to port
    "branch",  # follow another lane / channel at a junction
    "imitate",  # replay the controls of a feedback example from here
)
F = {name: i for i, name in enumerate(FAMILIES)}


@dataclass(frozen=True)
class Route:
    """A reference path the target may follow: a polyline ``(P, 2)`` [m] in travel order."""

    name: str
    points: np.ndarray
    side: int  # for branches: +1 turns to port / left, -1 to starboard / right, 0 straight on
    lane_half_width_m: float  # half width of the lane it follows (inf in open water)

    @property
    def sharpest_corner_deg(self) -> float:
        """The largest turn at a single vertex [deg]: a drawn lane curves smoothly, a turn
        across an intersection box is one right-angle corner."""
        d = np.diff(self.points, axis=0)
        d = d[np.linalg.norm(d, axis=1) > 1e-6]
        if len(d) < 2:
            return 0.0
        a = np.arctan2(d[:, 1], d[:, 0])
        return float(np.degrees(np.max(np.abs(wrap_angle(np.diff(a))))))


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


def _orient(points: np.ndarray, heading: float) -> np.ndarray:
    """The polyline in the order whose overall direction agrees best with ``heading``."""
    d = points[-1] - points[0]
    if math.cos(math.atan2(d[1], d[0]) - heading) < 0:
        return points[::-1].copy()
    return points


def _allowed_orders(lane) -> list[np.ndarray]:
    pts = np.asarray(lane.centerline, dtype=float)
    if lane.direction == "forward":
        return [pts]
    if lane.direction == "backward":
        return [pts[::-1].copy()]
    return [pts, pts[::-1].copy()]


def _extend(points: np.ndarray, length_m: float) -> np.ndarray:
    """Append a straight continuation so pure pursuit never runs off the end of a route."""
    d = points[-1] - points[-2]
    n = np.linalg.norm(d)
    if n < 1e-9:
        return points
    return np.vstack([points, points[-1] + d / n * length_m])


def _tail_from(line: LineString, s_m: float) -> np.ndarray:
    """The part of ``line`` from arc length ``s_m`` on, as points (first point = the cut point)."""
    coords = np.asarray(line.coords)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(coords, axis=0), axis=1))]
    keep = coords[cum > s_m + 1e-6]
    cut = np.asarray(line.interpolate(s_m).coords[0])
    return np.vstack([cut, keep]) if len(keep) else np.vstack([cut, coords[-1:]])


def _head_to(line: LineString, s_m: float) -> np.ndarray:
    coords = np.asarray(line.coords)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(coords, axis=0), axis=1))]
    keep = coords[cum < s_m - 1e-6]
    cut = np.asarray(line.interpolate(s_m).coords[0])
    return np.vstack([keep, cut])


def read_scene(request, start: np.ndarray, start_t_s: float, duration_s: float) -> SceneContext:
    """Routes and rule context for continuing from ``start`` for ``duration_s`` seconds."""
    sc = request.scenario
    x, y, h, v = (float(c) for c in start)
    p = Point(x, y)
    reach_m = max(v, 0.5 * sc.limits.max_speed_mps) * duration_s * 1.2 + 5.0
    ext_m = sc.limits.max_speed_mps * duration_s * 2.0 + 20.0

    # The lane / channel the target is in: containing the start, travel direction closest to h.
    best, best_cos, best_pts = None, -2.0, None
    for lane in sc.lanes:
        if not lane.polygon.buffer(0.5 * lane.width_m).contains(p):
            continue
        for pts in _allowed_orders(lane):
            line = LineString(pts)
            s = line.project(p)
            q0 = np.asarray(line.interpolate(max(s - 0.5, 0)).coords[0])
            q1 = np.asarray(line.interpolate(min(s + 0.5, line.length)).coords[0])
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
    obs = np.asarray(obs, dtype=float)
    rel = obs[:2] - start[:2]
    rng_m = float(np.hypot(*rel))
    bearing = float(wrap_angle(math.atan2(rel[1], rel[0]) - h))
    reciprocal = abs(float(wrap_angle(obs[2] - h + math.pi))) < math.radians(20)
    head_on = abs(bearing) < math.radians(20) and reciprocal
    give_way = (not head_on) and -math.radians(112.5) < bearing < 0.0
    return SceneContext(
        start=np.asarray(start, dtype=float),
        start_t_s=start_t_s,
        duration_s=duration_s,
        routes=tuple(routes),
        lane_id=best.id if best is not None else None,
        rule_ids=tuple(r.id for r in sc.rules),
        observer_bearing_rad=bearing,
        observer_range_m=rng_m,
        head_on=head_on,
        give_way=give_way,
        marine=sc.domain == "marine",
        heading_sigma_rad=float(getattr(request.estimate, "heading_sigma_rad", 0.0)),
        **_recorded_speed(sc, duration_s, request.estimate),
    )


# A recorded road vehicle's limits are its type's physical ones (CommonRoad: 50.8 m/s, 11.5 m/s²
# for a car), no scale for what it does next in traffic: the prior's speed changes (fractions of
# the scale: noise 4 %, speed-ups 10-60 %, slow-downs 20-70 % of min(v, scale)) were sized for the
# built-in tasks, whose limits (15 m/s) are near the traffic speed and whose horizons are 7.5 s.
# For a recorded vehicle the largest speed-up is what a comfortable acceleration gives over the
# time left, so the scale shrinks with the remaining horizon (deeper tree nodes change less).
COMFORT_ACCEL_MPS2 = 2.0  # a typical firm but comfortable acceleration of a car [m/s²]


def speed_scale(sc, duration_s: float) -> float:
    """The speed [m/s] the prior's speed changes scale with: the target's max speed, or for a
    recorded vehicle ``COMFORT_ACCEL_MPS2 · duration_s / 0.6`` (its largest speed-up)."""
    vmax = float(sc.limits.max_speed_mps)
    if getattr(sc, "recording", None) is None:
        return vmax
    return min(vmax, max(COMFORT_ACCEL_MPS2 * float(duration_s) / 0.6, 0.5))


def _recorded_speed(sc, duration_s: float, estimate) -> dict[str, float]:
    if getattr(sc, "recording", None) is None:
        return {}  # built-in tasks: unchanged (their numbers are published in docs/results.md)
    return {
        "speed_scale_mps": speed_scale(sc, duration_s),
        "speed_sigma_mps": float(getattr(estimate, "speed_sigma_mps", 0.0)),
    }


_JOIN_M = 1.0  # a lane starting this close to where another ends continues it [m]
_JOIN_DEG = 60.0  # ... if its first direction is within this angle of the other's last one
_MAX_CHAINS = 6  # continuations kept per request (the straightest first)


def _lane_heads(sc) -> list[tuple[object, np.ndarray]]:
    """Every lane in each allowed travel order, cached on the scenario (read once per map)."""
    key = "offline_lane_orders"
    extra = getattr(sc, "_extra", None)
    if extra is not None and key in extra:
        return extra[key]
    out = [(lane, pts) for lane in sc.lanes for pts in _allowed_orders(lane) if len(pts) >= 2]
    if extra is not None:
        extra[key] = out
    return out


def _length(pts: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def _direction(a: np.ndarray, b: np.ndarray) -> float:
    return math.atan2(float(b[1] - a[1]), float(b[0] - a[0]))


def successor_chains(
    sc, ahead: np.ndarray, lane_id: str, reach_m: float
) -> list[tuple[np.ndarray, tuple]]:
    """The current lane ``ahead`` (points from the target on) continued through the lanes that
    start where it ends, up to ``reach_m`` [m] of path: ``[(points, lanes joined)]``, the
    straightest continuation first (smallest total heading change). Without successors it is
    ``[(ahead, ())]``. Pure geometry: a lane continues another when its first point lies within
    ``_JOIN_M`` of the other's last and its first direction is within ``_JOIN_DEG``."""
    heads = _lane_heads(sc)
    done: list[tuple[np.ndarray, tuple]] = []

    def grow(pts: np.ndarray, via: tuple, used: frozenset) -> None:
        if len(done) >= 4 * _MAX_CHAINS:
            return
        if _length(pts) >= reach_m or len(pts) < 2:
            done.append((pts, via))
            return
        end, h_end = pts[-1], _direction(pts[-2], pts[-1])
        nxt = []
        for lane, lp in heads:
            if lane.id in used or np.hypot(*(lp[0] - end)) > _JOIN_M:
                continue
            if abs(float(wrap_angle(_direction(lp[0], lp[1]) - h_end))) > math.radians(_JOIN_DEG):
                continue
            nxt.append((lane, lp))
        if not nxt:
            done.append((pts, via))
            return
        for lane, lp in nxt:
            grow(np.vstack([pts, lp[1:]]), (*via, lane), used | {lane.id})

    grow(np.asarray(ahead, dtype=float), (), frozenset({lane_id}))

    def bend(item):
        d = np.diff(item[0], axis=0)
        d = d[np.linalg.norm(d, axis=1) > 1e-6]
        a = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(1)
        return float(np.sum(np.abs(wrap_angle(np.diff(a))))) if len(a) > 1 else 0.0

    done.sort(key=bend)
    return done[:_MAX_CHAINS]


def _fork_route(pts: np.ndarray, via: tuple, ext_m: float) -> Route:
    """A continuation other than the straightest one, named by where it turns."""
    d = np.diff(pts, axis=0)
    d = d[np.linalg.norm(d, axis=1) > 1e-6]
    turn = float(wrap_angle(math.atan2(d[-1, 1], d[-1, 0]) - math.atan2(d[0, 1], d[0, 0])))
    side = 1 if turn > 0 else -1  # a fork is never "straight on": that is the main route
    lane = via[-1] if via else None
    word = "left" if side > 0 else "right"
    if abs(turn) < math.radians(12):
        word = f"keep {word}"  # a fork of near-parallel lanes, not a turn
    lid = getattr(lane, "id", "?")
    hw = float(getattr(lane, "width_m", 3.5)) / 2
    verb = "" if word.startswith("keep") else "turn "
    return Route(f"{verb}{word} into lane {lid}", _extend(pts, ext_m), side, hw)


def _branch(main: LineString, other: LineString, p: Point, reach_m: float, ext_m: float, lane):
    """A route along ``main`` to where ``other`` meets it, then along ``other`` (or None)."""
    inter = main.intersection(other)
    if inter.is_empty:
        a, b = shapely.ops.nearest_points(main, other)
        if a.distance(b) > lane.width_m:
            return None
        pt = b
    else:
        geoms = list(getattr(inter, "geoms", [inter]))
        pt = min(geoms, key=lambda g: main.project(g.centroid)).centroid
    s_main = main.project(pt)
    if s_main > reach_m:
        return None
    s_other = other.project(pt)
    if other.length - s_other < 5.0:
        return None  # the other lane ends here: nothing to follow
    tail = _tail_from(other, s_other)
    # Turn direction at the junction: tangent of main vs tangent of the branch.
    t_main = np.asarray(main.interpolate(s_main + 1.0).coords[0]) - np.asarray(
        main.interpolate(max(s_main - 1.0, 0)).coords[0]
    )
    # The branch's direction over its next stretch (a diverging slip lane starts almost parallel).
    far = LineString(tail) if len(tail) > 1 else None
    t_oth = (
        np.asarray(far.interpolate(min(0.5 * reach_m, far.length)).coords[0]) - tail[0]
        if far is not None
        else t_main
    )
    turn = float(wrap_angle(math.atan2(t_oth[1], t_oth[0]) - math.atan2(t_main[1], t_main[0])))
    if abs(turn) < math.radians(12) or abs(turn) > math.radians(150):
        return None  # parallel (a lane change, handled by offsets) or a U-turn
    pts = np.vstack([_head_to(main, s_main), tail[1:]]) if s_main > 1e-6 else tail
    side = 1 if turn > 0 else -1
    word = "port" if side > 0 else "starboard"
    if lane.kind == "lane":
        word = "left" if side > 0 else "right"
    return Route(
        f"turn {word} into {lane.kind} {lane.id}", _extend(pts, ext_m), side, lane.width_m / 2
    )


# --- candidates -------------------------------------------------------------------------------


@dataclass
class Candidates:
    """A batch of M manoeuvre parameter vectors (all arrays ``(M,)`` unless noted)."""

    family: np.ndarray  # int index into FAMILIES
    route: np.ndarray  # int index into SceneContext.routes
    offset_m: np.ndarray  # final lateral offset from the route [m], + = port / left
    dv_mps: np.ndarray  # final speed change [m/s]
    turn_rad: np.ndarray  # open-loop course change [rad], + = port
    t_on: np.ndarray  # onset, fraction of the segment
    ramp: np.ndarray  # duration of the change, fraction of the segment
    lookahead: np.ndarray  # pure-pursuit lookahead factor (x nominal)
    slop: np.ndarray  # believed-limit factor (1 = the true limits)
    prior: np.ndarray  # prior weight of each candidate (unnormalised)
    controls: np.ndarray | None = None  # (M, H, 2) open-loop controls for "imitate", else None
    # Re-estimated start speed offset [m/s], reached at once (recorded targets: the estimated
    # speed is uncertain by its sigma); None = 0 for every candidate.
    dv0_mps: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.family)

    @staticmethod
    def concat(parts: list[Candidates], horizon: int) -> Candidates:
        def cat(name):
            return np.concatenate([getattr(c, name) for c in parts])

        ctrl = np.concatenate(
            [
                c.controls if c.controls is not None else np.full((len(c), horizon, 2), np.nan)
                for c in parts
            ]
        )
        names = (
            "family",
            "route",
            "offset_m",
            "dv_mps",
            "turn_rad",
            "t_on",
            "ramp",
            "lookahead",
            "slop",
            "prior",
        )
        dv0 = np.concatenate(
            [c.dv0_mps if c.dv0_mps is not None else np.zeros(len(c)) for c in parts]
        )
        return Candidates(**{n: cat(n) for n in names}, controls=ctrl, dv0_mps=dv0)


def right_setup(ctx: SceneContext) -> bool:
    """Is the target positioned for a turn to starboard / right (offset or angled that way)?"""
    line = LineString(ctx.routes[0].points)
    s = line.project(Point(float(ctx.start[0]), float(ctx.start[1])))
    q0 = np.asarray(line.interpolate(max(s - 0.5, 0.0)).coords[0])
    q1 = np.asarray(line.interpolate(s + 0.5).coords[0])
    rel_h = float(wrap_angle(ctx.start[2] - math.atan2(q1[1] - q0[1], q1[0] - q0[0])))
    hw = ctx.routes[0].lane_half_width_m
    return start_offset(ctx) < -0.2 * hw or rel_h < -math.radians(1.5)


def start_offset(ctx: SceneContext) -> float:
    """Signed lateral offset [m] of the start from the main route (+ = port / left of it)."""
    line = LineString(ctx.routes[0].points)
    p = Point(float(ctx.start[0]), float(ctx.start[1]))
    s = line.project(p)
    q0 = np.asarray(line.interpolate(max(s - 0.5, 0.0)).coords[0])
    q1 = np.asarray(line.interpolate(s + 0.5).coords[0])
    t = (q1 - q0) / max(float(np.linalg.norm(q1 - q0)), 1e-9)
    d = np.array([p.x, p.y]) - np.asarray(line.interpolate(s).coords[0])
    return float(t[0] * d[1] - t[1] * d[0])


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def believed_limits(limits: Limits, slop: np.ndarray) -> Limits:
    """The limits a candidate "believes", per candidate ``(M,)`` arrays (slop 1 = the true ones).

    ``arc_step`` only uses elementwise numpy on the Limits fields, so (M,) arrays broadcast over
    the batch; this keeps the proposer on the project's one kinematic model.
    """
    return Limits(
        max_speed_mps=limits.max_speed_mps * (1.0 + 0.5 * (slop - 1.0)),
        min_speed_mps=np.full_like(slop, limits.min_speed_mps),
        max_accel_mps2=limits.max_accel_mps2 * slop,
        max_decel_mps2=limits.max_decel_mps2 * slop,
        min_turn_radius_m=limits.min_turn_radius_m / slop,
        max_yaw_rate_radps=limits.max_yaw_rate_radps * slop,
    )  # type: ignore[arg-type]


def simulate(
    ctx: SceneContext, cand: Candidates, horizon: int, dt_s: float, limits: Limits
) -> np.ndarray:
    """Roll the candidates out from ``ctx.start``: ``(M, horizon + 1, 4)`` states."""
    M = len(cand)
    R = len(ctx.routes)
    # Routes padded to a common length (repeating the last point gives zero-length segments).
    P = max(len(r.points) for r in ctx.routes)
    pts = np.stack(
        [np.vstack([r.points, np.repeat(r.points[-1:], P - len(r.points), 0)]) for r in ctx.routes]
    )
    seg_a, seg_b = pts[:, :-1], pts[:, 1:]
    seg_d = seg_b - seg_a
    seg_len = np.linalg.norm(seg_d, axis=2)
    cum = np.concatenate([np.zeros((R, 1)), np.cumsum(seg_len, axis=1)], axis=1)
    ri = cand.route
    A, D, L2, C = seg_a[ri], seg_d[ri], np.maximum(seg_len[ri] ** 2, 1e-12), cum[ri]
    PT = pts[ri]

    def project(xy: np.ndarray):
        u = np.clip(np.einsum("msk,msk->ms", xy[:, None] - A, D) / L2, 0.0, 1.0)
        q = A + u[..., None] * D
        d2 = np.sum((xy[:, None] - q) ** 2, axis=2)
        j = np.argmin(d2, axis=1)
        m = np.arange(M)
        s = C[m, j] + u[m, j] * np.sqrt(L2[m, j])
        tang = D[m, j] / np.sqrt(L2[m, j])[:, None]
        cross = tang[:, 0] * (xy[:, 1] - q[m, j, 1]) - tang[:, 1] * (xy[:, 0] - q[m, j, 0])
        return s, cross

    def point_at(s: np.ndarray):
        j = np.clip(np.sum(C <= s[:, None], axis=1) - 1, 0, P - 2)
        m = np.arange(M)
        u = np.clip((s - C[m, j]) / np.sqrt(L2[m, j]), 0.0, 1.0)
        tang = D[m, j] / np.sqrt(L2[m, j])[:, None]
        return PT[m, j] + u[:, None] * D[m, j], tang

    x0 = np.repeat(ctx.start[None], M, axis=0)
    v0 = float(ctx.start[3])
    _, off0 = project(x0[:, :2])
    bl = believed_limits(limits, cand.slop)
    nominal_la = np.maximum(
        limits.min_turn_radius_m * 2.0, 1.2 * np.maximum(v0, 0.3 * limits.max_speed_mps)
    )
    la_m = nominal_la * cand.lookahead
    tf = np.arange(horizon + 1) / horizon  # time fraction of each waypoint
    prog = smoothstep(
        (tf[None] - cand.t_on[:, None]) / np.maximum(cand.ramp[:, None], 1e-3)
    )  # (M, H+1)
    v_start = v0 + (cand.dv0_mps if cand.dv0_mps is not None else 0.0)
    v_ref = np.clip(np.reshape(v_start, (-1, 1)) + cand.dv_mps[:, None] * prog, 0.0, None)
    off_ref = off0[:, None] + (cand.offset_m - off0)[:, None] * prog
    # Open-loop alterations: heading rate spread over the ramp (curvature from it below).
    dprog = np.diff(prog, axis=1)  # (M, H)
    route_mode = ~np.isin(cand.family, [F["alter_starboard"], F["alter_port"], F["imitate"]])
    imitate = cand.family == F["imitate"]

    out = np.empty((M, horizon + 1, 4))
    out[:, 0] = x0
    for k in range(horizon):  # time only; vectorised over candidates
        st = out[:, k]
        accel = (v_ref[:, k + 1] - st[:, 3]) / dt_s
        s, _ = project(st[:, :2])
        la_k = np.maximum(la_m, 1e-3)
        tgt, tang = point_at(s + la_k)
        normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        tgt = tgt + off_ref[:, k + 1, None] * normal
        vec = tgt - st[:, :2]
        alpha = wrap_angle(np.arctan2(vec[:, 1], vec[:, 0]) - st[:, 2])
        kappa_pp = 2.0 * np.sin(alpha) / np.maximum(np.hypot(vec[:, 0], vec[:, 1]), 1e-3)
        arc = np.maximum(0.5 * (st[:, 3] + np.clip(v_ref[:, k + 1], 0, None)) * dt_s, 1e-6)
        kappa_open = cand.turn_rad * dprog[:, k] / arc
        kappa = np.where(route_mode, kappa_pp, kappa_open)
        if imitate.any():
            accel = np.where(imitate, cand.controls[:, k, 0], accel)
            kappa = np.where(imitate, cand.controls[:, k, 1], kappa)
        out[:, k + 1] = arc_step(st, accel, kappa, dt_s, bl)
    return out


def invert_controls(traj: np.ndarray, dt_s: float) -> np.ndarray:
    """Per-step (accel m/s², curvature 1/m) of a trajectory ``(T, 4)``: the arc model's inverse."""
    v = traj[:, 3]
    dh = wrap_angle(np.diff(traj[:, 2]))
    arc = 0.5 * (v[:-1] + v[1:]) * dt_s
    kappa = np.where(arc > 1e-6, dh / np.maximum(arc, 1e-6), 0.0)
    return np.stack([np.diff(v) / dt_s, kappa], axis=1)


# --- the prior --------------------------------------------------------------------------------


def family_weights(ctx: SceneContext) -> dict[str, float]:
    """Prior weight of each family: the common manoeuvres first, as VLMs do (paper, section I).

    Keep lane / course and speed dominates; gentle changes follow; the rule-typical action of the
    encounter (alter to starboard head-on, keep to starboard in a channel, slow when giving way,
    stand on when stand-on) is boosted; the error-prone ones (port alterations, shifts to port /
    into the oncoming lane) keep a small weight, as a VLM sometimes proposes them.
    """
    w = {
        "keep": 4.0,
        "slow": 1.2,
        "speed_up": 0.5,
        "stop": 0.3,
        "shift_starboard": 1.0,
        "shift_port": 0.5,
        "alter_starboard": 0.8,
        "alter_port": 0.4,
        "branch": 1.5 if any(r.side != 0 for r in ctx.routes) else 0.0,
    }
    rules = set(ctx.rule_ids)
    if not ctx.marine:
        w.update(alter_starboard=0.3, alter_port=0.15, shift_port=0.3, stop=0.4)
    elif ctx.lane_id is None:
        w["alter_starboard"] = 1.2  # open water: course alterations are the natural manoeuvre
    if ctx.head_on and "colreg.r14" in rules:
        w["alter_starboard"] += 2.5
        w["shift_starboard"] += 1.0
    if ctx.lane_id is not None and ({"colreg.r9", "colreg.r13"} & rules):
        w["shift_starboard"] += 1.5
    if ctx.give_way and "colreg.r15" in rules:
        w["slow"] += 1.5
        w["alter_starboard"] += 1.0
    if (not ctx.give_way) and (not ctx.head_on) and "colreg.r17" in rules:
        w["keep"] += 2.0  # stand-on: maintain course and speed
    if ctx.head_on and "colreg.r14" in rules:
        w["alter_starboard"] += 1.0  # ... so that it, not "keep", is the single most typical answer
    if ctx.lane_id is not None and any(r.side < 0 for r in ctx.routes) and right_setup(ctx):
        # Set up for a right turn (right of the lane centre, nose angled right): the cue a VLM
        # reads as "it will turn" (paper, Fig. 4, T5) -- the turn becomes the typical answer.
        w["branch"] += 4.0
    return w


def sample_prior(
    ctx: SceneContext,
    rng: np.random.Generator,
    m: int,
    limits: Limits,
    footprint_width_m: float,
    *,
    p_sloppy: float,
    slop_max: float,
    lookahead_max: float,
    offset_scale: float,
    family_scale: dict[str, float] | None = None,
    temperature: float = 1.0,
) -> Candidates:
    """Draw ``m`` manoeuvres from the prior (every candidate's prior weight is 1).

    ``family_scale`` multiplies family weights (lessons from reason codes); ``temperature`` > 1
    flattens the family prior (more exploration).
    """
    w = family_weights(ctx)
    for name, f in (family_scale or {}).items():
        w[name] = w.get(name, 0.0) * f
    names = [n for n in w if w[n] > 0]
    p = np.array([w[n] for n in names]) ** (1.0 / temperature)
    fam = np.array([F[n] for n in names])[rng.choice(len(names), size=m, p=p / p.sum())]
    v0 = float(ctx.start[3])
    vmax = ctx.speed_scale_mps or limits.max_speed_mps
    hw = ctx.routes[0].lane_half_width_m
    # Room to shift inside the lane; in open water a few boat lengths / a lane width.
    room = hw - footprint_width_m / 2 if math.isfinite(hw) else (8.0 if ctx.marine else 3.5)
    room = max(room, 0.3) * offset_scale

    off0 = start_offset(ctx)
    route = np.zeros(m, dtype=int)
    branches = np.array([i for i, r in enumerate(ctx.routes) if r.side != 0], dtype=int)
    course = [i for i, r in enumerate(ctx.routes) if i > 0 and r.side == 0]
    if course:
        # In a channel: hold the course line (mostly, when stand-on) or follow the channel.
        p_course = 0.75 if ("colreg.r17" in ctx.rule_ids and not ctx.give_way) else 0.3
        # An uncertain heading makes the course line a guess; the channel's direction is not.
        p_course /= 1.0 + (ctx.heading_sigma_rad / 0.15) ** 2
        same_path = ~np.isin(fam, [F["branch"], F["alter_starboard"], F["alter_port"]])
        route[same_path & (rng.random(m) < p_course)] = course[0]
    if len(branches):
        # Starboard / right turns are the common branch (drive on the right; starboard in COLREG).
        port_f = (family_scale or {}).get("alter_port", 1.0)
        bw = np.array([1.0 if ctx.routes[b].side < 0 else 0.6 * port_f for b in branches])
        bw *= np.array([1.0 if ctx.routes[b].sharpest_corner_deg < 30 else 0.3 for b in branches])
        isb = fam == F["branch"]
        route[isb] = rng.choice(branches, size=int(isb.sum()), p=bw / bw.sum())

    offset = rng.normal(0.0, 0.15 * room, m)
    dv = rng.normal(0.0, 0.04 * vmax, m)
    turn = np.zeros(m)
    t_on = rng.uniform(0.0, 0.4, m)
    ramp = rng.uniform(0.2, 0.7, m)

    def put(name, arr, values):
        sel = fam == F[name]
        arr[sel] = values(int(sel.sum()))

    put("slow", dv, lambda n: -min(v0, vmax) * rng.uniform(0.2, 0.7, n))
    put("stop", dv, lambda n: -v0 * rng.uniform(0.85, 1.0, n))
    put("speed_up", dv, lambda n: vmax * rng.uniform(0.1, 0.6, n))
    put("shift_starboard", offset, lambda n: -room * rng.uniform(0.3, 1.0, n))
    put("shift_port", offset, lambda n: room * rng.uniform(0.3, 1.3, n))
    # Boats in open water swing wide; in a channel less; a car veers a little.
    big = (90.0 if ctx.lane_id is None else 45.0) if ctx.marine else 35.0
    put("alter_starboard", turn, lambda n: -np.radians(rng.uniform(10, big, n)))
    put("alter_port", turn, lambda n: np.radians(rng.uniform(10, big, n)))
    if not ctx.marine:
        put("branch", dv, lambda n: -v0 * rng.uniform(0.1, 0.6, n))  # slow for the turn
    # Through a turn, keep roughly the side of the lane one is on (no swerve to the centre first).
    put("branch", offset, lambda n: off0 * rng.uniform(0.3, 1.0, n))
    alter = np.isin(fam, [F["alter_starboard"], F["alter_port"]])
    ramp[alter] = rng.uniform(0.1, 0.5, int(alter.sum()))
    lookahead = rng.uniform(0.4, lookahead_max, m)
    sloppy = rng.random(m) < p_sloppy
    slop = np.where(sloppy, rng.uniform(1.3, max(slop_max, 1.3), m), 1.0)
    # A sloppy candidate also hurries (it means to use its looser limits) and draws its path a
    # little too long for the time, the commonest slip of a generator that sketches in pixels.
    ramp = ramp / slop**2
    dv = dv + np.where(sloppy, rng.uniform(0.0, 0.25, m) * v0 * (slop - 1.0), 0.0)
    # A speed estimated from two noisy fixes is uncertain by speed_sigma (recorded targets; 0
    # elsewhere): each candidate re-estimates it, N(0, sigma) clipped at 2 sigma, drawn last so
    # that the draws above are the same as without it.
    dv0 = None
    if ctx.speed_sigma_mps > 0:
        sig = ctx.speed_sigma_mps
        dv0 = np.clip(rng.normal(0.0, sig, m), -2 * sig, 2 * sig)
    return Candidates(
        fam, route, offset, dv, turn, t_on, ramp, lookahead, slop, np.ones(m), dv0_mps=dv0
    )


def nominal(ctx: SceneContext, family: str) -> Candidates:
    """The single most typical member of ``family`` (for CoT): no noise, true limits."""
    v0 = float(ctx.start[3])
    hw = ctx.routes[0].lane_half_width_m
    room = hw if math.isfinite(hw) else (8.0 if ctx.marine else 3.5)
    offset = {"shift_starboard": -0.5 * room, "shift_port": 0.5 * room}.get(family, 0.0)
    dv = {"slow": -0.4 * v0, "stop": -v0, "speed_up": 0.2 * v0}.get(family, 0.0)
    turn = {"alter_starboard": -math.radians(30), "alter_port": math.radians(30)}.get(family, 0.0)
    route = 0
    course = [i for i, r in enumerate(ctx.routes) if i > 0 and r.side == 0]
    if course and "colreg.r17" in ctx.rule_ids and not ctx.give_way:
        route = course[0]  # stand-on: maintain course
    if family == "branch":
        turns = [i for i, r in enumerate(ctx.routes) if r.side != 0]
        turns.sort(key=lambda i: (ctx.routes[i].side >= 0, ctx.routes[i].sharpest_corner_deg))
        route = turns[0]  # starboard / right first, the smoothest first
    one = np.ones(1)
    return Candidates(
        np.array([F[family]]),
        np.array([route]),
        one * offset,
        one * dv,
        one * turn,
        one * 0.1,
        one * 0.5,
        one * 1.0,
        one * 1.0,
        one * 1.0,
    )

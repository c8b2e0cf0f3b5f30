"""Routes: the reference paths a target may follow, read from the map's lanes and channels.

The current lane continued through the lanes that start where it ends (a road network in short
pieces, e.g. CommonRoad lanelets), each fork a route of its own, and branches into lanes that
cross or join it within reach. Pure geometry (shapely); the tolerances are the prior's
(``scene:`` in ``prior-v1.yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString, Point

from ....kinematics import wrap_angle
from ....scenario.cache import SceneCache
from .prior import PRIOR

_S = PRIOR.scene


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


def _lane_heads(sc) -> list[tuple[object, np.ndarray]]:
    """Every lane in each allowed travel order, cached per scenario (read once per map)."""
    return _LANE_ORDERS.get(
        sc,
        "offline_lane_orders",
        lambda: [
            (lane, pts) for lane in sc.lanes for pts in _allowed_orders(lane) if len(pts) >= 2
        ],
    )


# The offline proposer's own cache (the scenario is shared, frozen data; see scenario.cache).
_LANE_ORDERS = SceneCache()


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
    ``scene.join_m`` of the other's last and its first direction is within ``scene.join_deg``."""
    heads = _lane_heads(sc)
    done: list[tuple[np.ndarray, tuple]] = []

    def grow(pts: np.ndarray, via: tuple, used: frozenset) -> None:
        if len(done) >= _S.chain_search_factor * _S.max_chains:
            return
        if _length(pts) >= reach_m or len(pts) < 2:
            done.append((pts, via))
            return
        end, h_end = pts[-1], _direction(pts[-2], pts[-1])
        nxt = []
        for lane, lp in heads:
            if lane.id in used or np.hypot(*(lp[0] - end)) > _S.join_m:
                continue
            if abs(float(wrap_angle(_direction(lp[0], lp[1]) - h_end))) > math.radians(_S.join_deg):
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
    return done[: _S.max_chains]


def _fork_route(pts: np.ndarray, via: tuple, ext_m: float) -> Route:
    """A continuation other than the straightest one, named by where it turns."""
    d = np.diff(pts, axis=0)
    d = d[np.linalg.norm(d, axis=1) > 1e-6]
    turn = float(wrap_angle(math.atan2(d[-1, 1], d[-1, 0]) - math.atan2(d[0, 1], d[0, 0])))
    side = 1 if turn > 0 else -1  # a fork is never "straight on": that is the main route
    lane = via[-1] if via else None
    word = "left" if side > 0 else "right"
    if abs(turn) < math.radians(_S.parallel_deg):
        word = f"keep {word}"  # a fork of near-parallel lanes, not a turn
    lid = getattr(lane, "id", "?")
    hw = float(getattr(lane, "width_m", _S.default_lane_width_m)) / 2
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
    if other.length - s_other < _S.min_branch_tail_m:
        return None  # the other lane ends here: nothing to follow
    tail = _tail_from(other, s_other)
    # Turn direction at the junction: tangent of main vs tangent of the branch.
    t_main = np.asarray(main.interpolate(s_main + _S.junction_probe_m).coords[0]) - np.asarray(
        main.interpolate(max(s_main - _S.junction_probe_m, 0)).coords[0]
    )
    # The branch's direction over its next stretch (a diverging slip lane starts almost parallel).
    far = LineString(tail) if len(tail) > 1 else None
    t_oth = (
        np.asarray(far.interpolate(min(_S.branch_probe_reach * reach_m, far.length)).coords[0])
        - tail[0]
        if far is not None
        else t_main
    )
    turn = float(wrap_angle(math.atan2(t_oth[1], t_oth[0]) - math.atan2(t_main[1], t_main[0])))
    if abs(turn) < math.radians(_S.parallel_deg) or abs(turn) > math.radians(_S.u_turn_deg):
        return None  # parallel (a lane change, handled by offsets) or a U-turn
    pts = np.vstack([_head_to(main, s_main), tail[1:]]) if s_main > 1e-6 else tail
    side = 1 if turn > 0 else -1
    word = "port" if side > 0 else "starboard"
    if lane.kind == "lane":
        word = "left" if side > 0 else "right"
    return Route(
        f"turn {word} into {lane.kind} {lane.id}", _extend(pts, ext_m), side, lane.width_m / 2
    )

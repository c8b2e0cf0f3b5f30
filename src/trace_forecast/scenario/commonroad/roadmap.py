"""The map of a CommonRoad file: navigable road, lanes and static obstacles.

* **Navigable road**: the union of the lanelet outlines, cleaned of the slivers between lanelets
  that should touch (a morphological closing by ``sliver_m``), with its open ends extended (a
  lanelet end with no successor / start with no predecessor is where the mapped road stops, not
  where the real one does: recorded vehicles drive on past it), then grown by the map accuracy
  tolerance ``tolerance_m``. docs/real-traffic.md ("The map") gives the defaults and the evidence.
* **Lanes**: one per lanelet, centre line = mean of the bounds, width = median bound distance,
  direction ``forward`` (lanelet points run in the driving direction; an opposite-direction
  neighbour is its own lanelet with its points the other way round) -- except the lanelets of a
  junction (:func:`junction_lanelets`: their centre line crosses another's), which are ``both``.
* **Obstacles**: static obstacles' shapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

from .reader import CRFile, CRLanelet, CRObstacle


@dataclass(frozen=True)
class MapTolerance:
    """Map accuracy settings [m] (defaults per source: :data:`SOURCE_TOLERANCES`).

    Attributes:
        sliver_m: gaps between lanelets narrower than ``2 * sliver_m`` are closed.
        tolerance_m: the navigable road is grown by this much (lanelet bounds vs where recorded
            vehicles actually drive).
        open_end_m: open lanelet ends are extended by this length along the lanelet.
    """

    sliver_m: float = 0.05
    tolerance_m: float = 0.5
    open_end_m: float = 15.0


# Defaults per data source (matched against the file's ``source`` attribute, lower case). NGSIM
# lanelets come from OpenStreetMap traces drawn over aerial images; see docs/real-traffic.md.
SOURCE_TOLERANCES: dict[str, MapTolerance] = {
    "ngsim": MapTolerance(sliver_m=0.05, tolerance_m=0.5, open_end_m=15.0),
}
DEFAULT_TOLERANCE = MapTolerance()


def tolerance_for(source: str) -> MapTolerance:
    """The map tolerance for a file's ``source`` attribute (NGSIM, ...)."""
    s = source.lower()
    return next((t for k, t in SOURCE_TOLERANCES.items() if k in s), DEFAULT_TOLERANCE)


def lanelet_polygon(ll: CRLanelet) -> Polygon:
    """The lanelet outline as a valid polygon [m] (a self-touching outline is repaired)."""
    p = Polygon(ll.polygon_ring)
    if not p.is_valid:
        p = shapely.make_valid(p)
        parts = [g for g in getattr(p, "geoms", [p]) if isinstance(g, Polygon)]
        p = unary_union(parts) if parts else Polygon()
    return p


def _open_end_patches(lanelets: tuple[CRLanelet, ...], length_m: float) -> list[Polygon]:
    """Rectangles continuing each open lanelet end (no successor) / start (no predecessor)."""
    ids = {ll.id for ll in lanelets}
    out = []
    for ll in lanelets:
        for at_end, linked in (
            (True, [s for s in ll.successors if s in ids]),
            (False, [p for p in ll.predecessors if p in ids]),
        ):
            if linked:
                continue
            left, right = (ll.left[-1], ll.right[-1]) if at_end else (ll.left[0], ll.right[0])
            c = ll.center
            d = c[-1] - c[-2] if at_end else c[0] - c[1]
            n = float(np.hypot(*d))
            if n < 1e-9:
                continue
            u = d / n * length_m
            out.append(Polygon([left, right, right + u, left + u]).buffer(0))
    return out


def navigable_road(cr: CRFile, tol: MapTolerance) -> list[Polygon]:
    """The navigable road: cleaned, extended, grown union of the lanelets (its polygons) [m]."""
    polys = [lanelet_polygon(ll) for ll in cr.lanelets]
    road = unary_union([p for p in polys if not p.is_empty])
    # Closing: grow then shrink by sliver_m fills gaps narrower than 2 sliver_m between lanelets
    # and leaves the outer border where it was (mitred joins keep corners).
    road = road.buffer(tol.sliver_m, join_style="mitre").buffer(-tol.sliver_m, join_style="mitre")
    if tol.open_end_m > 0:
        road = unary_union([road, *_open_end_patches(cr.lanelets, tol.open_end_m)])
    if tol.tolerance_m > 0:
        road = road.buffer(tol.tolerance_m, join_style="mitre")
    road = shapely.make_valid(road)
    parts = [g for g in getattr(road, "geoms", [road]) if isinstance(g, Polygon)]
    # Holes smaller than a car's footprint between lanelets are mapping artefacts.
    min_hole = 4.0  # [m²]
    out = []
    for p in parts:
        holes = [h for h in p.interiors if Polygon(h).area >= min_hole]
        q = Polygon(p.exterior, holes)
        if q.area > 1e-6:
            out.append(q)
    return out


# Two lanelets whose centre lines cross at this angle or more (as lines, 0-90 deg) belong to a
# junction. Lanelets that merge or diverge (turn pockets, lane splits) meet at up to 28 deg on the
# three NGSIM files, lanelets inside the intersection boxes cross at 30-90 deg, and every threshold
# from 28 to 72 deg gives the same junction lanelets on all three; 45 deg is the middle of 0-90.
JUNCTION_CROSSING_DEG = 45.0
_JOINT_M = 1.0  # a contact within this of one lanelet's end and the other's start is a joint [m]


def _direction_at(center: np.ndarray, q: np.ndarray) -> float:
    """The centre line's direction [rad] at its segment nearest the point ``q``."""
    a, b = center[:-1], center[1:]
    e = b - a
    n = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", q - a, e) / n, 0.0, 1.0)
    d = np.hypot(*(a + t[:, None] * e - q).T)
    d[n <= 1e-18] = np.inf
    k = int(np.argmin(d))
    return math.atan2(float(e[k, 1]), float(e[k, 0]))


def junction_lanelets(
    cr: CRFile, min_crossing_deg: float = JUNCTION_CROSSING_DEG
) -> frozenset[int]:
    """The lanelets of junctions: those whose centre line crosses another lanelet's centre line
    at ``min_crossing_deg`` or more (the angle between the two lines, 0-90 deg).

    Inside an intersection box the turning and crossing lanelets of every approach overlap, so a
    point there lies in lanelets of several driving directions and a driver who takes a turn on
    a tighter arc than the mapped one is "against" the crossing lanelets around it. There the
    direction of travel is set by the route through the box, not by the position: these
    lanelets are imported as junction lanes (``LaneSpec.junction``: still road, still directed for
    a route, but exempt from ``road.wrong_way``). A contact where one lanelet ends and
    the other starts (a successor joint) is not a crossing. Pure geometry, so 2018 files (no
    ``<intersection>`` element) are handled as 2020a ones; on Peachtree (2020a) the result equals
    the successors of the ``<intersection>``'s straight and left successor lanelets
    (``tests/test_junction_lanes.py``).
    """
    lines = {}
    for ll in cr.lanelets:
        c = ll.center
        keep = np.r_[True, np.hypot(*np.diff(c, axis=0).T) > 1e-6]
        if keep.sum() >= 2:
            lines[ll.id] = (c[keep], shapely.LineString(c[keep]))
    ids = list(lines)
    tree = shapely.STRtree([lines[i][1] for i in ids])
    lo = math.radians(min_crossing_deg)
    out: set[int] = set()
    for a_i, b_i in zip(
        *tree.query([lines[i][1] for i in ids], predicate="intersects"), strict=True
    ):
        if a_i >= b_i:
            continue
        (ca, la), (cb, lb) = lines[ids[a_i]], lines[ids[b_i]]
        x = la.intersection(lb)
        pts = shapely.get_coordinates(x)  # contact points (vertices of any shared piece)
        for q in pts:
            joint = (np.hypot(*(q - ca[-1])) < _JOINT_M and np.hypot(*(q - cb[0])) < _JOINT_M) or (
                np.hypot(*(q - cb[-1])) < _JOINT_M and np.hypot(*(q - ca[0])) < _JOINT_M
            )
            if joint:
                continue
            d = abs(
                (_direction_at(ca, q) - _direction_at(cb, q) + math.pi) % (2 * math.pi) - math.pi
            )
            if min(d, math.pi - d) >= lo - 1e-12:
                out.update((ids[a_i], ids[b_i]))
                break
    return frozenset(out)


def lane_items(cr: CRFile) -> list[dict]:
    """One lane per lanelet (schema ``LaneSpec`` fields); junction lanelets are flagged ``junction``."""
    junction = junction_lanelets(cr)
    out = []
    for ll in cr.lanelets:
        c = ll.center
        keep = np.r_[True, np.hypot(*np.diff(c, axis=0).T) > 1e-6]
        c = c[keep]
        if len(c) < 2:
            continue
        w = float(np.median(np.hypot(*(ll.left - ll.right).T)))
        out.append(
            {
                "id": str(ll.id),
                "centerline": [[float(x), float(y)] for x, y in c],
                "width_m": max(w, 0.1),
                "direction": "forward",
                "junction": ll.id in junction,
                "kind": "lane",
            }
        )
    return out


def obstacle_polygon(ob: CRObstacle) -> Polygon:
    """A static obstacle's footprint at its initial state [m] (shape centre and orientation are
    relative to the state, as in CommonRoad)."""
    from ..scenario import footprint_corners

    s = ob.shape
    x, y, h = ob.states[0, :3]
    if s.kind == "polygon" and s.vertices is not None:
        return Polygon(s.vertices)
    c, sn = math.cos(h), math.sin(h)
    cx, cy = x + c * s.center[0] - sn * s.center[1], y + sn * s.center[0] + c * s.center[1]
    if s.kind == "circle":
        return shapely.Point(cx, cy).buffer(s.radius_m, 32)
    return Polygon(
        footprint_corners(np.array([cx, cy, h + s.orientation_rad]), s.length_m, s.width_m)
    )


def polygon_spec(p: Polygon, name: str = "") -> dict:
    """A shapely polygon as a ``PolygonSpec`` mapping (open rings)."""

    def ring(r) -> list[list[float]]:
        pts = np.asarray(r.coords)[:-1]
        return [[float(a), float(b)] for a, b in pts]

    return {
        "kind": "polygon",
        "exterior": ring(p.exterior),
        "holes": [ring(h) for h in p.interiors],
        "name": name,
    }

"""Plain shapely reference for the world model's geometry checks (tests and the benchmark).

Exact closed-set semantics straight from shapely: a footprint is on the map iff
``navigable.covers(footprint)``; it collides iff it ``intersects`` an obstacle; it is in a restricted
zone iff it ``intersects`` one. Slow on purpose: this is the yardstick, not the implementation.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..scenario.scenario import Scenario, footprint_corners


def footprints(sc: Scenario, traj: np.ndarray) -> np.ndarray:
    """Footprint polygons ``(B, T)`` of a batch ``(B, T, >=3)`` [x m, y m, heading rad]."""
    length, width = sc.footprint
    corners = footprint_corners(np.asarray(traj, dtype=float), length, width)  # (B, T, 4, 2)
    return shapely.polygons(corners)


def geometry_loop(sc: Scenario, traj: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
    """Per trajectory, per waypoint, per layer shapely predicates (the naive loop).

    Returns ``(ok (B,) bool, reasons)`` with reasons among map.offroad, map.collision,
    map.restricted."""
    nav, obstacles, restricted = sc.navigable, sc.obstacles, sc.restricted
    length, width = sc.footprint
    ok = np.ones(len(traj), dtype=bool)
    reasons: list[list[str]] = []
    for b, t in enumerate(np.asarray(traj, dtype=float)):
        found: set[str] = set()
        for corners in footprint_corners(t, length, width):
            fp = shapely.Polygon(corners)
            if not nav.covers(fp):
                found.add("map.offroad")
            if any(o.intersects(fp) for o in obstacles):
                found.add("map.collision")
            if any(r.intersects(fp) for r in restricted):
                found.add("map.restricted")
        ok[b] = not found
        reasons.append(sorted(found))
    return ok, reasons


class GeometrySTRtree:
    """The shapely 2 vectorised check: all footprints of a batch at once against an STRtree of
    obstacles and restricted zones, and a prepared navigable region."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.nav = sc.navigable
        shapely.prepare(self.nav)
        self.blocking = list(sc.obstacles) + list(sc.restricted)
        self.tree = shapely.STRtree(self.blocking) if self.blocking else None

    def ok(self, traj: np.ndarray) -> np.ndarray:
        """``(B,)`` True where every footprint is covered by the navigable region and touches no
        obstacle and no restricted zone."""
        fps = footprints(self.sc, traj)
        B, T = fps.shape
        flat = fps.ravel()
        good = shapely.covers(self.nav, flat)
        if self.tree is not None:
            idx, _ = self.tree.query(flat, predicate="intersects")
            good[idx] = False
        return good.reshape(B, T).all(axis=1)

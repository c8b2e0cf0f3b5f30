"""Plain shapely reference for the world model's geometry checks (tests and the benchmark).

Exact closed-set semantics straight from shapely: a footprint is on the map iff
``navigable.covers(footprint)``; it collides iff it ``intersects`` an obstacle; it is in a restricted
zone iff it ``intersects`` one. Slow on purpose: this is the yardstick, not the implementation.
"""

from __future__ import annotations

import itertools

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


def arc_poses(s0: np.ndarray, s1: np.ndarray, n: int) -> np.ndarray:
    """``n + 1`` poses ``(..., n + 1, 3)`` [x m, y m, heading rad] on the step from waypoint
    ``s0`` to ``s1`` (each ``(..., >=3)`` [x, y, heading, ...]): the circular arc through both
    positions whose heading turns by ``wrap(h1 - h0)`` (a straight line when it does not turn),
    the footprint's heading turning uniformly along it. Built from the arc's centre (the kernels
    use chord factors instead)."""
    s0, s1 = np.asarray(s0, dtype=float), np.asarray(s1, dtype=float)
    x0, y0, h0 = s0[..., 0:1], s0[..., 1:2], s0[..., 2:3]
    x1, y1, h1 = s1[..., 0:1], s1[..., 1:2], s1[..., 2:3]
    dh = (h1 - h0 + np.pi) % (2 * np.pi) - np.pi
    u = np.linspace(0.0, 1.0, n + 1)
    straight = np.abs(dh) < 1e-9
    chord = np.hypot(x1 - x0, y1 - y0)
    r = chord / (2.0 * np.sin(np.where(straight, 1.0, np.abs(dh)) / 2.0))
    t0 = np.arctan2(y1 - y0, x1 - x0) - dh / 2.0  # the arc's tangent at s0
    sg = np.sign(dh)
    cx, cy = x0 - sg * r * np.sin(t0), y0 + sg * r * np.cos(t0)
    t = t0 + u * dh
    x = np.where(straight, x0 + u * (x1 - x0), cx + sg * r * np.sin(t))
    y = np.where(straight, y0 + u * (y1 - y0), cy - sg * r * np.cos(t))
    return np.stack([x, y, h0 + u * dh], axis=-1)


def swept_polygon(sc: Scenario, traj: np.ndarray, tol_m: float = 1e-4):
    """The footprint swept along one trajectory ``(T, >=3)`` (shapely geometry): per step the
    union of the convex hulls of consecutive footprints on :func:`arc_poses`, dense enough that
    each hull is within ``tol_m`` of the true swept area (sagitta bound, docs/world.md)."""
    length, width = sc.footprint
    radius = 0.5 * np.hypot(length, width)
    traj = np.asarray(traj, dtype=float)
    hulls = []
    for s0, s1 in itertools.pairwise(traj):
        dh = abs((s1[2] - s0[2] + np.pi) % (2 * np.pi) - np.pi)
        arc = np.hypot(*(s1[:2] - s0[:2])) * (1.0 + dh * dh / 20.0)
        n = max(1, int(np.ceil(np.sqrt((arc + radius * dh) * dh / (8.0 * tol_m)))))
        c = footprint_corners(arc_poses(s0, s1, n), length, width)  # (n + 1, 4, 2)
        pts = np.concatenate([c[:-1], c[1:]], axis=1)  # (n, 8, 2)
        hulls.extend(shapely.convex_hull(shapely.multipoints(pts)))
    return shapely.union_all(hulls)

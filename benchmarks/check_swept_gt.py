"""Acceptance check (issue 10): no Γ* member's swept footprint clips an obstacle or leaves the
road by more than 1 cm, judged with shapely (not the world model's kernels).

    python benchmarks/check_swept_gt.py [--tasks T4,T5] [--seeds 10] [--depth-m 0.01] [--no-cache]

For every update of every seed: Γ* from ``ground_truth(...)``; every distinct step of its members
(the lattice's members share prefixes) is swept with ``world.reference.arc_poses``: convex hulls
of consecutive footprints, sub-steps from the sagitta bound at 1 mm, so the reference is within
1 mm of the true swept area. A step clips if its swept area meets an obstacle or a restricted zone
shrunk by ``--depth-m`` or is not covered by the navigable region grown by ``--depth-m``. Prints
the members that clip, per update and in total (acceptance: 0), and the deepest clip found.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time

import numpy as np
import shapely

from trace_forecast.evaluate.groundtruth import ground_truth
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.scenario.scenario import footprint_corners
from trace_forecast.sim.episode import make_episode
from trace_forecast.world.model import WorldConfig, WorldModel
from trace_forecast.world.reference import arc_poses

REF_TOL_M = 1e-3


def step_hulls(sc, s0: np.ndarray, s1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The swept area of each step ``s0 (N, 4) -> s1 (N, 4)`` as convex pieces: shapely hulls
    ``(M,)`` and the step ``(M,)`` each belongs to (their union is the step's swept area)."""
    length, width = sc.footprint
    radius = 0.5 * np.hypot(length, width)
    dh = np.abs((s1[:, 2] - s0[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    arc = np.hypot(*(s1[:, :2] - s0[:, :2]).T) * (1.0 + dh * dh / 20.0)
    n = np.maximum(1, np.ceil(np.sqrt((arc + radius * dh) * dh / (8 * REF_TOL_M)))).astype(int)
    hulls, owner = [], []
    for k in np.unique(n):  # vectorised per sub-step count
        idx = np.flatnonzero(n == k)
        c = footprint_corners(arc_poses(s0[idx], s1[idx], k), length, width)  # (m, k + 1, 4, 2)
        pts = np.concatenate([c[:, :-1], c[:, 1:]], axis=2).reshape(-1, 8, 2)
        hulls.append(shapely.convex_hull(shapely.multipoints(pts)))
        owner.append(np.repeat(idx, k))
    return np.concatenate(hulls), np.concatenate(owner)


def clipping_members(sc, members: np.ndarray, depth_m: float) -> tuple[np.ndarray, float]:
    """``(clips (B,) bool, deepest clip found [m])`` for members ``(B, T, 4)``."""
    blocking = shapely.union_all(list(sc.obstacles) + list(sc.restricted))
    deep = blocking.buffer(-depth_m) if not blocking.is_empty else blocking
    nav_out = sc.navigable.buffer(depth_m)
    outside = shapely.box(*np.add(sc.bounds, [-50.0, -50.0, 50.0, 50.0])).difference(sc.navigable)
    for g in (deep, nav_out):
        shapely.prepare(g)
    clips = np.zeros(len(members), dtype=bool)
    worst = 0.0
    for k in range(members.shape[1] - 1):
        pair = np.ascontiguousarray(members[:, k : k + 2].reshape(len(members), 8))
        uniq, inv = np.unique(pair, axis=0, return_inverse=True)
        hulls, owner = step_hulls(sc, uniq[:, :4], uniq[:, 4:])
        bad_piece = ~shapely.covers(nav_out, hulls)
        if not deep.is_empty:
            bad_piece |= shapely.intersects(deep, hulls)
        bad = np.zeros(len(uniq), dtype=bool)
        bad[owner[bad_piece]] = True
        for h in hulls[bad_piece]:  # depth of the clip (at the pieces' vertices), for the report
            cut = h.difference(sc.navigable)
            if not cut.is_empty:
                d = shapely.distance(outside.boundary, shapely.points(_coords(cut))).max()
                worst = max(worst, float(d))
            if not blocking.is_empty and h.intersects(blocking):
                inter = _coords(h.intersection(blocking))
                worst = max(
                    worst, float(shapely.distance(blocking.boundary, shapely.points(inter)).max())
                )
        clips |= bad[inv.ravel()]
    return clips, worst


def _coords(g) -> np.ndarray:
    return shapely.get_coordinates(g)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", default="T4,T5")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--depth-m", type=float, default=0.01)
    p.add_argument("--no-cache", action="store_true", help="enumerate Γ* afresh (no cache)")
    p.add_argument(
        "--waypoints-only",
        action="store_true",
        help="Γ* from a world model that checks the footprint at the waypoints only (the old F)",
    )
    a = p.parse_args()
    total = clipped = 0
    worst = 0.0
    for task in a.tasks.split(","):
        sc = make_scenario(task)
        world = WorldModel(sc, WorldConfig(sweep_tol_m=0.0)) if a.waypoints_only else None
        print(f"\n{task}: update  |Γ*|  members clipping > {100 * a.depth_m:g} cm  deepest [cm]")
        for seed in range(a.seeds):
            ep = make_episode(sc, seed)
            for u in range(ep.n_updates):
                t = time.perf_counter()
                gt = ground_truth(sc, ep.estimate(u), use_cache=not a.no_cache, world=world)
                clips, w = clipping_members(sc, gt.trajectories, a.depth_m)
                total += len(clips)
                clipped += int(clips.sum())
                worst = max(worst, w)
                print(
                    f"  s{seed} M{u + 1} {len(clips):>8} {int(clips.sum()):>8} {100 * w:10.2f}"
                    f"   ({time.perf_counter() - t:.1f} s)"
                )
    verdict = "PASS" if clipped == 0 else "FAIL"
    print(
        f"\nmembers whose swept footprint clips by more than {100 * a.depth_m:g} cm: "
        f"{clipped}/{total} (deepest {100 * worst:.2f} cm; acceptance 0: {verdict})"
    )


if __name__ == "__main__":
    main()

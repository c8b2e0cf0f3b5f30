"""Is the target's true future within ε of Γ*? Every update of every task × seed (issue 10).

    python benchmarks/check_truth_in_gt.py [--tasks T1 T2 T3 T4 T5] [--seeds 10] [--cache DIR]

One row per update that misses (task, seed, update, |Γ*|, the truth's distance to its nearest
member at the worst waypoint [m], and whether the world model accepts the truth itself: Γ* holds
only what F accepts); per task: updates with the truth in Γ*, that distance's median
and max over the updates ("near", how tightly the lattice holds the truth), |Γ*| median [min, max],
cold enumeration seconds median / max (one thread; the world model built first). Uses a fresh
cache folder unless ``--cache`` is given (then a rerun only loads). Exit status 1 when some
update misses, so the script can gate a change.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import sys
import tempfile
import time

import numpy as np

from trace_forecast.evaluate.groundtruth import default_world, ground_truth
from trace_forecast.evaluate.metrics import hit
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode


def nearest_member_m(truth: np.ndarray, members: np.ndarray) -> float:
    """min over members of the max-waypoint distance to ``truth`` [m] (inf for an empty Γ*)."""
    if len(members) == 0:
        return float("inf")
    n = min(len(truth), members.shape[1])
    best = np.inf
    for i in range(0, len(members), 8192):  # bounded temporaries
        d = np.hypot(*(members[i : i + 8192, :n, :2] - truth[None, :n, :2]).transpose(2, 0, 1))
        best = min(best, float(d.max(axis=1).min()))
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--tasks", nargs="*", default=["T1", "T2", "T3", "T4", "T5"])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--cache", default=None, help="cache folder (default: a fresh temporary one)")
    a = p.parse_args(argv)
    cache = a.cache or tempfile.mkdtemp(prefix="check-truth-")
    total_miss = 0
    summary = []
    for task in a.tasks:
        sc = make_scenario(task)
        eps = sc.spec.evaluation.epsilon_m
        world = default_world(sc)
        sizes, secs, near, ok, n = [], [], [], 0, 0
        for seed in range(a.seeds):
            ep = make_episode(sc, seed)
            for u in range(ep.n_updates):
                t = time.perf_counter()
                gt = ground_truth(sc, ep.estimate(u), cache_dir=cache)
                secs.append(gt.build_seconds if not gt.cached else time.perf_counter() - t)
                g = gt.trajectories
                truth = ep.true_future(u)
                inside = bool(len(g)) and bool(hit(truth, g, eps))
                near.append(nearest_member_m(truth, g))
                sizes.append(len(g))
                n += 1
                ok += inside
                if not inside:
                    # Γ* holds only what F accepts: say whether F accepts the truth itself.
                    v = world.check(truth[None], gt.t0_s)
                    own = "feasible" if v.feasible[0] else f"rejected {v.reasons[0]}"
                    print(
                        f"MISS {sc.id} seed {seed} M{u + 1}: |Γ*| = {len(g)}, nearest member "
                        f"{near[-1]:.2f} m (ε = {eps:g} m), roots moved "
                        f"{np.hypot(*gt.position_offset_m):.2f} m; the truth under F: {own}",
                        flush=True,
                    )
        total_miss += n - ok
        summary.append((sc.id, ok, n, sizes, secs, near, eps))
        print(
            f"{sc.id}: truth in Γ* {ok}/{n}; nearest member median {np.median(near):.2f} m max "
            f"{max(near):.2f} m (ε = {eps:g} m); |Γ*| median {np.median(sizes):.0f} "
            f"[{min(sizes)}, {max(sizes)}]; seconds median {np.median(secs):.2f} max "
            f"{max(secs):.2f}",
            flush=True,
        )
    print()
    print(
        f"{'task':<30}{'truth in Γ*':>13}{'ε m':>6}{'near med':>10}{'near max':>10}"
        f"{'|Γ*| med':>10}{'min':>8}{'max':>8}{'s med':>8}{'s max':>8}"
    )
    for sid, ok, n, sizes, secs, near, eps in summary:
        print(
            f"{sid:<30}{f'{ok}/{n}':>13}{eps:>6g}{np.median(near):>10.2f}{max(near):>10.2f}"
            f"{np.median(sizes):>10.0f}{min(sizes):>8}{max(sizes):>8}{np.median(secs):>8.2f}"
            f"{max(secs):>8.2f}"
        )
    return 1 if total_miss else 0


if __name__ == "__main__":
    sys.exit(main())

"""Γ* enumeration time per task and update, cold and cached (one thread).

    python benchmarks/bench_groundtruth.py [--seed 0]

"cold" enumerates (the world model and numba kernels are warmed up first on another update, so
this is the per-update cost in a running benchmark); "cached" loads the .npz from a fresh cache
directory ("cached" includes regenerating the members from the compact entry and checking
its fingerprint). Prints one row per task and update (MB = the entry's size on disk; "mem MB" the
float64 members in memory) and the per-task median/max and total cache size.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import tempfile
from pathlib import Path

import numpy as np

from trace_forecast.evaluate.groundtruth import default_world, ground_truth
from trace_forecast.scenario.registry import builtin_ids, make_scenario
from trace_forecast.sim.episode import make_episode


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    cache = tempfile.mkdtemp(prefix="bench-gt-")
    print(
        f"{'task':<32}{'update':>7}{'|Γ*|':>9}{'cold s':>9}{'cached s':>10}{'MB':>8}{'mem MB':>8}"
    )
    summary = []
    for sid in builtin_ids():
        sc = make_scenario(sid)
        ep = make_episode(sc, a.seed)
        default_world(sc)
        ground_truth(sc, make_episode(sc, a.seed + 1000).estimate(0), use_cache=False)  # warm-up
        cold, hot, disk = [], [], []
        for u in range(ep.n_updates):
            est = ep.estimate(u)
            g = ground_truth(sc, est, cache_dir=cache)
            h = ground_truth(sc, est, cache_dir=cache)
            assert h.cached and h.trajectories.tobytes() == g.trajectories.tobytes()
            cold.append(g.seconds)
            hot.append(h.seconds)
            (f,) = Path(cache, "groundtruth").glob(f"*{g.config_hash}*.npz")
            mb = f.stat().st_size / 2**20
            disk.append(mb)
            mem = g.trajectories.nbytes / 2**20
            print(
                f"{sid:<32}{u:>7}{len(g):>9}{g.seconds:>9.3f}{h.seconds:>10.4f}{mb:>8.2f}{mem:>8.1f}"
            )
        summary.append((sid, np.median(cold), max(cold), np.median(hot), sum(disk)))
    print()
    print(f"{'task':<32}{'cold median':>12}{'cold max':>10}{'cached median':>15}{'disk MB':>9}")
    for sid, cm, cx, hm, mb in summary:
        print(f"{sid:<32}{cm:>12.3f}{cx:>10.3f}{hm:>15.4f}{mb:>9.2f}")


if __name__ == "__main__":
    main()

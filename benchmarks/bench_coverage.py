"""Coverage timing: |Γ*| = 1e5, |Γ†| = 1e3 on T1 (one thread), against brute-force baselines.

    python benchmarks/bench_coverage.py

Γ* is T1's ground truth with a finer dedup (so it has >= 1e5 members), cut to 1e5; Γ† is 1e3
members of it jittered by 1, 4 or 8 m per waypoint (coverage from ~1 down to a fraction).
Prints the grid-hashed exact coverage next to an all-pairs numba loop with the same early exit and
an all-pairs numpy broadcast (timed on a slice, scaled up), and the ratios.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time

import numpy as np
from numba import njit

from trace_forecast import make_scenario
from trace_forecast.evaluate.metrics import coverage
from trace_forecast.scenario.scenario import Scenario


@njit(cache=True)
def _all_pairs(g, h, eps2):
    out = np.zeros(g.shape[0], np.bool_)
    for i in range(g.shape[0]):
        for j in range(h.shape[0]):
            ok = True
            for t in range(g.shape[1] - 1, -1, -1):
                dx = g[i, t, 0] - h[j, t, 0]
                dy = g[i, t, 1] - h[j, t, 1]
                if dx * dx + dy * dy > eps2:
                    ok = False
                    break
            if ok:
                out[i] = True
                break
    return out


def _numpy_pairs(g, h, eps):
    d = np.sqrt(((g[:, None, :, :2] - h[None, :, :, :2]) ** 2).sum(-1)).max(-1)
    return (d <= eps).any(1)


def _best(f, repeat=3):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t)
    return min(ts), r


def main() -> None:
    from trace_forecast.evaluate.groundtruth import ground_truth
    from trace_forecast.sim.episode import make_episode

    sc0 = make_scenario("T1")
    ev = sc0.spec.evaluation
    lat = ev.lattice.model_copy(update={"dedup_cell_m": 1.0, "dedup_heading_deg": 10.0})
    sc = Scenario(
        sc0.spec.model_copy(update={"evaluation": ev.model_copy(update={"lattice": lat})}),
        source=sc0.source,
    )
    gt = ground_truth(sc, make_episode(sc, 0).estimate(0)).trajectories
    rng = np.random.default_rng(0)
    g = np.ascontiguousarray(gt[rng.choice(len(gt), min(100_000, len(gt)), replace=False)][..., :2])
    eps = ev.epsilon_m
    coverage(g[:10], g[:10], eps)  # compile
    _all_pairs(g[:10], g[:10], eps * eps)
    print(
        f"|Γ*| = {len(g)} (T1, finer dedup), |Γ†| = 1000, T = {g.shape[1]}, ε = {eps} m, one thread"
    )
    print(
        f"{'Γ† (1000 members of Γ*, jittered)':<36}{'coverage':>9}{'grid s':>9}{'pairs s':>9}"
        f"{'ratio':>7}{'numpy s':>9}{'ratio':>7}"
    )
    for jitter_m in (1.0, 4.0, 8.0):
        h = g[rng.choice(len(g), 1000, replace=False)] + rng.normal(
            0, jitter_m, (1000, g.shape[1], 2)
        )
        h = np.ascontiguousarray(h)
        t_fast, c_fast = _best(lambda h=h: coverage(g, h, eps))
        t_pairs, m_pairs = _best(lambda h=h: _all_pairs(g, h, eps * eps), repeat=1)
        n = 200
        t_np, m_np = _best(lambda h=h, n=n: _numpy_pairs(g[:n], h, eps), repeat=1)
        t_np *= len(g) / n
        assert abs(c_fast - m_pairs.mean()) < 1e-12 and np.array_equal(m_np, m_pairs[:n])
        print(
            f"{f'jitter {jitter_m:g} m per waypoint':<36}{c_fast:>9.3f}{t_fast:>9.4f}{t_pairs:>9.3f}"
            f"{t_pairs / t_fast:>7.1f}{t_np:>9.1f}{t_np / t_fast:>7.0f}"
        )
    print("grid: grid hash on the last waypoint + exact early-exit check (metrics.coverage);")
    print("pairs: all pairs with the same early exit (numba); numpy: all-pairs broadcast, timed on")
    print("200 members and scaled to |Γ*|; ratio = baseline seconds / grid seconds.")


if __name__ == "__main__":
    main()

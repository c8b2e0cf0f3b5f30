"""Coverage timing: |Γ*| = 1e5, |Γ†| = 1e3 on T1 (one thread), against brute-force baselines.

    python benchmarks/bench_coverage.py

Γ* is T1's ground truth with a finer dedup (so it has >= 1e5 members), cut to 1e5; Γ† is 1e3
members of it jittered by 1 m per waypoint (a realistic mix of covering and not covering).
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
    h = g[rng.choice(len(g), 1000, replace=False)] + rng.normal(0, 1.0, (1000, g.shape[1], 2))
    h = np.ascontiguousarray(h)
    eps = ev.epsilon_m
    coverage(g[:10], h[:10], eps)  # compile
    _all_pairs(g[:10], h[:10], eps * eps)
    t_fast, c_fast = _best(lambda: coverage(g, h, eps))
    t_pairs, m_pairs = _best(lambda: _all_pairs(g, h, eps * eps), repeat=1)
    n = 500
    t_np, m_np = _best(lambda: _numpy_pairs(g[:n], h, eps), repeat=1)
    t_np *= len(g) / n
    assert abs(c_fast - m_pairs.mean()) < 1e-12 and np.array_equal(m_np, m_pairs[:n])
    print(
        f"|Γ*| = {len(g)}, |Γ†| = {len(h)}, T = {g.shape[1]}, ε = {eps} m, coverage = {c_fast:.4f}"
    )
    print(f"{'method':<44}{'seconds':>10}{'× slower':>10}")
    print(f"{'grid hash + exact early exit (numba)':<44}{t_fast:>10.4f}{1.0:>10.1f}")
    print(f"{'all pairs, early exit (numba)':<44}{t_pairs:>10.4f}{t_pairs / t_fast:>10.1f}")
    print(
        f"{'all pairs, numpy broadcast (scaled from 500)':<44}{t_np:>10.2f}{t_np / t_fast:>10.0f}"
    )


if __name__ == "__main__":
    main()

"""Coverage timing at |Γ*| = 1e5, |Γ†| = 1e3 (one thread), against brute force, in one run.

    python benchmarks/bench_coverage.py            # T1 (the issue's case)
    python benchmarks/bench_coverage.py --tasks T1 T2 T3 T4 T5

Γ* is the task's ground truth at update 0 with a finer dedup (T1: 1 m / 10°; others: the task's
grid / 4 in position, / 2 in heading and speed), pooled over seeds 0, 1, ... until it has >= 1e5
members (T2 and T5 are too confined for 1e5 from one estimate), cut to 1e5. Γ† is 1e3 members of
it jittered per waypoint by (1, 4, 8) m × ε / 12.5 m (coverage from ~1 down to 0). Columns:

* ``new``: :func:`trace_forecast.evaluate.metrics.coverage` (bucketed queries, box filter,
  exact early-exit check);
* ``before``: the previous kernel (grid hash on the last waypoint + exact early-exit check),
  kept here as a reference;
* ``brute``: all pairs with the same early exit (numba), the brute-force definition;
* ``numpy``: all-pairs broadcast, timed on 200 members of Γ* and scaled to |Γ*|.

Every column's covered mask is asserted equal to brute force; ratios are baseline s / new s.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time

import numpy as np
from numba import njit

from trace_forecast import make_scenario
from trace_forecast.evaluate import _kernels as K
from trace_forecast.evaluate.metrics import coverage
from trace_forecast.scenario.scenario import Scenario

SIZE_GT, SIZE_HYP = 100_000, 1000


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


@njit(cache=True)
def _before(query_xy, ref_t, order, skeys, cell, ix0, iy0, ny, eps2, order_t):
    """The previous coverage kernel: 3 × 3 last-waypoint cells per query, exact early exit."""
    Q, T = query_xy.shape[0], query_xy.shape[1]
    out = np.zeros(Q, np.bool_)
    nx_max = (skeys[-1] // ny) + 1
    last = T - 1
    for q in range(Q):
        qx = query_xy[q, last, 0]
        qy = query_xy[q, last, 1]
        cx = np.int64(np.floor(qx / cell)) - ix0
        cy = np.int64(np.floor(qy / cell)) - iy0
        if cy < 0 or cy >= ny or cx < -1 or cx > nx_max:
            continue
        for m in range(3):
            col = cx + (0, -1, 1)[m]
            if col < 0 or col > nx_max:
                continue
            i = np.searchsorted(skeys, col * ny + max(cy - 1, 0), side="left")
            j = np.searchsorted(skeys, col * ny + min(cy + 1, ny - 1), side="right")
            for s in range(i, j):
                ok = True
                for k in range(T):
                    t = order_t[k]
                    dx = query_xy[q, t, 0] - ref_t[t, 0, s]
                    dy = query_xy[q, t, 1] - ref_t[t, 1, s]
                    if dx * dx + dy * dy > eps2:
                        ok = False
                        break
                if ok:
                    out[q] = True
                    break
            if out[q]:
                break
    return out


def _before_coverage(g, h, eps):
    order, skeys, cell, ix0, iy0, ny = K.grid_index(h[:, -1], eps)
    ref_t = K.sorted_refs(h, order)
    return _before(g, ref_t, order, skeys, cell, ix0, iy0, ny, eps * eps, K.check_order(g.shape[1]))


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


def big_ground_truth(sid: str) -> tuple[np.ndarray, float, int]:
    """``(Γ* positions (1e5, T, 2), ε_m, seeds pooled)`` for task ``sid`` (module docstring)."""
    from trace_forecast.evaluate.groundtruth import ground_truth
    from trace_forecast.sim.episode import make_episode

    sc0 = make_scenario(sid)
    ev = sc0.spec.evaluation
    lat = ev.lattice
    fine = (
        {"dedup_cell_m": 1.0, "dedup_heading_deg": 10.0}
        if sid == "T1"
        else {
            "dedup_cell_m": lat.dedup_cell_m / 4,
            "dedup_heading_deg": lat.dedup_heading_deg / 2,
            "dedup_speed_mps": lat.dedup_speed_mps / 2,
        }
    )
    lat = lat.model_copy(update=fine)
    sc = Scenario(
        sc0.spec.model_copy(update={"evaluation": ev.model_copy(update={"lattice": lat})}),
        source=sc0.source,
    )
    parts, n, seed = [], 0, 0
    while n < SIZE_GT and seed < 200:
        gt = ground_truth(sc, make_episode(sc, seed).estimate(0)).trajectories
        parts.append(gt[..., :2])
        n += len(gt)
        seed += 1
    g = np.concatenate(parts)
    rng = np.random.default_rng(0)
    g = g[rng.choice(len(g), min(SIZE_GT, len(g)), replace=False)]
    return np.ascontiguousarray(g), ev.epsilon_m, seed


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", nargs="+", default=["T1"])
    a = p.parse_args()
    print(f"|Γ†| = {SIZE_HYP}, one thread; seconds are the best of 3 (brute: of 1)")
    print(
        f"{'task':<5}{'|Γ*|':>8}{'seeds':>6}{'ε m':>6}{'jitter m':>9}{'coverage':>9}{'new s':>8}"
        f"{'before s':>9}{'brute s':>9}{'brute/new':>10}{'before/new':>11}{'numpy s':>9}"
        f"{'numpy/new':>10}"
    )
    for sid in a.tasks:
        g, eps, seeds = big_ground_truth(sid)
        rng = np.random.default_rng(0)
        coverage(g[:10], g[:10], eps)  # compile / load the kernels
        _all_pairs(g[:10], g[:10], eps * eps)
        _before_coverage(g[:10], g[:10], eps)
        for jitter in (1.0, 4.0, 8.0):
            jitter_m = jitter * eps / 12.5
            pick = rng.choice(len(g), SIZE_HYP, replace=False)
            h = g[pick] + rng.normal(0, jitter_m, (SIZE_HYP, g.shape[1], 2))
            print(f"{sid:<5}{len(g):>8}{seeds:>6}{eps:>6g}{jitter_m:>9.2f}" + _row(g, h, eps))


def _row(g: np.ndarray, h: np.ndarray, eps: float) -> str:
    h = np.ascontiguousarray(h)
    t_new, c_new = _best(lambda: coverage(g, h, eps))
    t_old, m_old = _best(lambda: _before_coverage(g, h, eps))
    t_bf, m_bf = _best(lambda: _all_pairs(g, h, eps * eps), repeat=1)
    n = 200
    t_np, m_np = _best(lambda: _numpy_pairs(g[:n], h, eps), repeat=1)
    t_np *= len(g) / n
    assert c_new == m_bf.mean() and np.array_equal(m_old, m_bf)
    assert np.array_equal(m_np, m_bf[:n])
    return (
        f"{c_new:>9.3f}{t_new:>8.4f}{t_old:>9.4f}{t_bf:>9.3f}{t_bf / t_new:>10.1f}"
        f"{t_old / t_new:>11.1f}{t_np:>9.1f}{t_np / t_new:>10.0f}"
    )


if __name__ == "__main__":
    main()

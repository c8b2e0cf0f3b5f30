"""Evaluation metrics: coverage of Γ*, the oracle bound, invalid fraction, hit, minADE / minFDE.

Every comparison is waypoint by waypoint on one time grid: arrays ``(B, T, 4)`` [x m, y m,
heading rad, speed m/s] whose rows ``k`` are all at ``t0_s + k * dt_s``. Only positions enter the
distances. A hypothesis γ *covers* a ground-truth member γ* when
``max_t ||p_γ(t) − p_γ*(t)|| <= ε`` (docs/protocol.md; that distance is
:func:`trace_forecast.kinematics.max_waypoint_distance`, re-exported here): the exact criterion,
no approximation; the grid-indexed kernels only skip pairs that cannot be within ε.
Hypotheses need not start exactly at the estimate; they only have to be on the same grid.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence

import numpy as np

from ..core import Verdict
from ..errors import TrajectoryError
from ..kinematics import max_waypoint_distance as max_waypoint_distance  # the coverage distance
from . import _kernels as K


def _xy(batch: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(batch, dtype=float)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] < 2:
        raise TrajectoryError(
            f"{what} must be (B, T, 4) [x, y, heading, speed], got shape {a.shape}"
        )
    return np.ascontiguousarray(a[..., :2])


def _pair(gt_traj: np.ndarray, hyps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    g, h = _xy(gt_traj, "gt_traj"), _xy(hyps, "hyps")
    if h.shape[0] and g.shape[0] and g.shape[1] != h.shape[1]:
        raise TrajectoryError(
            f"hypotheses have {h.shape[1]} waypoints but Γ* has {g.shape[1]}: both must be on the "
            "same time grid from the same t0_s (resample or cut the hypotheses to the horizon)"
        )
    return g, h


def _check_eps(epsilon_m: float) -> float:
    e = float(epsilon_m)
    if not np.isfinite(e) or e <= 0:
        raise ValueError(f"epsilon_m must be a positive number of metres, got {epsilon_m!r}")
    return e


def _scan(q: np.ndarray, r: np.ndarray, eps: float, *, first_only: bool) -> np.ndarray:
    if len(q) == 0 or len(r) == 0:
        return np.full(len(q), -1, np.int64)
    order, skeys, cell, ix0, iy0, ny = K.grid_index(r[:, -1], eps)
    order_t = K.check_order(q.shape[1])
    qkeys = K.bucket_keys(q, cell, order_t[: K.KEY_WAYPOINTS].copy())
    qorder = np.argsort(qkeys)  # any order inside a bucket will do
    return K.first_cover_index(
        q,
        qorder,
        qkeys[qorder],
        K.sorted_refs(r, order),
        order,
        skeys,
        cell,
        ix0,
        iy0,
        ny,
        eps * eps,
        first_only,
        order_t,
        K.MAX_BUCKET,
        K.BOX_WAYPOINTS,
    )


def neighbours(
    queries: np.ndarray, refs: np.ndarray, epsilon_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """CSR ``(indptr (Q+1,), indices)``: for each query, the references within ε."""
    q, r = _pair(queries, refs)
    eps = _check_eps(epsilon_m)
    if len(r) == 0:
        return np.zeros(len(q) + 1, np.int64), np.zeros(0, np.int64)
    order, skeys, cell, ix0, iy0, ny = K.grid_index(r[:, -1], eps)
    return K.neighbour_lists(
        q,
        K.sorted_refs(r, order),
        order,
        skeys,
        cell,
        ix0,
        iy0,
        ny,
        eps * eps,
        K.check_order(q.shape[1]),
    )


def first_cover_index(queries: np.ndarray, refs: np.ndarray, epsilon_m: float) -> np.ndarray:
    """For each query trajectory, the smallest index of a reference within ε (−1 where none)."""
    q, r = _pair(queries, refs)
    eps = _check_eps(epsilon_m)
    return _scan(q, r, eps, first_only=False)


def covered_mask(
    gt_traj: np.ndarray,
    hyps: np.ndarray,
    epsilon_m: float,
    feasible_mask: np.ndarray | None = None,
) -> np.ndarray:
    """``(M,)`` bool: which Γ* members some feasible hypothesis covers.

    Args:
        gt_traj: Γ*, ``(M, T, 4)`` (or ``(M, T, 2)``).
        hyps: Γ†, ``(H, T, 4)`` on the same grid.
        epsilon_m: tube radius ε [m]; the boundary counts as covered.
        feasible_mask: ``(H,)`` bool; infeasible hypotheses are ignored. None: all count.
    """
    g, h = _pair(gt_traj, hyps)
    eps = _check_eps(epsilon_m)
    if feasible_mask is not None:
        fm = np.asarray(feasible_mask, dtype=bool).reshape(-1)
        if fm.shape[0] != h.shape[0]:
            raise TrajectoryError(
                f"feasible_mask has {fm.shape[0]} entries for {h.shape[0]} hypotheses"
            )
        h = np.ascontiguousarray(h[fm])
    if len(g) == 0 or len(h) == 0:
        return np.zeros(len(g), dtype=bool)
    return _scan(g, h, eps, first_only=True) >= 0


def coverage(
    gt_traj: np.ndarray,
    hyps: np.ndarray,
    epsilon_m: float,
    feasible_mask: np.ndarray | None = None,
) -> float:
    """Fraction of Γ* covered by the feasible hypotheses (see :func:`covered_mask`); 0 if Γ* empty."""
    m = covered_mask(gt_traj, hyps, epsilon_m, feasible_mask)
    return float(m.mean()) if m.size else 0.0


# --- the oracle: greedy set cover of Γ* with its own members ---------------------------------


def _greedy_on(s: np.ndarray, n: int, eps: float) -> list[int]:
    """Lazy greedy set cover of ``s (m, T, 2)`` by its own members: up to ``n`` picks (indices)."""
    indptr, nbrs = neighbours(s, s, eps)
    covered = np.zeros(len(s), dtype=bool)
    # Lazy greedy: gains only shrink as more is covered, so a stale gain is an upper bound; pop,
    # refresh, and take it if it still beats the next best. Ties go to the smallest index.
    heap = [(-int(indptr[j + 1] - indptr[j]), j) for j in range(len(s))]
    heapq.heapify(heap)
    picks: list[int] = []
    while heap and len(picks) < n:
        _, j = heapq.heappop(heap)
        lst = nbrs[indptr[j] : indptr[j + 1]]
        gain = int(np.count_nonzero(~covered[lst]))
        if gain == 0:
            continue  # covers nothing new, and gains never grow again: drop it
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, j))
            continue
        covered[lst] = True
        picks.append(j)
    return picks


def greedy_cover(
    gt_traj: np.ndarray, n: int, epsilon_m: float, *, max_members: int = 10000, seed: int = 0
) -> np.ndarray:
    """Indices into Γ* of up to ``n`` members chosen by lazy greedy set cover, in pick order.

    The sets are symmetric (γ_j covers γ_i iff γ_i covers γ_j). When |Γ*| > ``max_members`` the
    greedy runs on a uniform random sample of that many members (as both candidates and targets;
    ``seed`` fixes it), which keeps the neighbour lists small; once that sample is covered and
    picks remain, it goes on with a fresh sample of the members still uncovered. The coverage that
    callers report is computed exactly on the full Γ* (:func:`oracle_curve`), so it is the true
    coverage of an achievable choice of N members (a lower bound on the best N, as greedy is).
    Returns fewer than ``n`` indices once all of Γ* is covered.
    """
    g = _xy(gt_traj, "gt_traj")
    eps = _check_eps(epsilon_m)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    picks = np.zeros(0, dtype=np.int64)
    if len(g) == 0 or n == 0:
        return picks
    rng = np.random.default_rng(seed)
    pool = np.arange(len(g))  # members not covered yet
    while len(picks) < n and len(pool):
        sample = (
            pool
            if len(pool) <= max_members
            else np.sort(rng.choice(pool, size=max_members, replace=False))
        )
        new = sample[
            np.asarray(
                _greedy_on(np.ascontiguousarray(g[sample]), n - len(picks), eps), dtype=np.int64
            )
        ]
        if len(new) == 0:
            break
        picks = np.r_[picks, new]
        if len(sample) == len(pool) or len(picks) >= n:
            break  # the sample was everything left: greedy there is greedy on Γ*
        left = first_cover_index(g[pool], g[new], eps) < 0
        pool = pool[left]
    return picks


def oracle_curve(
    gt_traj: np.ndarray,
    ns: Sequence[int],
    epsilon_m: float,
    *,
    max_members: int = 10000,
    seed: int = 0,
) -> np.ndarray:
    """Oracle coverage@n for each n in ``ns``: exact coverage of Γ* by the first n greedy picks."""
    ns_arr = np.asarray(list(ns), dtype=np.int64)
    g = _xy(gt_traj, "gt_traj")
    if len(g) == 0 or ns_arr.size == 0:
        return np.zeros(ns_arr.size)
    picks = greedy_cover(g, int(ns_arr.max()), epsilon_m, max_members=max_members, seed=seed)
    first = first_cover_index(g, g[picks], epsilon_m)  # index into picks, -1 if none
    first = np.where(first < 0, np.iinfo(np.int64).max, first)
    return np.array([float(np.mean(first < n)) for n in ns_arr])


def oracle_coverage(
    gt_traj: np.ndarray, n: int, epsilon_m: float, *, max_members: int = 10000, seed: int = 0
) -> float:
    """The bound: coverage of Γ* by ``n`` of its own members chosen by greedy set cover."""
    return float(oracle_curve(gt_traj, [n], epsilon_m, max_members=max_members, seed=seed)[0])


# --- per-update scalars ----------------------------------------------------------------------


def invalid_fraction(verdict: Verdict) -> float:
    """Fraction of generated trajectories the world model rejected; 0.0 for an empty batch."""
    f = np.asarray(verdict.feasible, dtype=bool)
    return float(1.0 - f.mean()) if f.size else 0.0


def _align(true_future: np.ndarray, hyps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions on the common prefix of the grid (the true future may be cut at the episode end)."""
    t = _xy(true_future, "true_future")
    if t.shape[0] != 1:
        raise TrajectoryError(f"true_future must be one trajectory (T, 4), got shape {t.shape}")
    h = _xy(hyps, "hyps")
    n = min(t.shape[1], h.shape[1])
    return t[0, :n], h[:, :n]


def hit(
    true_future: np.ndarray,
    hyps: np.ndarray,
    epsilon_m: float,
    feasible_mask: np.ndarray | None = None,
) -> bool:
    """True when some (feasible) hypothesis stays within ε of the target's true future."""
    t, h = _align(true_future, hyps)
    return bool(covered_mask(t[None], h, epsilon_m, feasible_mask)[0])


def min_ade_fde(true_future: np.ndarray, hyps: np.ndarray) -> tuple[float, float]:
    """``(minADE_m, minFDE_m)`` of the hypotheses against the true future (each minimised on its own).

    ADE is the mean position error over the common grid, FDE the error at its last waypoint [m];
    ``(nan, nan)`` when there are no hypotheses.
    """
    t, h = _align(true_future, hyps)
    if h.shape[0] == 0:
        return float("nan"), float("nan")
    d = np.linalg.norm(h - t[None], axis=2)  # (H, T)
    return float(d.mean(axis=1).min()), float(d[:, -1].min())

"""How one method's answer at one update is scored against the shared Γ* and the true future.

Γ* and the truth enter the evaluation here only, after the strategy has answered
(:mod:`.episode` runs the strategy; this module turns its answer into a results.csv row).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..reasoning.base import UpdateContext, UpdateResult
from ..sim.episode import UpdateIndex
from .toolkit import Toolkit

# The output sizes n of the coverage-vs-N curve (columns ``coverage_at_n`` / ``oracle_at_n``); each
# is capped at the task's budget N: the value at n is the one at min(n, N) outputs.
CURVE_NS: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128)


@dataclass(frozen=True)
class SharedGT:
    """Γ* of one update with what every method's score shares: ε, size, oracle@N (computed once)."""

    gt: Any
    trajectories: np.ndarray
    epsilon_m: float
    seconds: float
    oracle_coverage: float
    # oracle@n for n in CURVE_NS, each capped at N (from the same greedy run as oracle_coverage).
    oracle_curve: tuple[float, ...] = ()


def curve_sizes(n_out: int) -> list[int]:
    """``CURVE_NS`` capped at the output budget N: the number of outputs each curve column uses."""
    return [min(n, int(n_out)) for n in CURVE_NS]


def score(
    tk: Toolkit,
    sc: Any,
    episode: Any,
    ctx: UpdateContext,
    res: UpdateResult,
    gt: SharedGT,
    n_out: int,
    update: UpdateIndex | None = None,
) -> dict[str, Any]:
    """The per-update metrics of one method's answer (Γ* and the truth enter only here).

    ``update``: which update this is (default: the one ``ctx`` names)."""
    u = update if update is not None else UpdateIndex.from_number(ctx.update_index)
    m = tk.metrics
    eps = float(gt.epsilon_m)
    g = np.asarray(gt.trajectories, float)
    hyps, feas = res.hypotheses, res.feasible
    cov = m.coverage(g, hyps, eps, feas) if len(hyps) else 0.0
    orc = gt.oracle_coverage
    true = np.asarray(episode.true_future(u.zero_based), float)
    good = hyps[feas]
    hit = bool(m.hit(true, good, eps)) if len(good) else False
    ade, fde = m.min_ade_fde(true, good) if len(good) else (math.nan, math.nan)
    ex = res.extra
    curve = coverage_curve(m, g, hyps, feas, eps, curve_sizes(n_out))
    row_curve = {f"coverage_at_{k}": v for k, v in zip(CURVE_NS, curve, strict=True)}
    row_curve.update(
        {f"oracle_at_{k}": float(v) for k, v in zip(CURVE_NS, gt.oracle_curve, strict=False)}
    )
    return row_curve | {
        "update": u.number,
        "coverage": float(cov),
        "oracle_coverage": float(orc),
        "coverage_over_oracle": float(cov / orc) if orc > 0 else math.nan,
        "invalid_fraction": res.invalid_fraction,
        "generator_valid": res.generator_valid,
        "hit": int(hit),
        "min_ade_m": float(ade),
        "min_fde_m": float(fde),
        "calls": res.calls,
        "tokens": res.tokens,
        "seconds": res.wall_s,
        "own_seconds": res.own_s,
        "generated": res.generated,
        "rejected": res.rejected,
        "n_out": len(hyps),
        "n_feasible_out": int(feas.sum()),
        "gt_size": len(g),
        "epsilon_m": eps,
        "gt_seconds": gt.seconds,
        "t0_s": ctx.t0_s,
        "edge_cases": ex.get("edge_cases"),
        "pruned": ex.get("pruned"),
        "seeds": ex.get("seeds"),
    }


def prefix_order(hyps: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """Indices of the feasible outputs in the order the coverage-vs-N prefixes take them.

    Farthest-point sampling on the max-waypoint distance, seeded with the first feasible output:
    the order :func:`~trace_forecast.reasoning.selection.select_n` gives when it cuts more than N
    feasible candidates to N (FPS of an FPS-chosen subset, seeded alike, picks it in the same order).
    When a method had at most N feasible candidates select_n keeps them in the strategy's own order,
    so they are ordered here by the same rule: every method's prefix means the same thing.
    """
    from ..reasoning.selection import farthest_point

    pos = np.flatnonzero(np.asarray(feasible, bool))
    if len(pos) <= 1:
        return pos
    # farthest_point returns arange when asked for all members; ask for all but one, add the last.
    head = farthest_point(hyps[pos], len(pos) - 1)
    last = np.setdiff1d(np.arange(len(pos)), head)
    return pos[np.concatenate([head, last])]


def coverage_curve(
    metrics: Any,
    gt_traj: np.ndarray,
    hyps: np.ndarray,
    feasible: np.ndarray,
    epsilon_m: float,
    sizes: list[int],
) -> list[float]:
    """Coverage of Γ* by the first n feasible outputs (in :func:`prefix_order`) for each n in sizes.

    One scan for all n: for every Γ* member the smallest prefix rank of a hypothesis within ε; the
    coverage at n is the share of members whose rank is < n (the exact criterion of ``coverage``).
    """
    order = prefix_order(hyps, feasible) if len(hyps) else np.zeros(0, int)
    if len(gt_traj) == 0 or len(order) == 0:
        return [0.0 for _ in sizes]
    first = np.asarray(metrics.first_cover_index(gt_traj, hyps[order], epsilon_m))
    first = np.where(first < 0, np.iinfo(np.int64).max, first)
    return [float(np.mean(first < k)) for k in sizes]

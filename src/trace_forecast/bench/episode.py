"""One episode of one method: updates M1..M5, each forecast scored against the shared Γ*.

The strategy sees only the :class:`~trace_forecast.reasoning.base.UpdateContext` (estimate, observer,
observations). Γ* and the true future are used here, after the strategy has answered, to score it.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..reasoning.base import UpdateContext, UpdateResult
from ..reasoning.registry import GENERATOR_METHODS, make_strategy
from .toolkit import Toolkit, resolve_toolkit

# The columns of results.csv, in order (DESIGN.md's public contract first).
COLUMNS: tuple[str, ...] = (
    "task",
    "method",
    "proposer",
    "run",
    "update",
    "coverage",
    "oracle_coverage",
    "coverage_over_oracle",
    "invalid_fraction",
    "generator_valid",
    "hit",
    "min_ade_m",
    "min_fde_m",
    "calls",
    "tokens",
    "seconds",
    "own_seconds",
    "generated",
    "rejected",
    "n_out",
    "n_feasible_out",
    "gt_size",
    "epsilon_m",
    "gt_seconds",
    "t0_s",
    "edge_cases",
    "pruned",
    "seeds",
)


def stable_seed(*parts: Any) -> int:
    """A seed from names and numbers that is the same in every process (unlike ``hash``)."""
    return zlib.crc32("|".join(map(str, parts)).encode()) & 0x7FFFFFFF


_CRITIC: dict[int, Any] = {}


def _critic(tk: Toolkit) -> Any:
    # One critic per process and toolkit: loading weights per episode would dominate small runs.
    key = id(tk)
    if key not in _CRITIC:
        _CRITIC[key] = tk.load_critic()
    return _CRITIC[key]


@dataclass
class UpdateRecord:
    """One update of one method: the scalar row plus (optionally) the hypotheses for figures."""

    row: dict[str, Any]
    result: UpdateResult | None = None
    context: UpdateContext | None = None


@dataclass
class EpisodeRun:
    rows: list[dict[str, Any]]
    records: list[UpdateRecord] = field(default_factory=list)
    episode: Any = None


def _n(episode: Any, n_updates: int | None) -> int:
    n = len(episode.update_times_s)
    return n if n_updates is None else min(n, int(n_updates))


def episode_contexts(
    sc: Any, episode: Any, seed: int, n_updates: int | None = None
) -> list[UpdateContext]:
    """The contexts of updates M1..M5 (what every method is given); the first ``n_updates`` only
    if given."""
    out = []
    # The episode counts updates from 0 (0 is M1); rows and contexts say M1..M5 (1-based).
    for j in range(_n(episode, n_updates)):
        i = j + 1
        est = episode.estimate(j)
        t0 = float(est.t_s)
        obs = tuple(o for o in episode.observations if o.t_s <= t0 + 1e-9)
        out.append(
            UpdateContext(
                scenario=sc,
                estimate=est,
                observer_state=np.asarray(sc.observer.states(t0), float),
                observations=obs,
                update_index=i,
                seed=seed,
            )
        )
    return out


@dataclass(frozen=True)
class SharedGT:
    """Γ* of one update with what every method's score shares: ε, size, oracle@N (computed once)."""

    gt: Any
    trajectories: np.ndarray
    epsilon_m: float
    seconds: float
    oracle_coverage: float


def ground_truths(
    sc: Any,
    episode: Any,
    toolkit: Toolkit | str | None = None,
    cache_dir: Any = None,
    n_updates: int | None = None,
) -> list[SharedGT]:
    """Γ* for every update of an episode (computed once, shared by all methods), with oracle@N."""
    tk = resolve_toolkit(toolkit)
    n = int(sc.spec.evaluation.n_hypotheses)
    out = []
    for j in range(_n(episode, n_updates)):
        gt = tk.ground_truth(sc, episode.estimate(j), cache_dir)
        g = np.asarray(gt.trajectories, float)
        eps = float(gt.epsilon_m)
        orc = float(tk.metrics.oracle_coverage(g, n, eps)) if len(g) else 0.0
        out.append(SharedGT(gt, g, eps, float(getattr(gt, "seconds", math.nan)), orc))
    return out


def run_method_episode(
    task: str,
    method: str,
    run: int,
    *,
    vlm: str = "offline",
    base_url: str | None = None,
    toolkit: Toolkit | str | None = None,
    gts: list[SharedGT] | None = None,
    cache_dir: Any = None,
    keep: bool = False,
    strategy_kw: dict[str, Any] | None = None,
    n_updates: int | None = None,
) -> EpisodeRun:
    """Run ``method`` on one seeded episode of ``task`` (seed = ``run``) and score every update.

    Args:
        task: scenario id or path.
        method: a strategy name (:data:`~trace_forecast.reasoning.registry.METHODS`).
        run: the run index; the episode seed.
        vlm: the proposer spec for generator methods (``offline``, ``openai:MODEL``, ...).
        base_url: an OpenAI-compatible endpoint for the proposer.
        toolkit: the stages (default: the real ones).
        gts: Γ* per update if already computed (else computed here, through ``cache_dir``).
        keep: keep the hypotheses and contexts (for figures and ``run.json``).
        strategy_kw: options for the strategy (e.g. ``depth``).
        n_updates: only the first updates (short test episodes); default all (M1..M5).
    """
    tk = resolve_toolkit(toolkit)
    sc = tk.make_scenario(task)
    episode = tk.make_episode(sc, run)
    world = tk.world_model(sc)
    uses_gen = method in GENERATOR_METHODS
    proposer = (
        tk.make_proposer(vlm, base_url, stable_seed(task, run, "proposer")) if uses_gen else None
    )
    critic = _critic(tk) if method == "trace" else None
    strat = make_strategy(
        method, world=world, proposer=proposer, critic=critic, **(strategy_kw or {})
    )
    strat.reset()
    gts = gts if gts is not None else ground_truths(sc, episode, tk, cache_dir, n_updates)
    n_out = int(sc.spec.evaluation.n_hypotheses)
    # Rows name the proposer by its spec (what a user passes to --vlm), "none" for model-based.
    proposer_name = vlm if uses_gen else "none"
    out = EpisodeRun(rows=[], episode=episode if keep else None)
    ctxs = episode_contexts(sc, episode, stable_seed(task, method, run), len(gts))
    for ctx, gt in zip(ctxs, gts, strict=True):
        res = strat.update(ctx)
        row = score(tk, sc, episode, ctx, res, gt, n_out)
        row.update(task=str(task), method=strat.name, proposer=proposer_name, run=int(run))
        out.rows.append({c: row.get(c) for c in COLUMNS})
        if keep:
            out.records.append(UpdateRecord(out.rows[-1], res, ctx))
    return out


def score(
    tk: Toolkit,
    sc: Any,
    episode: Any,
    ctx: UpdateContext,
    res: UpdateResult,
    gt: SharedGT,
    n_out: int,
) -> dict[str, Any]:
    """The per-update metrics of one method's answer (Γ* and the truth enter only here)."""
    m = tk.metrics
    eps = float(gt.epsilon_m)
    g = np.asarray(gt.trajectories, float)
    hyps, feas = res.hypotheses, res.feasible
    cov = m.coverage(g, hyps, eps, feas) if len(hyps) else 0.0
    orc = gt.oracle_coverage
    true = np.asarray(episode.true_future(ctx.update_index - 1), float)
    good = hyps[feas]
    hit = bool(m.hit(true, good, eps)) if len(good) else False
    ade, fde = m.min_ade_fde(true, good) if len(good) else (math.nan, math.nan)
    ex = res.extra
    return {
        "update": ctx.update_index,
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

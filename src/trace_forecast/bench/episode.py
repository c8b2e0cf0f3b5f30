"""One episode of one method: updates M1..M5, each forecast scored against the shared Γ*.

The strategy sees only the :class:`~trace_forecast.reasoning.base.UpdateContext` (estimate, observer,
observations). Γ* and the true future are used here, after the strategy has answered, to score it.
"""

from __future__ import annotations

import math
import os
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import GeneratorFailed
from ..propose.failures import (
    FAILURE_COLUMNS,
    UpdateFailures,
    WatchedProposer,
    failure_columns,
)
from ..reasoning.base import UpdateContext, UpdateResult
from ..reasoning.registry import GENERATOR_METHODS, make_strategy
from .toolkit import Toolkit, resolve_toolkit

# The output sizes n of the coverage-vs-N curve (columns ``coverage_at_n`` / ``oracle_at_n``); each
# is capped at the task's budget N: the value at n is the one at min(n, N) outputs.
CURVE_NS: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128)

# The columns of results.csv, in order (DESIGN.md's public contract first; the curve last).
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
    *FAILURE_COLUMNS,
    "target_id",  # the recorded vehicle forecast (CommonRoad files); empty for built-in tasks
    *(f"coverage_at_{n}" for n in CURVE_NS),
    *(f"oracle_at_{n}" for n in CURVE_NS),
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
    # Every batch F judged in this update (proposals, counterfactuals...), for recordings.
    events: list[Any] = field(default_factory=list)


@dataclass
class EpisodeRun:
    rows: list[dict[str, Any]]
    records: list[UpdateRecord] = field(default_factory=list)
    episode: Any = None


def _n(episode: Any, n_updates: int | None) -> int:
    n = len(episode.update_times_s)
    return n if n_updates is None else min(n, int(n_updates))


def episode_contexts(
    sc: Any, episode: Any, seed: int, n_updates: int | None = None, world: Any = None
) -> list[UpdateContext]:
    """The contexts of updates M1..M5 (what every method is given); the first ``n_updates`` only
    if given.

    Every method starts from the same legal state: the estimate moved to the nearest legal
    position inside the observation gate (``observe.estimate.legal_start``, judged by ``world``,
    default the scenario's world model), which is where Γ*'s roots start too (docs/protocol.md).
    """
    from ..observe.estimate import legal_start

    out = []
    # The episode counts updates from 0 (0 is M1); rows and contexts say M1..M5 (1-based).
    for j in range(_n(episode, n_updates)):
        i = j + 1
        est = legal_start(sc, episode.estimate(j), world)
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
    # oracle@n for n in CURVE_NS, each capped at N (from the same greedy run as oracle_coverage).
    oracle_curve: tuple[float, ...] = ()


def curve_sizes(n_out: int) -> list[int]:
    """``CURVE_NS`` capped at the output budget N: the number of outputs each curve column uses."""
    return [min(n, int(n_out)) for n in CURVE_NS]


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
        # One greedy run gives oracle@n for every n (its picks for N start with its picks for n < N),
        # so the curve costs nothing over oracle@N alone; oracle@N is the same number as before.
        ns = sorted({*curve_sizes(n), n})
        vals = tk.metrics.oracle_curve(g, ns, eps) if len(g) else np.zeros(len(ns))
        at = dict(zip(ns, (float(v) for v in vals), strict=True))
        curve = tuple(at[k] for k in curve_sizes(n))
        out.append(SharedGT(gt, g, eps, float(getattr(gt, "seconds", math.nan)), at[n], curve))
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
    target_id: int | None = None,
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
        target_id: a recorded file's target vehicle; default its ``run``-th eligible vehicle
            (:func:`~trace_forecast.sim.recorded.scenario_for_run`; ignored for other tasks).
    """
    from ..sim.recorded import scenario_for_run

    tk = resolve_toolkit(toolkit)
    sc = scenario_for_run(tk.make_scenario(task), run, target_id)
    episode = tk.make_episode(sc, run)
    world = tk.world_model(sc)
    uses_gen = method in GENERATOR_METHODS
    proposer = (
        tk.make_proposer(vlm, base_url, stable_seed(task, run, "proposer")) if uses_gen else None
    )
    # Failed generator calls are counted per update: one whose every call failed is a failed
    # update (propose.failures), not a coverage of 0 from a working method.
    watch = proposer = WatchedProposer(proposer) if proposer is not None else None
    critic = _critic(tk) if method == "trace" else None
    req = None
    if os.environ.get("TRACE_FORECAST_RECORD"):  # bench --record (viz.recording)
        from ..viz.recording import recording_request

        req = recording_request(sc.id, method, int(run))
        keep = keep or req is not None
    tap = None
    if keep:  # keep the tree too: the tap copies every batch F judges (viz.recording.Tap)
        from ..viz.recording import Tap

        tap = Tap()
        world, proposer, critic = tap.world(world), tap.proposer(proposer), tap.critic(critic)
    strat = make_strategy(
        method, world=world, proposer=proposer, critic=critic, **(strategy_kw or {})
    )
    strat.reset()
    gts = gts if gts is not None else ground_truths(sc, episode, tk, cache_dir, n_updates)
    n_out = int(sc.spec.evaluation.n_hypotheses)
    # Rows name the proposer by its spec (what a user passes to --vlm), "none" for model-based.
    proposer_name = vlm if uses_gen else "none"
    out = EpisodeRun(rows=[], episode=episode if keep else None)
    # A world of its own for the start: the tapped one would record the check as a method's batch.
    ctx_seed = stable_seed(task, method, run)
    ctxs = episode_contexts(sc, episode, ctx_seed, len(gts), tk.world_model(sc))
    for ctx, gt in zip(ctxs, gts, strict=True):
        res, failures = _watched_update(strat, ctx, watch)
        row = score(tk, sc, episode, ctx, res, gt, n_out)
        row.update(failure_columns(failures))
        if failures is not None and failures.all_failed:  # not a measurement of the method
            row.update(dict.fromkeys(FAILED_NAN, math.nan))
        row.update(task=str(task), method=strat.name, proposer=proposer_name, run=int(run))
        row["target_id"] = (
            getattr(sc, "target_id", None) if getattr(sc, "recording", None) else None
        )
        out.rows.append({c: row.get(c) for c in COLUMNS})
        if keep:
            out.records.append(UpdateRecord(out.rows[-1], res, ctx, tap.take() if tap else []))
    if req is not None:
        from ..viz.recording import write_requested

        write_requested(req, sc, out, gts)
    return out


# What a failed update has no value for (its row keeps calls, time, Γ* and the failure columns).
FAILED_NAN: tuple[str, ...] = (
    "coverage",
    "coverage_over_oracle",
    "invalid_fraction",
    "generator_valid",
    "hit",
    "min_ade_m",
    "min_fde_m",
    *(f"coverage_at_{n}" for n in CURVE_NS),
)


def _watched_update(
    strat: Any, ctx: UpdateContext, watch: WatchedProposer | None
) -> tuple[UpdateResult, UpdateFailures | None]:
    """One update and its generator failures. Once the generator was declared down
    (GeneratorFailed), the episode's later updates are not tried: they fail the same way."""
    if watch is None:
        return strat.update(ctx), None
    if watch.total.down:
        msg = f"not tried, the generator is down: {watch.total.message}"
        return _empty_result(ctx), UpdateFailures(message=msg, down=True)
    watch.start()
    try:
        res = strat.update(ctx)
    except GeneratorFailed:
        res = _empty_result(ctx)
    return res, watch.failures()


def _empty_result(ctx: UpdateContext) -> UpdateResult:
    t = ctx.scenario.n_steps + 1
    return UpdateResult(np.empty((0, t, 4)), np.zeros(0, bool))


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
    curve = coverage_curve(m, g, hyps, feas, eps, curve_sizes(n_out))
    row_curve = {f"coverage_at_{k}": v for k, v in zip(CURVE_NS, curve, strict=True)}
    row_curve.update(
        {f"oracle_at_{k}": float(v) for k, v in zip(CURVE_NS, gt.oracle_curve, strict=False)}
    )
    return row_curve | {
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

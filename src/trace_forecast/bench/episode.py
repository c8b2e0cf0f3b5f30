"""One episode of one method: updates M1..M5, each forecast scored against the shared Γ*.

The strategy sees only the :class:`~trace_forecast.reasoning.base.UpdateContext` (estimate, observer,
observations). Γ* and the true future are used after the strategy has answered, to score it
(:mod:`.scoring`). What every method of one (task, run) shares — scenario, episode, world model, Γ*,
legal starts — is built once as an :class:`EpisodeInputs` (:func:`episode_inputs`) and handed to
each method's :func:`run_method`.
"""

from __future__ import annotations

import math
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
from ..reasoning.registry import make_strategy, needs_critic, needs_proposer
from ..sim.episode import UpdateIndex
from .context import RunContext
from .scoring import (  # re-exported: the public names of this module before the split
    CURVE_NS,
    SharedGT,
    coverage_curve,
    curve_sizes,
    prefix_order,
    score,
)
from .toolkit import Toolkit, resolve_toolkit

__all__ = [
    "COLUMNS",
    "CURVE_NS",
    "EpisodeInputs",
    "SharedGT",
    "coverage_curve",
    "curve_sizes",
    "episode_contexts",
    "episode_inputs",
    "ground_truths",
    "prefix_order",
    "run_method",
    "run_method_episode",
    "score",
    "stable_seed",
]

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
    # The toolkit is kept beside its critic: keyed by id() alone, a collected toolkit's address
    # could be reused by a new one, which would then get the old one's critic.
    key = id(tk)
    held = _CRITIC.get(key)
    if held is None or held[0] is not tk:
        held = _CRITIC[key] = (tk, tk.load_critic())
    return held[1]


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


def _updates(episode: Any, n_updates: int | None = None) -> tuple[UpdateIndex, ...]:
    """The first ``n_updates`` updates (default all), M1 first. Only ``update_times_s`` of the
    episode is read: any object with the Episode's methods will do (tests hand in fakes)."""
    return tuple(UpdateIndex(j) for j in range(_n(episode, n_updates)))


def _legal_starts(sc: Any, episode: Any, n: int, world: Any) -> tuple[Any, ...]:
    """The start of updates M1..Mn: each estimate moved to the nearest legal position inside the
    observation gate (``observe.estimate.legal_start``, judged by ``world``)."""
    from ..observe.estimate import legal_start

    return tuple(
        legal_start(sc, episode.estimate(u.zero_based), world) for u in _updates(episode, n)
    )


def _contexts(sc: Any, episode: Any, starts: tuple[Any, ...], seed: int) -> list[UpdateContext]:
    out = []
    for u, est in zip(_updates(episode, len(starts)), starts, strict=True):
        t0 = float(est.t_s)
        obs = tuple(o for o in episode.observations if o.t_s <= t0 + 1e-9)
        out.append(
            UpdateContext(
                scenario=sc,
                estimate=est,
                observer_state=np.asarray(sc.observer.states(t0), float),
                observations=obs,
                update_index=u.number,  # UpdateContext counts M1..M5 (base.py)
                seed=seed,
            )
        )
    return out


def episode_contexts(
    sc: Any, episode: Any, seed: int, n_updates: int | None = None, world: Any = None
) -> list[UpdateContext]:
    """The contexts of updates M1..M5 (what every method is given); the first ``n_updates`` only
    if given.

    Every method starts from the same legal state: the estimate moved to the nearest legal
    position inside the observation gate (``observe.estimate.legal_start``, judged by ``world``,
    default the scenario's world model), which is where Γ*'s roots start too (docs/protocol.md).
    """
    return _contexts(sc, episode, _legal_starts(sc, episode, _n(episode, n_updates), world), seed)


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
    for u in _updates(episode, n_updates):
        gt = tk.ground_truth(sc, episode.estimate(u.zero_based), cache_dir)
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


@dataclass(frozen=True, eq=False)  # arrays inside (Γ*, the episode): identity is equality
class EpisodeInputs:
    """What every method's run on one (task, run) shares, built once by :func:`episode_inputs`.

    Attributes:
        task: the task as given (rows' ``task`` column and the proposer's and contexts' seeds
            are derived from it; the bench gives the canonical id).
        run: the run index, the episode's seed.
        scenario: the scenario of this run (a recorded file's: with its target vehicle set).
        episode: the seeded episode.
        world: the world model every method's outputs are judged by; the legal starts were
            judged by it too.
        ground_truths: the shared Γ* of each scored update (its length is the number of updates).
        starts: the legal start estimate of each scored update (``observe.estimate.legal_start``).
        toolkit: the stages that built all this.
    """

    task: str
    run: int
    scenario: Any
    episode: Any
    world: Any
    ground_truths: tuple[SharedGT, ...]
    starts: tuple[Any, ...]
    toolkit: Toolkit

    @property
    def updates(self) -> tuple[UpdateIndex, ...]:
        """The scored updates, M1 first."""
        return _updates(self.episode, len(self.ground_truths))

    def contexts(self, method: str) -> list[UpdateContext]:
        """What ``method`` is given at each update (its seed derived from task, method, run)."""
        return _contexts(
            self.scenario, self.episode, self.starts, stable_seed(self.task, method, self.run)
        )


def episode_inputs(
    task: str,
    run: int,
    *,
    toolkit: Toolkit | str | None = None,
    scenario: Any = None,
    episode: Any = None,
    gts: list[SharedGT] | tuple[SharedGT, ...] | None = None,
    cache_dir: Any = None,
    n_updates: int | None = None,
    target_id: int | None = None,
) -> EpisodeInputs:
    """Build the :class:`EpisodeInputs` of one (task, run): scenario, episode, world model, Γ*.

    Args:
        task: scenario id or path.
        run: the run index; the episode seed.
        toolkit: the stages (default: the real ones).
        scenario: the scenario if already loaded (else ``make_scenario(task)``, with a recorded
            file's target chosen as in :func:`~trace_forecast.sim.recorded.scenario_for_run`).
        episode: the scenario's episode ``run`` if already made (else made here).
        gts: Γ* per update if already computed (else computed here, through ``cache_dir``).
        n_updates: only the first updates (short test episodes); default all (M1..M5).
        target_id: a recorded file's target vehicle; default its ``run``-th eligible vehicle.
    """
    from ..sim.recorded import scenario_for_run

    tk = resolve_toolkit(toolkit)
    sc = scenario
    if sc is None:
        from ..scenario.commonroad import target_chosen_elsewhere

        # Run i forecasts the file's i-th eligible vehicle, not its default target.
        with target_chosen_elsewhere():
            sc = scenario_for_run(tk.make_scenario(task), run, target_id)
    episode = episode if episode is not None else tk.make_episode(sc, run)
    world = tk.world_model(sc)
    gts = (
        tuple(gts)
        if gts is not None
        else tuple(ground_truths(sc, episode, tk, cache_dir, n_updates))
    )
    starts = _legal_starts(sc, episode, len(gts), world)
    return EpisodeInputs(str(task), int(run), sc, episode, world, gts, starts, tk)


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
    inputs: EpisodeInputs | None = None,
    context: RunContext | None = None,
) -> EpisodeRun:
    """Run ``method`` on one seeded episode of ``task`` (seed = ``run``) and score every update.

    Args:
        task: scenario id or path.
        method: a strategy name (:func:`~trace_forecast.reasoning.registry.all_methods`).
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
        inputs: the (task, run)'s :class:`EpisodeInputs` if already built (then ``task``,
            ``run``, ``toolkit``, ``gts``, ``cache_dir``, ``n_updates``, ``target_id`` are not
            used): what a caller running several methods on one episode passes.
        context: the invocation's :class:`~.context.RunContext` (proposer settings, recording).
    """
    if inputs is None:
        inputs = episode_inputs(
            task,
            run,
            toolkit=toolkit,
            gts=gts,
            cache_dir=cache_dir,
            n_updates=n_updates,
            target_id=target_id,
        )
    return run_method(
        inputs,
        method,
        vlm=vlm,
        base_url=base_url,
        keep=keep,
        strategy_kw=strategy_kw,
        context=context,
    )


def run_method(
    inputs: EpisodeInputs,
    method: str,
    *,
    vlm: str = "offline",
    base_url: str | None = None,
    keep: bool = False,
    strategy_kw: dict[str, Any] | None = None,
    context: RunContext | None = None,
) -> EpisodeRun:
    """Run ``method`` on the episode of ``inputs`` and score every update against its Γ*
    (see :func:`run_method_episode` for the arguments)."""
    tk, sc, run = inputs.toolkit, inputs.scenario, inputs.run
    uses_gen = needs_proposer(method)
    proposer = None
    if uses_gen:
        seed = stable_seed(inputs.task, run, "proposer")
        # Only a context that sets proposer options is passed: a toolkit's make_proposer need not
        # take one (the Toolkit contract, test fakes).
        kw = {"context": context} if context is not None and context.proposer_kwargs() else {}
        proposer = tk.make_proposer(vlm, base_url, seed, **kw)
    # Failed generator calls are counted per update: one whose every call failed is a failed
    # update (propose.failures), not a coverage of 0 from a working method.
    watch = proposer = WatchedProposer(proposer) if proposer is not None else None
    critic = _critic(tk) if needs_critic(method) else None
    world = inputs.world
    req = None
    if context is not None and context.record is not None:  # bench --record (viz.recording)
        from ..viz.recording import recording_request

        req = recording_request(sc.id, method, int(run), context)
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
    gts = inputs.ground_truths
    n_out = int(sc.spec.evaluation.n_hypotheses)
    # Rows name the proposer by its spec (what a user passes to --vlm), "none" for model-based.
    proposer_name = vlm if uses_gen else "none"
    out = EpisodeRun(rows=[], episode=inputs.episode if keep else None)
    ctxs = inputs.contexts(method)
    for u, ctx, gt in zip(inputs.updates, ctxs, gts, strict=True):
        res, failures = _watched_update(strat, ctx, watch)
        row = score(tk, sc, inputs.episode, ctx, res, gt, n_out, update=u)
        row.update(failure_columns(failures))
        if failures is not None and failures.all_failed:  # not a measurement of the method
            row.update(dict.fromkeys(FAILED_NAN, math.nan))
        row.update(task=inputs.task, method=strat.name, proposer=proposer_name, run=int(run))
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

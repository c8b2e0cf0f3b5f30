"""TRACE: the ToT tree plus the counterfactual critic, the feedback memory and observation pruning.

Per level of the tree (see :mod:`.tot`):

1. the generator's children are checked by F on their partial trajectories;
2. the critic N_φ proposes K counterfactuals Ξ* = Ξ + δ for every child (feasible or not);
3. F checks every counterfactual exactly; accepted ones join the frontier beside the children;
4. the feedback memory gets feasible children, rejected children with their reason codes, and edge
   cases (accepted counterfactuals farther than ε from every feasible child: what the generator
   missed); the next call's request carries it (``request.memory``).

Across the updates M1..M5 of one episode the memory persists. At each new measurement the previous
update's output is checked by F *with* the observations: branches the new observation contradicts
(``obs.inconsistent``, or otherwise infeasible) are pruned; survivors are re-rooted at the new
estimate with the same manoeuvre (their remaining controls, the last control held to fill the
horizon) and join the tree as seeds. Nothing here sees Γ* or the true future.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import FeedbackExample, FeedbackMemory
from .base import UpdateContext, UpdateResult, controls_of
from .selection import farthest_point
from .tot import ToT

_PER_LEVEL = 2  # memory examples of each kind added per level: keeps prompts small


class TRACE(ToT):
    """TRACE (strategy ``trace``); ``critic=None`` runs without the critic (named ``trace-nocritic``).

    Args:
        world: the world model.
        proposer: the generator.
        critic: a :class:`~trace_forecast.core.Critic`, or None for the ablation.
        depth, k: as :class:`~trace_forecast.reasoning.tot.ToT`.
        memory_per_kind: bound of the feedback memory per kind.
    """

    name = "trace"
    prompt_strategy = "trace"

    def __init__(
        self,
        world: Any,
        proposer: Any,
        critic: Any | None,
        depth: int = 3,
        k: int | None = None,
        memory_per_kind: int = 8,
    ) -> None:
        super().__init__(world, proposer, depth=depth, k=k)
        self.critic = critic
        if critic is None:
            self.name = "trace-nocritic"
        self.memory_per_kind = memory_per_kind
        self.reset()

    def reset(self) -> None:
        self.memory = FeedbackMemory(max_per_kind=self.memory_per_kind)
        self._prev: tuple[np.ndarray, float] | None = None

    def _memory(self) -> FeedbackMemory:
        # A snapshot: a request must keep showing what the generator was told at that call
        # (transcripts, caches), not what the memory became afterwards.
        return FeedbackMemory(list(self.memory.examples), max_per_kind=self.memory.max_per_kind)

    def update(self, ctx: UpdateContext) -> UpdateResult:
        res = super().update(ctx)
        self._prev = (res.hypotheses[res.feasible], ctx.t0_s)
        return res

    # --- seeds from the previous update ----------------------------------------------------
    def _seeds(self, ctx: UpdateContext) -> np.ndarray:
        sc = ctx.scenario
        T = sc.n_steps
        self._acc["extra"].update(pruned=0, seeds=0)
        if self._prev is None or len(self._prev[0]) == 0:
            return np.empty((0, T + 1, 4))
        prev, t_prev = self._prev
        v = self.check(prev, t_prev, observations=tuple(ctx.observations))
        keep = v.feasible
        self._acc["extra"]["pruned"] = int((~keep).sum())
        surv = prev[keep]
        j = round((ctx.t0_s - t_prev) / sc.dt_s)
        if len(surv) == 0 or j >= T:
            return np.empty((0, T + 1, 4))
        from ..sim.kinematics import rollout

        u = controls_of(surv, sc.dt_s)[:, max(j, 0) :]
        u = np.concatenate([u, np.repeat(u[:, -1:], T - u.shape[1], axis=1)], axis=1)
        start = np.repeat(self.initial_state(ctx), len(surv), axis=0)
        seeds = rollout(start, u, sc.dt_s, sc.limits)
        ok = self.check(seeds, ctx.t0_s).feasible
        seeds = seeds[ok]
        self._acc["extra"]["seeds"] = len(seeds)
        return seeds

    # --- the critic and the memory at every level -----------------------------------------
    def _after_level(
        self,
        ctx: UpdateContext,
        level: int,
        children: np.ndarray,
        feasible: np.ndarray,
        verdict: Any,
    ) -> tuple[np.ndarray, np.ndarray]:
        ex = self._acc["extra"]
        for key in ("cf_generated", "cf_accepted", "edge_cases"):
            ex.setdefault(key, 0)
        if len(children) == 0:
            return children, feasible
        eps = float(ctx.scenario.spec.evaluation.epsilon_m)
        self._remember_children(children, feasible, verdict)
        if self.critic is None:
            return children[:0], feasible[:0]
        cf = np.asarray(
            self.critic.counterfactuals(ctx.scenario, children, ctx.t0_s, tuple(ctx.observations)),
            float,
        )
        cf = cf.reshape(-1, *children.shape[1:])
        cf_feas = self.check(cf, ctx.t0_s).feasible if len(cf) else np.zeros(0, bool)
        self.count_generated(cf_feas)
        acc = cf[cf_feas]
        ex["cf_generated"] += len(cf)
        ex["cf_accepted"] += len(acc)
        if len(acc):
            # Edge case: no feasible generator child within ε (the coverage criterion; the
            # metrics' grid-indexed kernel, not Γ*).
            from ..evaluate.metrics import covered_mask

            edge = acc[~covered_mask(acc, children, eps, feasible)]
            ex["edge_cases"] += len(edge)
            for i in farthest_point(edge, min(_PER_LEVEL, len(edge))) if len(edge) else []:
                self.memory.add(
                    FeedbackExample(
                        "edge_case",
                        edge[i].copy(),
                        note=f"feasible alternative the generator missed (level {level})",
                    )
                )
        return acc, np.ones(len(acc), bool)

    def _remember_children(self, children: np.ndarray, feasible: np.ndarray, verdict: Any) -> None:
        good = np.flatnonzero(feasible)
        for i in good[farthest_point(children[good], min(_PER_LEVEL, len(good)))]:
            self.memory.add(FeedbackExample("feasible", children[i].copy()))
        seen: set[tuple[str, ...]] = set()
        for i in np.flatnonzero(~feasible):
            reasons = tuple(verdict.reasons[i])
            if reasons in seen:
                continue  # one example per distinct failure keeps the memory informative
            seen.add(reasons)
            self.memory.add(FeedbackExample("rejected", children[i].copy(), reasons=reasons))
            if len(seen) >= _PER_LEVEL:
                break

"""Tree of thought (ToT): a tree of short-horizon segments grown level by level (paper Sec. IV-A).

The horizon of ``T`` steps is cut into ``depth`` (Δ) segments. Each node expansion is one generator
call asking ``k`` continuations of one segment. Every child is checked by the world model on its
whole partial trajectory (estimate → child end); infeasible children are pruned. The call budget
``C = max_calls`` is spent as 1 call on the root, then ``C - 1`` split evenly over the deeper levels
(the remainder on the last). The nodes expanded at a level are the feasible children picked by
farthest-point sampling (so the tree keeps distinct lines of progression rather than collapsing to
one); ``k`` defaults to ``ceil(N / calls of the last level)`` so the last level can fill Γ†.

:class:`~trace_forecast.reasoning.trace.TRACE` is this tree plus three hooks (seeds, per-level
critic, memory); ToT leaves them empty.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core import FeedbackMemory
from .base import Strategy, UpdateContext, extend
from .selection import farthest_point


def segment_steps(n_steps: int, depth: int) -> list[int]:
    """Split ``n_steps`` into ``depth`` segments as evenly as possible (earlier ones not longer)."""
    depth = max(1, min(depth, n_steps))
    base, rem = divmod(n_steps, depth)
    return [base + (1 if i >= depth - rem else 0) for i in range(depth)]


def calls_per_level(max_calls: int, depth: int) -> list[int]:
    """1 call on the root, the rest split evenly over the deeper levels (remainder on the last)."""
    if depth <= 1 or max_calls <= 1:
        return [max_calls] + [0] * (depth - 1) if depth > 1 else [max_calls]
    rest = max_calls - 1
    base, rem = divmod(rest, depth - 1)
    return [1] + [base] * (depth - 2) + [base + rem]


class ToT(Strategy):
    """Tree of thought over the generator (strategy ``tot``).

    Args:
        world: the world model.
        proposer: the generator.
        depth: Δ, number of segments (default 3).
        k: continuations per expansion (default ``ceil(N / last-level calls)``).
    """

    name = "tot"
    prompt_strategy = "tot"

    def __init__(self, world: Any, proposer: Any, depth: int = 3, k: int | None = None) -> None:
        super().__init__(world, proposer)
        self.depth = int(depth)
        self.k = k

    # hooks for TRACE -------------------------------------------------------------------
    def _memory(self) -> FeedbackMemory | None:
        return None

    def _seeds(self, ctx: UpdateContext) -> np.ndarray:
        """Full-horizon seed trajectories joining the tree (none for ToT)."""
        return np.empty((0, ctx.scenario.n_steps + 1, 4))

    def _after_level(
        self,
        ctx: UpdateContext,
        level: int,
        children: np.ndarray,
        feasible: np.ndarray,
        verdict: Any,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Extra nodes ``(E, L, 4)`` (and their feasibility) found beside the generator's children."""
        return children[:0], feasible[:0]

    def _horizon(self, sc: Any, level: int, steps: int) -> int:
        """Steps a call at ``level`` asks for (ToT: its segment; TRACE's root: the whole horizon)."""
        return steps

    def _k(self, sc: Any, level: int, k: int) -> int:
        """Trajectories a call at ``level`` asks for (ToT: ``k`` everywhere)."""
        return k

    def _keep_full(self, ctx: UpdateContext, children: np.ndarray, end: int) -> np.ndarray:
        """Children longer than their level (whole-horizon answers) → their level's prefixes."""
        return children[:, : end + 1]

    # the tree --------------------------------------------------------------------------
    def plan(self, sc: Any) -> tuple[list[int], list[int], int]:
        """(segment steps, calls per level, k) for a scenario."""
        segs = segment_steps(sc.n_steps, self.depth)
        calls = calls_per_level(self.max_calls(sc), len(segs))
        n_out = int(sc.spec.evaluation.n_hypotheses)
        k = self.k or max(2, math.ceil(n_out / max(calls[-1], 1)))
        return segs, calls, k

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        sc = ctx.scenario
        segs, calls, k = self.plan(sc)
        root = self.initial_state(ctx)
        seeds = self._seeds(ctx)
        frontier, frontier_feas = root[None], np.ones(1, bool)
        carry = 0  # calls a level could not use (too few nodes) move on to the next one
        end = 0
        for level, (steps, c) in enumerate(zip(segs, calls, strict=True)):
            end += steps
            budget = min(c + carry, self.calls_left(sc))
            last = level == len(segs) - 1
            nodes = self._pick_nodes(frontier, frontier_feas, budget, repeat=last)
            carry = c + carry - len(nodes)
            kids = []
            h, k_level = self._horizon(sc, level, steps), self._k(sc, level, k)
            for node in nodes:
                prop = self._propose(
                    ctx,
                    node=node,
                    k=k_level,
                    horizon_steps=h,
                    strategy=self.prompt_strategy,
                    round_index=level,
                    memory=self._memory(),
                )
                kids.append(extend(node, prop.trajectories, h))
            children = np.concatenate(kids) if kids else np.empty((0, end + 1, 4))
            if children.shape[1] > end + 1:
                children = self._keep_full(ctx, children, end)
            verdict = self.check(children, ctx.t0_s) if len(children) else None
            feas = verdict.feasible if verdict is not None else np.zeros(0, bool)
            self.count_generated(feas)
            extra, extra_feas = self._after_level(ctx, level, children, feas, verdict)
            seed_part = seeds[:, : end + 1]
            frontier = np.concatenate([children, extra, seed_part])
            frontier_feas = np.concatenate([feas, extra_feas, np.ones(len(seed_part), bool)])
            if last:
                self._acc["generator_valid"] = int(feas.sum())
                self._acc["n_children"] = len(children)  # frontier[:n] are the generator's
        return frontier, frontier_feas

    def _pick_nodes(
        self, frontier: np.ndarray, feas: np.ndarray, n: int, repeat: bool
    ) -> list[np.ndarray]:
        """The ``n`` nodes to expand: feasible ones, spread out by farthest-point sampling.

        If nothing is feasible the tree goes on from the candidates anyway (their leaves will be
        infeasible and counted as such). On the last level, spare calls re-expand the same nodes
        (a sampling generator answers differently; the request seed differs per call).
        """
        if n <= 0 or len(frontier) == 0:
            return []
        pool = frontier[feas] if feas.any() else frontier
        idx = list(farthest_point(pool, min(n, len(pool))))
        if repeat and len(idx) < n:
            idx = [idx[i % len(idx)] for i in range(n)]
        return [pool[i] for i in idx]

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

Issue 12 added (docs/strategies.md): the root call asks whole-horizon forecasts, as many as fit
the output-token cap (kept as candidates; their first segments are the first level); a companion
slot beside the critic (random perturbations of the critic's size, ``critic/randcf.py``);
control-space exploration around the feasible candidates at the end, and re-timing (the paths of
the most distinct candidates driven with other speed profiles, ``_retime.py``); and an output that opens with
the generator's best-supported proposals (``selection.supported_cover``) before farthest-point
sampling fills the rest. The lead also holds the two best-supported root forecasts re-rooted over
± 2 σ of the estimate's heading and speed (the lead's fan, thinned at ε/2; docs/strategies.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import FeedbackExample, FeedbackMemory
from .base import UpdateContext, UpdateResult, controls_of
from .selection import farthest_point, supported_cover, thin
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
        draws: latent draws per critic head for the last level's children (their counterfactuals
            are output candidates); ``draws_inner`` for the earlier levels (frontier nodes only).
        temperature: scale of the critic's latent draws (1 = as trained).
        lead_radius: the radius of the generator's best-supported proposals that open the output,
            as a fraction of ε (:func:`~.selection.supported_cover`); ``lead_max``: at most this
            fraction of N of them. ``lead_max = 0``: no lead (farthest-point only).
        root_full: the root call asks whole-horizon trajectories (the generator's own forecasts,
            kept as candidates); their first segments are the tree's first level. ``root_k``: how
            many (default: as many as one answer holds under the output-token cap,
            :func:`~trace_forecast.propose.budget.k_cap_of`: under the proposer's own
            ``max_output_tokens`` where it has one, else 16384; at most N).
        explore: control-space samples around the feasible candidates at the end (latent offsets
            ~ N(0, σ²) over three segments, :func:`~trace_forecast.critic.randcf.perturb`, σ
            log-uniform over ``explore_sigma``: from a nudge to the whole control space), filtered
            by F; 0 (the default since the tree below replaced it): none. Not part of the critic
            slot: ``trace-randcf`` has them too.
        tree: samples of the segment-wise random tree exploration (:func:`~._tree_explore.tree_explore`):
            ``tree_levels`` segments, each level extending the ``tree_frontier`` most distinct
            feasible partial trajectories with constant controls uniform over the limits, from a
            ``tree_fan × tree_fan`` grid of start states over ± ``tree_span`` σ of the estimate's
            heading and speed (> 0; None, the default: the observation gate ``gate_sigmas``, i.e.
            every start the observations allow); the full-horizon survivors are candidates. 0: none.
            Not part of the critic slot either.
        retime: re-timings of feasible candidates: the same path driven with another speed
            profile (:func:`~._retime.retime`; three pieces of acceleration uniform over ± the
            target's ``max_accel_mps2``), from the ``retime_bases`` most distinct candidates
            (farthest-point), filtered by F; 0: none. Not part of the critic slot either.
        lead_fan: ``(headings, speeds)``: the ``lead_fan_top`` best-supported proposals are also
            re-rooted at a grid of start states over ± 2 σ of the estimate's heading and speed
            (:func:`~._model_based.start_fan`, the spread the model-based baselines use), the
            feasible ones joining the lead after their proposal: the likely manoeuvre under the
            estimate's own uncertainty. ``(1, 1)`` or ``lead_fan_top = 0``: none.
        companion: a second critic slot whose samples join the critic's for every child (``trace``
            pairs the learned critic with :class:`~trace_forecast.critic.randcf.RandomCounterfactuals`:
            the critic's samples cluster, the random ones of its size spread); None: the critic only.
        name: the strategy's name (default ``trace``, or ``trace-nocritic`` without a critic).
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
        draws: int = 1,
        draws_inner: int = 1,
        temperature: float = 1.0,
        lead_radius: float = 0.5,
        lead_max: float = 0.5,
        root_full: bool = True,
        root_k: int | None = None,
        explore: int = 0,
        explore_sigma: tuple[float, float] = (0.03, 1.0),
        tree: int = 4096,
        tree_levels: int = 3,
        tree_frontier: int = 64,
        tree_fan: int = 3,
        tree_span: float | None = None,
        lead_fan: tuple[int, int] = (7, 7),
        lead_fan_top: int = 2,
        retime: int = 2048,
        retime_bases: int = 128,
        companion: Any | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(world, proposer, depth=depth, k=k)
        self.critic = critic
        if critic is None:
            self.name = "trace-nocritic"
        if name is not None:
            self.name = name
        self.memory_per_kind = memory_per_kind
        if draws < 1 or draws_inner < 1:
            raise ValueError(f"draws must be >= 1, got {draws}, {draws_inner}")
        self.draws, self.draws_inner = int(draws), int(draws_inner)
        self.temperature = float(temperature)
        self.lead_radius, self.lead_max = float(lead_radius), float(lead_max)
        self.root_full = bool(root_full)
        self.root_k = root_k
        self.companion = companion
        self.explore = int(explore)
        self.explore_sigma = (float(explore_sigma[0]), float(explore_sigma[1]))
        self.tree, self.tree_levels = int(tree), int(tree_levels)
        self.tree_frontier, self.tree_fan = int(tree_frontier), int(tree_fan)
        if tree_span is not None and not float(tree_span) > 0.0:  # NaN too
            raise ValueError(
                f"tree_span must be > 0 [σ] or None (the observation gate), got {tree_span}"
            )
        self.tree_span = None if tree_span is None else float(tree_span)
        self.lead_fan = (int(lead_fan[0]), int(lead_fan[1]))
        self.lead_fan_top = int(lead_fan_top)
        self.retime, self.retime_bases = int(retime), int(retime_bases)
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

    def _horizon(self, sc: Any, level: int, steps: int) -> int:
        return int(sc.n_steps) if level == 0 and self.root_full else steps

    def _k(self, sc: Any, level: int, k: int) -> int:
        if level != 0 or not self.root_full:
            return k
        if self.root_k is not None:
            return int(self.root_k)
        from ..propose.budget import k_cap_of

        # Under this proposer's own output cap (a backend's max_output_tokens, else 16384).
        return min(int(sc.spec.evaluation.n_hypotheses), k_cap_of(self.proposer, sc.n_steps))

    def _keep_full(self, ctx: UpdateContext, children: np.ndarray, end: int) -> np.ndarray:
        # The root's whole-horizon answers are the generator's own forecasts: checked once,
        # the feasible ones kept as candidates; their first segments grow the tree.
        f = self.check(children, ctx.t0_s).feasible
        self.count_generated(f)
        # Counted twice in `generated` (whole, then the tree checks their first segments): said here.
        self._acc["extra"]["root_full"] = len(children)
        self._full = children[f]
        return children[:, : end + 1]

    def _explore(self, ctx: UpdateContext, base: np.ndarray) -> np.ndarray:
        """``explore`` samples around ``base (B, T, 4)`` (F-feasible), the ``tree`` exploration from
        the estimate (which needs no base: it runs where nothing proposed is feasible), then
        ``retime`` re-timings of ``base``'s most distinct members; the feasible ones returned."""
        from ..critic.randcf import draw, perturb

        out = base[:0]
        if self.explore > 0 and len(base):
            rng = np.random.default_rng([int(ctx.seed), int(ctx.update_index), 7])
            pick = rng.integers(0, len(base), self.explore)
            normals, cuts = draw(rng, self.explore)
            lo, hi = np.log(self.explore_sigma[0]), np.log(self.explore_sigma[1])
            normals *= np.exp(rng.uniform(lo, hi, self.explore))[:, None, None]  # σ per sample
            out = perturb(ctx.scenario, base[pick], 1, 1.0, normals, cuts)[:, 0]
            f = self.feasible(out, ctx.t0_s)
            self.count_generated(f)
            self._acc["extra"]["explore_checked"] = len(out)
            self._acc["extra"]["explored"] = int(f.sum())
            out = out[f]
        return np.concatenate([out, self._tree(ctx), self._retimed(ctx, base)])

    def _tree(self, ctx: UpdateContext) -> np.ndarray:
        """The F-feasible leaves of the random tree (:mod:`._tree_explore`) from the start fan."""
        sc = ctx.scenario
        if self.tree <= 0:
            return np.empty((0, sc.n_steps + 1, 4))
        from ._model_based import start_fan
        from ._tree_explore import tree_explore

        checked = [0, 0]  # partial trajectories judged, rejected

        def check(partial: np.ndarray) -> np.ndarray:
            f = self.feasible(partial, ctx.t0_s)
            self.count_generated(f)
            checked[0] += len(f)
            checked[1] += int((~f).sum())
            return f

        rng = np.random.default_rng([int(ctx.seed), int(ctx.update_index), 13])
        span = sc.spec.observation.gate_sigmas if self.tree_span is None else self.tree_span
        starts = start_fan(ctx, self.tree_fan, self.tree_fan, float(span))
        leaves = tree_explore(
            check, starts, sc.n_steps, sc.dt_s, sc.limits, rng, self.tree,
            self.tree_levels, self.tree_frontier,
        )  # fmt: skip
        self._acc["extra"]["tree_checked"], self._acc["extra"]["tree_rejected"] = checked
        self._acc["extra"]["tree_explored"] = len(leaves)
        return leaves

    def _retimed(self, ctx: UpdateContext, base: np.ndarray) -> np.ndarray:
        """``retime`` re-timings (:mod:`._retime`) of the ``retime_bases`` most distinct members of
        ``base (B, T, 4)`` (farthest-point: the candidates crowd where the tree braked, and
        drawing bases uniformly would re-time stops), the F-feasible ones returned."""
        if self.retime <= 0 or len(base) == 0:
            return base[:0]
        from ._retime import retime, speed_profiles

        sc = ctx.scenario
        rng = np.random.default_rng([int(ctx.seed), int(ctx.update_index), 11])
        bases = base[farthest_point(base, self.retime_bases)]
        pick = rng.integers(0, len(bases), self.retime)
        acc = speed_profiles(rng, self.retime, sc.n_steps, sc.limits.max_accel_mps2)
        out = retime(bases, acc, sc.dt_s, sc.limits, pick)
        f = self.feasible(out, ctx.t0_s)
        self.count_generated(f)
        self._acc["extra"]["retime_checked"] = len(out)
        self._acc["extra"]["retimed"] = int(f.sum())
        return out[f]

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        self._full = np.empty((0, ctx.scenario.n_steps + 1, 4))
        cands, feas = super()._forecast(ctx)
        n_tree = len(cands)
        cands = np.concatenate([cands, self._full])
        feas = np.concatenate([feas, np.ones(len(self._full), bool)])
        gen_idx = np.concatenate(
            [
                np.flatnonzero(feas[: int(self._acc.get("n_children", 0))]),
                n_tree + np.arange(len(self._full)),
            ]
        )
        ex = self._explore(ctx, cands[feas])
        cands = np.concatenate([cands, ex])
        feas = np.concatenate([feas, np.ones(len(ex), bool)])
        # The output opens with the generator's own best-supported full-horizon proposals (the
        # likely future: where its answers agree), then farthest-point sampling fills the rest
        # from everything feasible (the edge cases). Only the candidates are seen, never Γ*.
        n_out = int(ctx.scenario.spec.evaluation.n_hypotheses)
        gen = gen_idx
        eps = float(ctx.scenario.spec.evaluation.epsilon_m)
        n_lead = int(self.lead_max * n_out)
        if len(gen) and n_lead > 0:
            lead = gen[supported_cover(cands[gen], self.lead_radius * eps, n_lead)]
            # The fan grows from the generator's best-supported whole-horizon forecasts (the
            # root's answers): tree leaves that brake early cluster and would out-vote them.
            full = n_tree + np.arange(len(self._full))
            top = full[supported_cover(self._full, self.lead_radius * eps, self.lead_fan_top)]
            fan, owner = self._fan(ctx, cands[top])
            if len(fan):
                at = len(cands)
                cands = np.concatenate([cands, fan])
                feas = np.concatenate([feas, np.ones(len(fan), bool)])
                # The lead's first, each fanned forecast with its fan, then the rest of the lead.
                parts = [
                    np.concatenate([[top[i]], at + np.flatnonzero(owner == i)])
                    for i in range(len(top))
                ]
                rest = lead[~np.isin(lead, top)]
                lead = np.concatenate([rest[:1], *parts, rest[1:]]).astype(int)
                lead = lead[thin(cands[lead], self.lead_radius * eps, n_lead)]
            self._acc["lead"] = lead
            self._acc["extra"]["lead"] = len(lead)
        return cands, feas

    def _fan(self, ctx: UpdateContext, top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``top (L, T, 4)`` re-rooted at the start fan (their controls from each start state), the
        F-feasible ones ``(M, T, 4)`` and the index into ``top`` each came from ``(M,)``."""
        sc = ctx.scenario
        nh, nv = self.lead_fan
        if len(top) == 0 or nh * nv <= 1:
            return top[:0], np.zeros(0, int)
        from ..sim.kinematics import rollout
        from ._model_based import start_fan

        starts = start_fan(ctx, nh, nv)  # (S, 4), the estimate itself at the centre if odd
        centre = np.all(np.isclose(starts, self.initial_state(ctx)), axis=1)
        starts = starts[~centre]  # the proposal itself is already in the lead
        u = controls_of(top, sc.dt_s)
        out = rollout(
            np.tile(starts, (len(top), 1)), np.repeat(u, len(starts), axis=0), sc.dt_s, sc.limits
        )
        owner = np.repeat(np.arange(len(top)), len(starts))
        f = self.feasible(out, ctx.t0_s)
        self.count_generated(f)
        self._acc["extra"]["lead_fan_checked"] = len(out)
        return out[f], owner[f]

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
        last = children.shape[1] == ctx.scenario.n_steps + 1
        cf = self._counterfactuals(ctx, children, self.draws if last else self.draws_inner)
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

    def _counterfactuals(self, ctx: UpdateContext, parents: np.ndarray, draws: int) -> np.ndarray:
        """``(B, M, T, 4)`` from the critic slot (and the companion's, appended)."""
        out = self._slot(self.critic, ctx, parents, draws)
        if self.companion is not None:
            out = np.concatenate([out, self._slot(self.companion, ctx, parents, draws)], axis=1)
        return out

    def _slot(self, critic: Any, ctx: UpdateContext, parents: np.ndarray, draws: int) -> np.ndarray:
        """``draws`` latent draws per head where the critic takes them (one trunk pass), else the
        parents repeated (a critic seeded per row differs)."""
        args = (ctx.scenario, parents, ctx.t0_s, tuple(ctx.observations))
        if draws == 1 and self.temperature == 1.0:
            return np.asarray(critic.counterfactuals(*args), float)
        try:
            out = critic.counterfactuals(*args, draws=draws, temperature=self.temperature)
        except TypeError:  # a critic without the keywords (Critic protocol only)
            rep = np.repeat(parents, draws, axis=0)
            out = critic.counterfactuals(ctx.scenario, rep, *args[2:])
            out = np.asarray(out).reshape(len(parents), -1, *parents.shape[1:])
        return np.asarray(out, float)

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

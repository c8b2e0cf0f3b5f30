"""Guided iteration of thought (GIoT): the generator iterates without concluding, seeing its previous
answer each time, and gives its final set at the end (the paper's GIoT baseline, Sec. V-B).

With C calls per update, N outputs and ``k_cap`` trajectories per answer (as many as one answer
holds under the proposer's output-token cap, :func:`~trace_forecast.propose.budget.k_cap_of`), the final set takes the last
``F = ceil(N / k_cap)`` calls (at most C) and the first ``C − F`` calls are the guided,
non-concluding iterations:

* iteration ``i = 0 .. C−F−1`` asks ``k_cap`` trajectories and sees the previous iteration's
  answer as ``request.previous`` (none at ``i = 0``); its answer is not an output (that is what
  "without concluding" means);
* the final set is delivered over calls ``C−F .. C−1``: the first sees the last iteration's answer
  and concludes, each later one sees the part of the final set already given (``previous``,
  ``final_given``) and is asked the next ``min(k_cap, N − given)``; together they are the output.

Docs: docs/strategies.md (GIoT), with the token arithmetic. GIoT gets no world-model feedback in the
loop (that is TRACE's addition); its final set is checked by F like every method's.
"""

from __future__ import annotations

import math

import numpy as np

from ..propose.budget import k_cap_of
from .base import Strategy, UpdateContext, extend


def giot_plan(n_out: int, n_calls: int, k_cap: int) -> tuple[int, int]:
    """``(iterations, final_calls)``: the non-concluding iterations and the calls that deliver the
    final set of ``n_out`` at ``k_cap`` per answer, ``iterations + final_calls == n_calls``
    (the final set is cut to ``n_calls * k_cap`` if even every call cannot hold it)."""
    final = min(int(n_calls), max(1, math.ceil(int(n_out) / max(1, int(k_cap)))))
    return int(n_calls) - final, final


class GIoT(Strategy):
    """Guided iterations, then the final set over the last calls (strategy ``giot``)."""

    name = "giot"

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        sc = ctx.scenario
        n_out = int(sc.spec.evaluation.n_hypotheses)
        root = self.initial_state(ctx)
        k_cap = min(n_out, k_cap_of(self.proposer, sc.n_steps))
        n_iter, n_final = giot_plan(n_out, self.max_calls(sc), k_cap)
        self._acc["extra"].update(
            giot_iterations=n_iter, giot_final_calls=n_final, giot_k_cap=k_cap
        )

        def ask(i: int, k: int, previous: np.ndarray | None, given: int, final: bool):
            # One counted call through the base (budgets, seeds, usage), with GIoT's fields.
            return self._propose(
                ctx,
                node=root,
                k=k,
                horizon_steps=sc.n_steps,
                strategy="giot",
                round_index=i,
                previous=previous,
                final_n=n_out if final else 0,
                final_given=given,
            )

        previous = None
        for i in range(n_iter):
            got = ask(i, k_cap, previous, 0, False).trajectories
            # A failed call (empty answer) leaves the last answer standing as the one to refine.
            previous = got if len(got) else previous
        parts: list[np.ndarray] = []
        given = 0
        for j in range(n_final):
            k = min(k_cap, n_out - given)  # > 0: F calls hold N, and answers are cut to k
            # Once part of the final set is given, the next part sees it (to continue it, not
            # repeat it); until then the call concludes from the last iteration's answer.
            shown = np.concatenate(parts) if given else previous
            got = ask(n_iter + j, k, shown, given, True).trajectories[:k]
            if len(got):
                parts.append(got)
                given += len(got)
        final = np.concatenate(parts) if parts else np.zeros((0, sc.n_steps + 1, 4))
        cands = extend(root, final, sc.n_steps)
        f = self.check(cands, ctx.t0_s).feasible if len(cands) else np.zeros(0, bool)
        self.count_generated(f)
        self._acc["generator_valid"] = int(np.sum(f))
        return cands, f

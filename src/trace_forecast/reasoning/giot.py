"""Guided iteration of thought (GIoT): the generator iterates without concluding; only the last
iteration's answer is the output (the paper's GIoT baseline).

With a call budget of C per update, iterations ``round_index = 0 .. C-2`` are the guided,
non-concluding ones (their answers are not kept: that is what "without concluding" means), and
iteration ``C-1`` gives the final set of N trajectories. GIoT gets no world-model feedback in the
loop (that is TRACE's addition); its final set is checked by F like every method's.
"""

from __future__ import annotations

import numpy as np

from .base import Strategy, UpdateContext, extend


class GIoT(Strategy):
    """``max_calls`` iterations, final set at the last one (strategy ``giot``)."""

    name = "giot"

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        sc = ctx.scenario
        n_out = int(sc.spec.evaluation.n_hypotheses)
        root = self.initial_state(ctx)
        n_iter = self.max_calls(sc)
        prop = None
        for i in range(n_iter):
            prop = self._propose(
                ctx, node=root, k=n_out, horizon_steps=sc.n_steps, strategy="giot", round_index=i
            )
        cands = extend(root, prop.trajectories, sc.n_steps)
        f = self.check(cands, ctx.t0_s).feasible if len(cands) else np.zeros(0, bool)
        self.count_generated(f)
        self._acc["generator_valid"] = int(np.sum(f))
        return cands, f

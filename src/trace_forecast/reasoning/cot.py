"""Chain-of-thought (CoT): one generator call, one full-horizon trajectory (the paper's baseline).

One trajectory, the smallest request there is (31 waypoints: ~930 output tokens; docs/strategies.md).
"""

from __future__ import annotations

import numpy as np

from .base import Strategy, UpdateContext, extend


class CoT(Strategy):
    """Asks the generator once for a single trajectory over the whole horizon (strategy ``cot``)."""

    name = "cot"

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        sc = ctx.scenario
        root = self.initial_state(ctx)
        prop = self._propose(
            ctx, node=root, k=1, horizon_steps=sc.n_steps, strategy="cot", round_index=0
        )
        cands = extend(root, prop.trajectories[:1], sc.n_steps)
        f = self.check(cands, ctx.t0_s).feasible if len(cands) else np.zeros(0, bool)
        self.count_generated(f)
        self._acc["generator_valid"] = int(np.sum(f))
        return cands, f

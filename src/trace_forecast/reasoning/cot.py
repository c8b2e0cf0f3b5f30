"""Chain-of-thought (CoT): one generator call, one full-horizon trajectory (the paper's baseline).

The one call asks ``min(1, k_cap)`` trajectories, ``k_cap`` being what one answer holds under the
proposer's output-token cap (:func:`~trace_forecast.reasoning.giot.k_cap_of`; at least 1, so the
request is always 1): a VLM cannot write more in one answer, and the paper's CoT predicts a single
trajectory. Its largest request: 1 x 31 waypoints, ~930 output tokens with the rationale and
headroom (docs/strategies.md, CoT).
"""

from __future__ import annotations

import numpy as np

from .base import Strategy, UpdateContext, extend
from .giot import k_cap_of


class CoT(Strategy):
    """Asks the generator once for a single trajectory over the whole horizon (strategy ``cot``)."""

    name = "cot"

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        sc = ctx.scenario
        root = self.initial_state(ctx)
        k = min(1, k_cap_of(self.proposer, sc.n_steps))
        prop = self._propose(
            ctx, node=root, k=k, horizon_steps=sc.n_steps, strategy="cot", round_index=0
        )
        cands = extend(root, prop.trajectories[:1], sc.n_steps)
        f = self.check(cands, ctx.t0_s).feasible if len(cands) else np.zeros(0, bool)
        self.count_generated(f)
        self._acc["generator_valid"] = int(np.sum(f))
        return cands, f

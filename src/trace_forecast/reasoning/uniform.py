"""Uniform control sampler filtered by the world model (``uniform``).

Samples ``oversample × N`` piecewise-constant control sequences (``segments`` pieces; acceleration
and curvature uniform over the full limits) from start states drawn inside the estimate's
uncertainty, integrates them with the kinematic model and lets F filter them; selection cuts to N.
Deterministic given the update's seed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.kinematics import rollout
from ._model_based import ModelBased
from .base import UpdateContext


class UniformSampler(ModelBased):
    name = "uniform"

    def __init__(
        self, world: Any, proposer: Any = None, oversample: int = 8, segments: int = 5
    ) -> None:
        super().__init__(world)
        self.oversample = oversample
        self.segments = segments

    def _candidates(self, ctx: UpdateContext) -> np.ndarray:
        sc = ctx.scenario
        lim = sc.limits
        m = int(sc.spec.evaluation.n_hypotheses) * self.oversample
        rng = np.random.default_rng(ctx.seed)
        e = ctx.estimate
        s = np.repeat(np.asarray(e.state, float)[None], m, axis=0)
        s[:, 2] += rng.normal(0, e.heading_sigma_rad, m)
        s[:, 3] = np.clip(
            s[:, 3] + rng.normal(0, e.speed_sigma_mps, m), lim.min_speed_mps, lim.max_speed_mps
        )
        seg = rng.uniform(0, 1, (m, self.segments, 2))
        seg[..., 0] = -lim.max_decel_mps2 + seg[..., 0] * (lim.max_accel_mps2 + lim.max_decel_mps2)
        seg[..., 1] = (2 * seg[..., 1] - 1) * lim.max_curvature_1pm
        per = np.array_split(np.arange(sc.n_steps), self.segments)
        piece = np.concatenate([np.full(len(p), i) for i, p in enumerate(per)])
        return rollout(s, seg[:, piece], sc.dt_s, lim)

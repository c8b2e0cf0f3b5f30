"""Constant turn rate and velocity (ctrv): a small fan of constant turn rates around the estimate.

Yaw rates span ± half the target's maximum yaw rate (the estimate carries no yaw rate of its own, so
the fan is centred on 0), crossed with a few speeds over ± 2 σ of the speed estimate; the curvature
of each arc is ``yaw_rate / speed`` (clipped to the limits by the kinematic model).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.kinematics import rollout
from ._model_based import ModelBased, start_fan
from .base import UpdateContext

_N_SPEEDS = 4


class CTRV(ModelBased):
    name = "ctrv"

    def __init__(self, world: Any, proposer: Any = None, fan_fraction: float = 0.5) -> None:
        super().__init__(world)
        self.fan_fraction = fan_fraction

    def _candidates(self, ctx: UpdateContext) -> np.ndarray:
        sc = ctx.scenario
        n = int(sc.spec.evaluation.n_hypotheses)
        starts = start_fan(ctx, 1, _N_SPEEDS)
        n_rates = max(1, -(-n // len(starts)))
        rates = np.linspace(-1, 1, n_rates) * self.fan_fraction * sc.limits.max_yaw_rate_radps
        s = np.repeat(starts, n_rates, axis=0)
        w = np.tile(rates, len(starts))
        kappa = w / np.maximum(s[:, 3], 1e-3)
        u = np.zeros((len(s), sc.n_steps, 2))
        u[:, :, 1] = kappa[:, None]
        return rollout(s, u, sc.dt_s, sc.limits)

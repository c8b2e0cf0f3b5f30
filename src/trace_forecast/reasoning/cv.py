"""Constant velocity (cv): straight lines at constant speed from the estimate.

One straight line is the classical baseline; at the shared output budget N we spread N of them over
the estimate's own uncertainty (heading × speed grid of ± 2 σ), which is what a tracker would do.
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.kinematics import rollout
from ._model_based import ModelBased, start_fan
from .base import UpdateContext


class ConstantVelocity(ModelBased):
    name = "cv"

    def _candidates(self, ctx: UpdateContext) -> np.ndarray:
        sc = ctx.scenario
        n = int(sc.spec.evaluation.n_hypotheses)
        nh = max(1, math.ceil(math.sqrt(n)))
        starts = start_fan(ctx, nh, max(1, math.ceil(n / nh)))
        u = np.zeros((len(starts), sc.n_steps, 2))
        return rollout(starts, u, sc.dt_s, sc.limits)

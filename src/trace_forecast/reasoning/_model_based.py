"""Shared pieces of the model-based baselines (no generator calls)."""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import numpy as np

from .base import Strategy, UpdateContext


def start_fan(
    ctx: UpdateContext, n_heading: int, n_speed: int, span_sigmas: float = 2.0
) -> np.ndarray:
    """Start states ``(n_heading * n_speed, 4)`` on a grid of ± ``span_sigmas`` σ around the estimate
    in heading and speed (position at the estimate); speeds clipped to the limits."""
    e = ctx.estimate
    lim = ctx.scenario.limits
    x, y, h, v = np.asarray(e.state, float)
    dh = (
        np.linspace(-1, 1, n_heading) * span_sigmas * e.heading_sigma_rad
        if n_heading > 1
        else [0.0]
    )
    dv = np.linspace(-1, 1, n_speed) * span_sigmas * e.speed_sigma_mps if n_speed > 1 else [0.0]
    H, V = np.meshgrid(h + np.asarray(dh), v + np.asarray(dv), indexing="ij")
    V = np.clip(V, lim.min_speed_mps, lim.max_speed_mps)
    n = H.size
    return np.stack([np.full(n, x), np.full(n, y), H.ravel(), V.ravel()], axis=1)


class ModelBased(Strategy):
    """Base of cv / ctrv / uniform: the candidates are checked here, so generator_valid counts them."""

    uses_generator = False

    def __init__(self, world: Any, proposer: Any = None) -> None:
        super().__init__(world, None)

    @abstractmethod
    def _candidates(self, ctx: UpdateContext) -> np.ndarray: ...

    def _forecast(self, ctx: UpdateContext) -> tuple[np.ndarray, np.ndarray]:
        cands = self._candidates(ctx)
        f = self.check(cands, ctx.t0_s).feasible
        self.count_generated(f)
        self._acc["generator_valid"] = int(f.sum())
        return cands, f

"""Segment-wise random tree exploration: TRACE's search for the feasible futures nothing proposed.

The horizon is cut into ``levels`` segments. From the start states, every level draws ``samples /
levels`` one-segment extensions of the frontier (a parent drawn uniformly from it; acceleration
uniform over ``[-max_decel, max_accel]``, curvature uniform over ``± κmax(v)``, held over the
segment), and F judges each partial trajectory so far. Only the feasible ones survive, and the
next frontier is the ``frontier`` most distinct of them (farthest-point sampling on the
max-waypoint distance). The full-horizon survivors of the last level are the result.

Why a tree and not whole-horizon samples: a future that is rare in control space can be common
level by level. In T2, a turn in the channel is legal only if it is finished before the boat
crosses the centre line (Rule 9), so 0.1 % of whole-horizon samples that reach the far side are
feasible. The tree drops the ones that cross too early after the first segment and spends the
rest of its samples on the turns that survived (docs/strategies.md, item 7).

``κmax(v) = min(1 / r_min, ω_max / v)`` is the tightest legal curvature at the segment's start
speed, so a sample is as likely to turn gently as hard at any speed. A uniform draw over
``± 1 / r_min`` would be clipped to the yaw-rate limit on most cars. The rollout clips as for
every method.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import pairwise
from typing import Any

import numpy as np

from ..sim.kinematics import rollout_compiled as rollout
from .selection import farthest_point


def segment_bounds(n_steps: int, levels: int) -> np.ndarray:
    """Waypoint indices ``(levels + 1,)`` that cut ``n_steps`` steps into ``levels`` segments."""
    if levels < 1 or levels > n_steps:
        raise ValueError(f"levels must be in 1..{n_steps}, got {levels}")
    return np.linspace(0, n_steps, levels + 1).round().astype(int)


def tree_explore(
    check: Callable[[np.ndarray], np.ndarray],
    starts: np.ndarray,
    n_steps: int,
    dt_s: float,
    limits: Any,
    rng: np.random.Generator,
    samples: int,
    levels: int = 3,
    frontier: int = 64,
) -> np.ndarray:
    """The F-feasible full-horizon trajectories ``(M, n_steps + 1, 4)`` of the tree from ``starts
    (S, 4)`` (``[x, y, heading, speed]``, [m], [rad], [m/s]).

    ``check(partial (B, t, 4)) -> feasible (B,) bool`` judges every partial trajectory once;
    ``samples`` extensions in all, ``samples // levels`` per level (at least one); each level's
    frontier holds at most ``frontier`` survivors. Empty where a level keeps nothing.
    """
    bounds = segment_bounds(n_steps, levels)
    per = max(1, int(samples) // levels)
    front = np.asarray(starts, dtype=float)[:, None, :]
    for a, b in pairwise(bounds):
        if len(front) > frontier:
            front = front[farthest_point(front, frontier)]
        parents = front[rng.integers(0, len(front), per)]
        s0 = parents[:, -1]
        accel = rng.uniform(-limits.max_decel_mps2, limits.max_accel_mps2, per)
        kmax = np.minimum(
            limits.max_curvature_1pm, limits.max_yaw_rate_radps / np.maximum(s0[:, 3], 1e-3)
        )
        kappa = rng.uniform(-1.0, 1.0, per) * kmax
        u = np.repeat(np.stack([accel, kappa], axis=-1)[:, None, :], b - a, axis=1)
        seg = rollout(s0, u, dt_s, limits)
        partial = np.concatenate([parents, seg[:, 1:]], axis=1)
        front = partial[np.asarray(check(partial), bool)]
        if len(front) == 0:
            return np.empty((0, n_steps + 1, 4))
    return front

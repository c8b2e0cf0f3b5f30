"""The observer's state estimate ŝ(t) from sparse noisy observations (docs/decisions.md).

Position = the latest observation; heading and speed = the finite difference of the last two
observations, with 1-sigma uncertainties propagated from the isotropic position noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..core import Observation, StateEstimate
from ..errors import TrajectoryError


def estimate_state(
    observations: Sequence[Observation],
    t_s: float | None = None,
    *,
    min_speed_mps: float | None = None,
    max_speed_mps: float | None = None,
) -> StateEstimate:
    """ŝ at the latest observation at or before ``t_s`` (all of them when ``t_s`` is None).

    Args:
        observations: the history Ω, in time order.
        t_s: only observations with ``t_s' <= t_s`` (+1e-9) are used [s].
        min_speed_mps, max_speed_mps: if given, the speed estimate is clipped into this range
            (a finite difference of noisy positions can exceed what the target can do).

    Returns:
        A :class:`StateEstimate` at the latest observation's time. Heading sigma is capped at pi.

    Raises:
        TrajectoryError: fewer than two usable observations (a velocity needs two).
    """
    obs = [o for o in observations if t_s is None or o.t_s <= t_s + 1e-9]
    if len(obs) < 2:
        raise TrajectoryError(
            f"a state estimate needs at least two observations up to t={t_s}, got {len(obs)}; "
            "estimate at a measurement update (M1 is the second received observation)"
        )
    a, b = obs[-2], obs[-1]
    tau = b.t_s - a.t_s
    if tau <= 0:
        raise TrajectoryError(f"observations must have increasing times, got {a.t_s} then {b.t_s}")
    d = np.subtract(b.xy, a.xy)
    dist = float(np.hypot(*d))
    speed = dist / tau
    if min_speed_mps is not None or max_speed_mps is not None:
        speed = float(np.clip(speed, min_speed_mps or 0.0, max_speed_mps or np.inf))
    # The difference of two independent isotropic errors has std sqrt(sa² + sb²) per axis; its
    # along-track part moves the speed, its cross-track part turns the heading by ~ err / dist.
    sd = math.hypot(a.sigma_m, b.sigma_m)
    heading_sigma = math.pi if dist <= 1e-9 else min(math.pi, sd / dist)
    return StateEstimate(
        t_s=b.t_s,
        state=np.array([b.xy[0], b.xy[1], math.atan2(d[1], d[0]), speed]),
        position_sigma_m=b.sigma_m,
        heading_sigma_rad=heading_sigma,
        speed_sigma_mps=sd / tau,
    )

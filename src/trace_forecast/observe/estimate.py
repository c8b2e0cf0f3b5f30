"""The observer's state estimate ŝ(t) from sparse noisy observations (docs/decisions.md).

Position = the latest observation; heading and speed = the finite difference of the last two
observations, with 1-sigma uncertainties propagated from the isotropic position noise.

:func:`legal_start` is the start every method gets (docs/protocol.md, "The start"): the estimate
moved to the nearest legal position inside the observation gate; Γ*'s roots are taken from the same
positions (:func:`legal_offsets`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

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


def gate_offsets(estimate: StateEstimate, gate_sigmas: float) -> np.ndarray:
    """``(K, 2)`` position offsets [m] on a ``0.5 σ`` grid inside the observation gate
    (``|offset| <= gate_sigmas · σ``), nearest first (then by angle); ``(0, 0)`` first."""
    sigma = float(estimate.position_sigma_m)
    if sigma <= 0:
        return np.zeros((1, 2))
    g = np.arange(-gate_sigmas, gate_sigmas + 1e-9, 0.5) * sigma
    dx, dy = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    r = np.hypot(dx, dy)
    inside = r <= gate_sigmas * sigma + 1e-12
    dx, dy, r = dx[inside], dy[inside], r[inside]
    order = np.lexsort((np.arctan2(dy, dx), np.round(r, 9)))
    return np.c_[dx[order], dy[order]]


def legal_offsets(
    scenario: Any, estimate: StateEstimate, world: Any = None, offsets: np.ndarray | None = None
) -> np.ndarray:
    """``(K, 2)`` the position offsets [m] (default :func:`gate_offsets`, nearest first) at which
    the estimated state (heading and speed unchanged) is legal at its first waypoint, in the
    order given; ``(0, 2)`` where none is.

    "Legal at its first waypoint": the world model does not reject a one-step constant-velocity
    continuation at waypoint 0 (footprint on the navigable area and off obstacles, not in a
    restricted zone, not against a lane, clear of the observer, ...). A violation that only the
    step after can show is not a reason to move: the state itself is what is judged.
    """
    gate = float(scenario.spec.observation.gate_sigmas)
    off = gate_offsets(estimate, gate) if offsets is None else np.asarray(offsets, float)
    if world is None:
        from ..evaluate.groundtruth import default_world  # lazily: builds the world model

        world = default_world(scenario)
    x, y, h, v = (float(c) for c in np.asarray(estimate.state, dtype=float)[:4])
    step = v * float(scenario.dt_s) * np.array([math.cos(h), math.sin(h)])
    p0 = np.array([x, y]) + off
    batch = np.zeros((len(off), 2, 4))
    batch[:, 0, :2], batch[:, 1, :2] = p0, p0 + step
    batch[..., 2], batch[..., 3] = h, v
    t0 = float(estimate.t_s)
    # check() is the world contract of the bench's toolkit; ground_truth's custom worlds may
    # offer feasible_mask() only.
    if hasattr(world, "check"):
        first = world.check(batch, t0).first_violation_step
    else:
        first = world.feasible_mask(batch, t0)[1]
    return off[np.asarray(first) != 0]


def legal_start(scenario: Any, estimate: StateEstimate, world: Any = None) -> StateEstimate:
    """The start every method is given: ŝ(t) moved to the nearest legal position inside the
    observation gate (:func:`legal_offsets`, the same positions Γ*'s roots are taken from), with
    its heading, speed and sigmas unchanged. Unchanged where ŝ(t) is legal already, and where no
    position in the gate is (nothing legal to move to; the world model then says why)."""
    off = legal_offsets(scenario, estimate, world)
    if len(off) == 0 or (off[0] == 0.0).all():
        return estimate
    st = np.asarray(estimate.state, dtype=float).copy()
    st[:2] += off[0]
    return replace(estimate, state=st)

"""Sketched waypoints → states the world model can judge: follow the sketch with the arc model.

Why not just ``derive_states``: the world model checks 4-column trajectories exactly (the chord
of every step within 0.01 rad of ``h_k + dh/2``, arc speed within 1 % of ``(v_k + v_{k+1}) / 2``),
and a continuation is joined to its node, whose heading is given. Waypoints a model writes down
with 0.1 m precision never meet that: of 124 feasible rollouts on T3 rounded to 0.1 m, none
passed after ``derive_states`` + pinning (kin.heading, kin.curvature, kin.yaw_rate), so every VLM
answer would be rejected for rounding alone (measured with the script in docs/vlm.md).

So the sketch is *followed*: from the node's state, each step is one arc of the kinematic model
(:func:`trace_forecast.kinematics.step`) steering by pure pursuit toward the sketch point ``lookahead_steps``
ahead, with acceleration toward the sketch's own speed at the next waypoint plus half the
along-track lag behind the current sketch point per step. Two followers run:

* with the target's true limits: if it stays within ``follow_tol_m`` of every sketch point (by
  default half a body length), the sketch was realisable and this is the result (feasible
  kinematically by construction; map, rules and observations are still for F to judge);
* otherwise the sketch asked for more than the vehicle can do, and the result is the follower
  with no limits, which keeps to the sketch, so that F rejects it with the kinematic reason
  (kin.curvature, kin.accel, ...) and that reason reaches the feedback memory.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import arc_step, derive_states, wrap_angle
from ..scenario.scenario import Limits

LOOKAHEAD_STEPS = 3  # measured: 2 zig-zags on rounding noise, 4 cuts corners more (docs/vlm.md)
LAG_GAIN = 0.5  # fraction of the along-track lag made up per step (0.3 and 0 measured worse)
_NO_LIMITS = Limits(
    max_speed_mps=1e9,
    min_speed_mps=0.0,
    max_accel_mps2=1e9,
    max_decel_mps2=1e9,
    min_turn_radius_m=1e-9,
    max_yaw_rate_radps=1e9,
)


def follow(
    xy: np.ndarray, start: np.ndarray, dt_s: float, limits: Limits, lookahead_steps: int
) -> np.ndarray:
    """Pure-pursuit follower: ``xy (K, T, 2)`` sketch [m], ``start (4,)`` → ``(K, T, 4)`` states."""
    K, T = xy.shape[:2]
    v_ref = derive_states(xy, dt_s)[..., 3]
    out = np.empty((K, T, 4))
    out[:, 0] = start
    for k in range(T - 1):  # loop over time only; vectorised over the K trajectories
        s = out[:, k]
        d = xy[:, min(k + lookahead_steps, T - 1)] - s[:, :2]
        dist = np.linalg.norm(d, axis=1)
        alpha = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - s[:, 2])
        # Curvature of the arc through the lookahead point; none when already on it.
        kappa = np.where(dist > 1e-6, 2.0 * np.sin(alpha) / np.maximum(dist, 1e-6), 0.0)
        # Speed: the sketch's own speed, plus a correction of the along-track lag behind the
        # sketch point (without it, clipped noise accumulates into metres of lag).
        e = xy[:, k] - s[:, :2]
        lag = e[:, 0] * np.cos(s[:, 2]) + e[:, 1] * np.sin(s[:, 2])
        accel = (v_ref[:, k + 1] + LAG_GAIN * lag / dt_s - s[:, 3]) / dt_s
        out[:, k + 1] = arc_step(s, accel, kappa, dt_s, limits)
    return out


def realise(
    xy: np.ndarray,
    start: np.ndarray,
    dt_s: float,
    limits: Limits,
    follow_tol_m: float,
    lookahead_steps: int = LOOKAHEAD_STEPS,
) -> tuple[np.ndarray, np.ndarray]:
    """States for sketches ``xy (K, T, 2)`` from ``start (4,)``; see the module docstring.

    Returns:
        ``(K, T, 4)`` states with row 0 = ``start``, and ``(K,)`` bool: True where the sketch was
        realisable within ``follow_tol_m`` under ``limits``.
    """
    xy = np.asarray(xy, dtype=float)
    start = np.asarray(start, dtype=float)
    bounded = follow(xy, start, dt_s, limits, lookahead_steps)
    dev = np.linalg.norm(bounded[..., :2] - xy, axis=-1).max(axis=1)
    ok = dev <= follow_tol_m
    if ok.all():
        return bounded, ok
    free = follow(xy[~ok], start, dt_s, _NO_LIMITS, lookahead_steps)
    out = bounded.copy()
    out[~ok] = free
    return out, ok

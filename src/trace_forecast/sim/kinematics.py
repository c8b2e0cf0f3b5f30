"""The one kinematic model: constant acceleration and constant curvature over each step.

Every part of trace-forecast that makes trajectories (simulator, ground-truth lattice, offline
proposer, model-based baselines, critic data) integrates with :func:`rollout`, and the world model's
kinematic check is its exact inverse (docs/protocol.md, "Kinematic model"):

* speed ``v`` changes linearly within a step with acceleration ``a`` [m/s²]; the acceleration is
  clipped so that ``v`` stays in ``[min_speed, max_speed]`` at the end of the step;
* the path is an arc of constant curvature ``kappa`` [1/m] (a straight line when 0), so the heading
  changes by ``kappa * s`` over the step's arc length ``s = (v0 + v1) / 2 * dt``.
"""

from __future__ import annotations

import numpy as np

from ..scenario.scenario import Limits


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def arc_step(
    state: np.ndarray,
    accel_mps2: np.ndarray,
    curvature_1pm: np.ndarray,
    dt_s: float,
    limits: Limits,
) -> np.ndarray:
    """One step for a batch: ``state (B, 4)`` [x, y, heading, speed] → next ``(B, 4)``."""
    x, y, h, v0 = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
    a = np.clip(
        accel_mps2,
        np.maximum(-limits.max_decel_mps2, (limits.min_speed_mps - v0) / dt_s),
        np.minimum(limits.max_accel_mps2, (limits.max_speed_mps - v0) / dt_s),
    )
    v1 = v0 + a * dt_s
    s = 0.5 * (v0 + v1) * dt_s
    k = np.clip(curvature_1pm, -limits.max_curvature_1pm, limits.max_curvature_1pm)
    # Yaw-rate limit: |kappa| * mean speed <= max yaw rate.
    vmean = np.maximum(0.5 * (v0 + v1), 1e-9)
    k = np.clip(k, -limits.max_yaw_rate_radps / vmean, limits.max_yaw_rate_radps / vmean)
    dh = k * s
    small = np.abs(dh) < 1e-9
    ksafe = np.where(small, 1.0, k)
    dx = np.where(small, s * np.cos(h + 0.5 * dh), (np.sin(h + dh) - np.sin(h)) / ksafe)
    dy = np.where(small, s * np.sin(h + 0.5 * dh), (np.cos(h) - np.cos(h + dh)) / ksafe)
    return np.stack([x + dx, y + dy, wrap_angle(h + dh), v1], axis=1)


def _check_rollout_args(initial: np.ndarray, controls: np.ndarray) -> None:
    if initial.ndim != 2 or initial.shape[1] != 4:
        raise ValueError(f"initial must be (B, 4), got {initial.shape}")
    if controls.ndim != 3 or controls.shape[2] != 2 or controls.shape[0] != initial.shape[0]:
        raise ValueError(
            f"controls must be (B, T, 2) with B={initial.shape[0]}, got {controls.shape}"
        )


def rollout(initial: np.ndarray, controls: np.ndarray, dt_s: float, limits: Limits) -> np.ndarray:
    """Integrate controls from initial states.

    Args:
        initial: ``(B, 4)`` [x m, y m, heading rad, speed m/s].
        controls: ``(B, T, 2)`` [acceleration m/s², curvature 1/m] per step.
        dt_s: step [s].
        limits: the agent's limits; controls are clipped to them (see module docstring).

    Returns:
        ``(B, T + 1, 4)`` states, the initial state first.
    """
    initial = np.asarray(initial, dtype=float)
    controls = np.asarray(controls, dtype=float)
    _check_rollout_args(initial, controls)
    out = np.empty((initial.shape[0], controls.shape[1] + 1, 4))
    out[:, 0] = initial
    for k in range(controls.shape[1]):  # loop over time only; vectorised over the batch
        out[:, k + 1] = arc_step(out[:, k], controls[:, k, 0], controls[:, k, 1], dt_s, limits)
    return out


def rollout_compiled(
    initial: np.ndarray, controls: np.ndarray, dt_s: float, limits: Limits
) -> np.ndarray:
    """:func:`rollout` compiled with numba (same model, same results to 1e-12): for large batches
    on hot paths. The first call in a fresh environment compiles (cached on disk after)."""
    from ._kernels import roll_controls

    initial = np.ascontiguousarray(initial, dtype=float)
    controls = np.ascontiguousarray(controls, dtype=float)
    _check_rollout_args(initial, controls)
    return roll_controls(
        initial,
        controls,
        float(dt_s),
        limits.min_speed_mps,
        limits.max_speed_mps,
        limits.max_accel_mps2,
        limits.max_decel_mps2,
        limits.max_curvature_1pm,
        limits.max_yaw_rate_radps,
    )


def derive_states(xy: np.ndarray, dt_s: float) -> np.ndarray:
    """Heading and speed from positions alone: ``(B, T, 2)`` → ``(B, T, 4)``.

    Inverse of the arc model for positions: the heading at an interior waypoint bisects the two
    chords beside it (exact on a circle); speed is the mean of the adjacent step speeds.
    """
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 3 or xy.shape[2] != 2 or xy.shape[1] < 2:
        raise ValueError(f"positions must be (B, T>=2, 2), got {xy.shape}")
    d = np.diff(xy, axis=1)
    chord = np.linalg.norm(d, axis=2)
    cdir = np.arctan2(d[..., 1], d[..., 0])
    B, T = xy.shape[:2]
    h = np.empty((B, T))
    if T > 2:
        turn = wrap_angle(cdir[:, 1:] - cdir[:, :-1])
        h[:, 1:-1] = cdir[:, :-1] + 0.5 * turn
        h[:, 0] = cdir[:, 0] - 0.5 * turn[:, 0]
        h[:, -1] = cdir[:, -1] + 0.5 * turn[:, -1]
    else:
        h[:] = cdir[:, :1]
    step_v = chord / dt_s
    v = np.empty((B, T))
    v[:, 0] = step_v[:, 0]
    v[:, -1] = step_v[:, -1]
    if T > 2:
        v[:, 1:-1] = 0.5 * (step_v[:, :-1] + step_v[:, 1:])
    return np.concatenate([xy, wrap_angle(h)[..., None], v[..., None]], axis=2)

"""The one kinematic model: constant acceleration and constant curvature over each step.

Every part of trace-forecast that makes trajectories (simulator, ground-truth lattice, offline
proposer, VLM sketch follower, model-based baselines, TRACE's re-rooted seeds, critic data)
integrates with :func:`step` / :func:`rollout`, and everything that needs the controls back from
states uses :func:`invert`; the world model's kinematic check is the same inverse
(docs/protocol.md, "Kinematic model"):

* speed ``v`` changes linearly within a step with acceleration ``a`` [m/s²]; the acceleration is
  clipped so that ``v`` stays in ``[min_speed, max_speed]`` at the end of the step;
* the path is an arc of constant curvature ``kappa`` [1/m] (a straight line when 0), so the heading
  changes by ``kappa * s`` over the step's arc length ``s = (v0 + v1) / 2 * dt``.

Shapes: states ``(..., 4)`` [x m, y m, heading rad, speed m/s]; controls ``(..., 2)``
[acceleration m/s², curvature 1/m], one per step. This module is numpy only (no numba on the
core import path); :func:`rollout_compiled` loads the numba twin (:mod:`.sim._kernels`) lazily.
"""

from __future__ import annotations

import numpy as np

from .scenario.scenario import Limits

# The one inversion tolerance: a step whose arc length is below this [m] (1 µm) carries no
# measurable heading change (a heading difference over it is float noise), so its curvature is
# reported as 0 [1/m] rather than noise / s.
MIN_ARC_M = 1e-6
# Below this heading change per step [rad] the arc is integrated as a chord along the mean
# heading (the exact formula divides by the curvature): the two agree to ~1e-18 m there.
_SMALL_TURN_RAD = 1e-9
# Floor of the mean speed [m/s] in the yaw-rate clip, so a standstill does not divide by zero.
_MIN_MEAN_SPEED_MPS = 1e-9


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped to [-pi, pi) [rad]: ``(a + pi) mod 2 pi - pi``.

    The same formula as the numba twin ``sim._kernels.wrap`` (bit for bit, tested). The world
    model's kernel (``world/kernels.py``, ``_wrap``) returns an angle already in range unchanged
    instead, which differs from this formula by at most 2.2e-16 rad for small angles (the formula
    rounds ``(a + pi) - pi``); the two are kept apart so neither F's verdicts nor any rolled-out
    trajectory moves by that rounding.
    """
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


wrap_angle = wrap  # the historical name (sim.kinematics.wrap_angle)


def clip_controls(
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    curvature_1pm: np.ndarray,
    dt_s: float,
    limits: Limits,
) -> tuple[np.ndarray, np.ndarray]:
    """The controls :func:`step` actually applies from speed ``speed_mps`` [m/s]:
    ``(accel [m/s²], curvature [1/m])`` clipped to the acceleration limits, the speed bounds at
    the end of the step, the tightest turn and the yaw rate at the step's mean speed."""
    v0 = speed_mps
    a = np.clip(
        accel_mps2,
        np.maximum(-limits.max_decel_mps2, (limits.min_speed_mps - v0) / dt_s),
        np.minimum(limits.max_accel_mps2, (limits.max_speed_mps - v0) / dt_s),
    )
    v1 = v0 + a * dt_s
    k = np.clip(curvature_1pm, -limits.max_curvature_1pm, limits.max_curvature_1pm)
    # Yaw-rate limit: |kappa| * mean speed <= max yaw rate.
    vmean = np.maximum(0.5 * (v0 + v1), _MIN_MEAN_SPEED_MPS)
    k = np.clip(k, -limits.max_yaw_rate_radps / vmean, limits.max_yaw_rate_radps / vmean)
    return a, k


def step(
    state: np.ndarray,
    accel_mps2: np.ndarray,
    curvature_1pm: np.ndarray,
    dt_s: float,
    limits: Limits,
) -> np.ndarray:
    """One step for a batch: ``state (B, 4)`` [x, y, heading, speed] → next ``(B, 4)``.

    The limits' fields may be ``(B,)`` arrays (per-member limits broadcast over the batch)."""
    x, y, h, v0 = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
    a, k = clip_controls(v0, accel_mps2, curvature_1pm, dt_s, limits)
    v1 = v0 + a * dt_s
    s = 0.5 * (v0 + v1) * dt_s
    dh = k * s
    small = np.abs(dh) < _SMALL_TURN_RAD
    ksafe = np.where(small, 1.0, k)
    dx = np.where(small, s * np.cos(h + 0.5 * dh), (np.sin(h + dh) - np.sin(h)) / ksafe)
    dy = np.where(small, s * np.sin(h + 0.5 * dh), (np.cos(h) - np.cos(h + dh)) / ksafe)
    return np.stack([x + dx, y + dy, wrap(h + dh), v1], axis=1)


arc_step = step  # the historical name (sim.kinematics.arc_step)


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
        limits: the agent's limits; controls are clipped to them (:func:`clip_controls`).

    Returns:
        ``(B, T + 1, 4)`` states, the initial state first.
    """
    initial = np.asarray(initial, dtype=float)
    controls = np.asarray(controls, dtype=float)
    _check_rollout_args(initial, controls)
    out = np.empty((initial.shape[0], controls.shape[1] + 1, 4))
    out[:, 0] = initial
    for k in range(controls.shape[1]):  # loop over time only; vectorised over the batch
        out[:, k + 1] = step(out[:, k], controls[:, k, 0], controls[:, k, 1], dt_s, limits)
    return out


def rollout_compiled(
    initial: np.ndarray, controls: np.ndarray, dt_s: float, limits: Limits
) -> np.ndarray:
    """:func:`rollout` compiled with numba (same model, same results to 1e-12): for large batches
    on hot paths. The first call in a fresh environment compiles (cached on disk after)."""
    from .sim._kernels import roll_controls

    initial = np.ascontiguousarray(initial, dtype=float)
    controls = np.ascontiguousarray(controls, dtype=float)
    _check_rollout_args(initial, controls)
    return roll_controls(initial, controls, float(dt_s), limits_vector(limits))


def limits_vector(limits: Limits) -> np.ndarray:
    """The limits as the numba kernels read them: ``(6,)`` float64 [min speed m/s, max speed m/s,
    max accel m/s², max decel m/s², max curvature 1/m, max yaw rate rad/s]."""
    return np.array(
        [
            limits.min_speed_mps,
            limits.max_speed_mps,
            limits.max_accel_mps2,
            limits.max_decel_mps2,
            limits.max_curvature_1pm,
            limits.max_yaw_rate_radps,
        ],
        dtype=np.float64,
    )


def invert(states: np.ndarray, dt_s: float) -> np.ndarray:
    """The model's inverse: states ``(..., T, 4)`` → controls ``(..., T - 1, 2)``
    [acceleration m/s², curvature 1/m].

    Exact (to float rounding) for trajectories made by :func:`rollout`: it returns the controls
    after :func:`clip_controls`; for other trajectories, the controls that reproduce their speeds
    and headings. Steps shorter than :data:`MIN_ARC_M` get curvature 0. Each control depends on
    its own two states only, so inverting a trajectory joined from pieces equals joining the
    pieces' inversions.
    """
    states = np.asarray(states, dtype=float)
    v0, v1 = states[..., :-1, 3], states[..., 1:, 3]
    accel = (v1 - v0) / dt_s
    s = 0.5 * (v0 + v1) * dt_s
    dh = wrap(states[..., 1:, 2] - states[..., :-1, 2])
    kappa = np.where(s > MIN_ARC_M, dh / np.maximum(s, MIN_ARC_M), 0.0)
    return np.stack([accel, kappa], axis=-1)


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
        turn = wrap(cdir[:, 1:] - cdir[:, :-1])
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
    return np.concatenate([xy, wrap(h)[..., None], v[..., None]], axis=2)


def max_waypoint_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a (A, T, >=2)``, ``b (B, T, >=2)`` → ``(A, B)``: ``max_t ‖p_a(t) − p_b(t)‖`` [m].

    The distance coverage's ε-tube uses (docs/protocol.md), on positions of the same time grid.
    Squared distances are maximised before the one square root (the root is monotone, so the
    result is bit-identical to the max of the per-waypoint norms).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    dx = a[:, None, :, 0] - b[None, :, :, 0]
    dy = a[:, None, :, 1] - b[None, :, :, 1]
    return np.sqrt((dx * dx + dy * dy).max(-1))

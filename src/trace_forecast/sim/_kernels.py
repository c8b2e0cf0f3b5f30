"""Numba twin of :func:`trace_forecast.kinematics.rollout` (hot paths: the critic's output).

numpy's ``rollout`` loops over time with a dozen batch temporaries per step: about 8 ms for the
critic's 2,048 trajectories of 30 steps, a fifth of its latency budget. This fused loop is the same
model, line by line (same clipping order, same small-angle branch, same angle wrap);
``tests/test_core_kinematics.py`` checks it against ``rollout`` to 1e-12. The per-step pieces
(:func:`clip_accel`, :func:`clip_curvature`, :func:`advance`) are shared with the Γ* lattice
(:mod:`trace_forecast.evaluate._lattice_kernels`). Imported lazily: the core import path does not
load numba.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True, inline="always")
def wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi) [rad]: the formula of :func:`trace_forecast.kinematics.wrap`
    (numba's float ``%`` has Python's floor semantics, like numpy's), bit for bit."""
    return (a + _PI) % _TWO_PI - _PI


@njit(cache=True, nogil=True, inline="always")
def clip_accel(v0: float, a: float, dt: float, vmin: float, vmax: float, amax: float, dmax: float):
    """The acceleration actually applied: within its limits and keeping the speed in bounds."""
    lo = max(-dmax, (vmin - v0) / dt)
    hi = min(amax, (vmax - v0) / dt)
    return min(max(a, lo), hi)


@njit(cache=True, nogil=True, inline="always")
def mean_speed(v0: float, v1: float) -> float:
    """The step's mean speed for the yaw-rate clip [m/s], floored so a standstill is finite."""
    return max(0.5 * (v0 + v1), 1e-9)


@njit(cache=True, nogil=True, inline="always")
def clip_curvature(kap: float, vmean: float, kmax: float, wmax: float) -> float:
    """The curvature actually applied [1/m]: the tightest turn, then the yaw rate at ``vmean``."""
    kap = min(max(kap, -kmax), kmax)
    return min(max(kap, -wmax / vmean), wmax / vmean)


@njit(cache=True, nogil=True, inline="always")
def advance(x: float, y: float, h: float, s: float, kap: float):
    """Move ``s`` [m] along an arc of curvature ``kap`` [1/m] (straight when the turn is tiny)
    → ``(x, y, heading wrapped to [-pi, pi))``."""
    dh = kap * s
    if abs(dh) < 1e-9:
        dx = s * math.cos(h + 0.5 * dh)
        dy = s * math.sin(h + 0.5 * dh)
    else:
        dx = (math.sin(h + dh) - math.sin(h)) / kap
        dy = (math.cos(h) - math.cos(h + dh)) / kap
    return x + dx, y + dy, wrap(h + dh)


@njit(cache=True, nogil=True)
def roll_controls(
    initial: np.ndarray, controls: np.ndarray, dt: float, lim: np.ndarray
) -> np.ndarray:
    """``initial (B, 4)``, ``controls (B, T, 2)`` [m/s², 1/m], ``lim`` as
    :func:`trace_forecast.kinematics.limits_vector` → states ``(B, T + 1, 4)``."""
    vmin, vmax, amax, dmax, kmax, wmax = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5]
    B, T = controls.shape[0], controls.shape[1]
    out = np.empty((B, T + 1, 4))
    for b in range(B):
        x, y, h, v0 = initial[b, 0], initial[b, 1], initial[b, 2], initial[b, 3]
        out[b, 0, 0], out[b, 0, 1], out[b, 0, 2], out[b, 0, 3] = x, y, h, v0
        for k in range(T):
            v1 = v0 + clip_accel(v0, controls[b, k, 0], dt, vmin, vmax, amax, dmax) * dt
            kap = clip_curvature(controls[b, k, 1], mean_speed(v0, v1), kmax, wmax)
            x, y, h = advance(x, y, h, 0.5 * (v0 + v1) * dt, kap)
            v0 = v1
            out[b, k + 1, 0], out[b, k + 1, 1], out[b, k + 1, 2], out[b, k + 1, 3] = x, y, h, v1
    return out

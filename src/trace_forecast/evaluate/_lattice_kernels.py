"""Numba twin of :func:`trace_forecast.kinematics.step` for the Γ* lattice (hot path).

The lattice rolls out ~1e6 state-steps per update; numpy's ``arc_step`` costs ~0.4 µs per
state-step there (temporaries), this fused loop ~20 ns. It is the same model, line by line (same
clipping order, same small-angle branch, same angle wrap); ``tests/test_evaluate_groundtruth.py``
checks it against :func:`~trace_forecast.kinematics.rollout` to 1e-12. The per-step pieces are
:mod:`trace_forecast.sim._kernels`'s (the critic's rollout), so the two cannot drift apart.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..sim._kernels import advance, clip_accel, clip_curvature, mean_speed


@njit(cache=True, nogil=True)
def roll_segments(
    start: np.ndarray,
    accel: np.ndarray,
    klevel: np.ndarray,
    kabs: np.ndarray,
    steps: int,
    dt: float,
    lim: np.ndarray,
) -> np.ndarray:
    """``start (B, 4)``, ``accel (B,)`` [m/s²], ``klevel (B,)``, ``kabs (B,)`` [1/m], ``lim`` as
    :func:`trace_forecast.kinematics.limits_vector` → ``(B, steps, 4)`` waypoints.

    The curvature of each step is ``klevel × min(kmax, wmax / v_mean) + kabs``: a fraction of the
    tightest legal turn at the step's mean speed plus a fixed curvature (a lane's own curve; a
    control uses one or the other, docs/protocol.md), clipped to the limits.
    """
    vmin, vmax, amax, dmax, kmax, wmax = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5]
    B = start.shape[0]
    out = np.empty((B, steps, 4))
    for b in range(B):
        x, y, h, v0 = start[b, 0], start[b, 1], start[b, 2], start[b, 3]
        for k in range(steps):
            v1 = v0 + clip_accel(v0, accel[b], dt, vmin, vmax, amax, dmax) * dt
            vmean = mean_speed(v0, v1)
            kap = clip_curvature(klevel[b] * min(kmax, wmax / vmean) + kabs[b], vmean, kmax, wmax)
            x, y, h = advance(x, y, h, 0.5 * (v0 + v1) * dt, kap)
            v0 = v1
            out[b, k, 0], out[b, k, 1], out[b, k, 2], out[b, k, 3] = x, y, h, v1
    return out


@njit(cache=True, nogil=True)
def place_segments(out: np.ndarray, seg: np.ndarray, idx: np.ndarray, k0: int) -> None:
    """``out[m, k0 : k0 + S] = seg[idx[m]]`` for every member m: one pass, no temporaries
    (numpy's fancy index + strided assignment costs ~3x as much on Γ*-sized arrays)."""
    S = seg.shape[1]
    for m in range(out.shape[0]):
        r = idx[m]
        for k in range(S):
            for d in range(4):
                out[m, k0 + k, d] = seg[r, k, d]

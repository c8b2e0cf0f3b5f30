"""Numba kernel of :func:`trace_forecast.reasoning._retime.retime`: speeds, arc lengths, the
base's heading at each new arc length and the arc model's step in one pass per sample (numpy's
version spent two thirds of its time on the interpolation and the control arrays). The step is the
rollout's own (:mod:`trace_forecast.sim._kernels`: the same clipping and the same arc), so a
re-timed trajectory is exactly what :func:`~trace_forecast.kinematics.rollout` makes of its
controls. Imported lazily: the core import path does not load numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..sim._kernels import advance, clip_accel, clip_curvature, mean_speed


@njit(cache=True, nogil=True)
def retime_paths(
    S: np.ndarray,
    H: np.ndarray,
    start: np.ndarray,
    pick: np.ndarray,
    accel: np.ndarray,
    dt: float,
    lim: np.ndarray,
) -> np.ndarray:
    """``S, H (B, T + 1)``: each base's arc length [m] and heading change [rad] at its waypoints
    (non-decreasing ``S``); ``start (M, 4)``, ``pick (M,)``, ``accel (M, T)`` [m/s²]; ``lim`` as
    :func:`~trace_forecast.kinematics.limits_vector` → states ``(M, T + 1, 4)``."""
    vmin, vmax, amax, dmax, kmax, wmax = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5]
    M, T = accel.shape[0], accel.shape[1]
    out = np.empty((M, T + 1, 4))
    for m in range(M):
        b = pick[m]
        end = S[b, T]
        x, y, h, v0 = start[m, 0], start[m, 1], start[m, 2], start[m, 3]
        out[m, 0, 0], out[m, 0, 1], out[m, 0, 2], out[m, 0, 3] = x, y, h, v0
        j = 0
        s_at = 0.0
        h_at = 0.0
        for k in range(T):
            v1 = v0 + clip_accel(v0, accel[m, k], dt, vmin, vmax, amax, dmax) * dt
            s = 0.5 * (v0 + v1) * dt
            s_at += s
            q = min(s_at, end)  # beyond the path's end: no more turning
            while j < T - 1 and S[b, j + 1] < q:
                j += 1
            ds = S[b, j + 1] - S[b, j]
            if ds > 0.0:
                hq = H[b, j] + (H[b, j + 1] - H[b, j]) * ((q - S[b, j]) / ds)
            else:
                hq = H[b, j + 1]
            kap = (hq - h_at) / s if s > 1e-9 else 0.0
            h_at = hq
            kap = clip_curvature(kap, mean_speed(v0, v1), kmax, wmax)
            x, y, h = advance(x, y, h, s, kap)
            v0 = v1
            out[m, k + 1, 0], out[m, k + 1, 1], out[m, k + 1, 2], out[m, k + 1, 3] = x, y, h, v1
    return out

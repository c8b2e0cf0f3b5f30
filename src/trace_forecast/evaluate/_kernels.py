"""Numba kernels behind :mod:`trace_forecast.evaluate.metrics` (exact ε-tube tests, grid-hashed).

Two trajectories ``a, b`` on the same time grid are *within ε* when ``max_t ||a_t - b_t|| <= ε``.
That implies their last waypoints are within ε, so a grid of cell size >= ε on the last waypoint
of one set finds every candidate of the other in the 3 × 3 cells around it; the exact test then runs
waypoint by waypoint from the end backwards (trajectories diverge most at the end, so the early
exit comes soonest there).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def grid_index(
    last_xy: np.ndarray, epsilon_m: float
) -> tuple[np.ndarray, np.ndarray, float, int, int, int]:
    """Sort points ``(N, 2)`` [m] into a grid of cell >= ``epsilon_m``.

    Returns ``(order, sorted_keys, cell_m, ix0, iy0, ny)``: ``order`` sorts the points by cell key
    ``(ix - ix0) * ny + (iy - iy0)``; ``ny`` leaves one empty row each side so the 3 cells of a
    column are one contiguous key range.
    """
    if len(last_xy) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), float(epsilon_m), 0, 0, 1
    lo = last_xy.min(axis=0)
    hi = last_xy.max(axis=0)
    # A cell larger than ε is still correct (the 3 × 3 block covers more); cap the grid size so
    # a tiny ε over a wide spread cannot overflow the int64 keys.
    cell = max(float(epsilon_m), float(np.max(hi - lo)) / 1e6, 1e-9)
    ix = np.floor(last_xy[:, 0] / cell).astype(np.int64)
    iy = np.floor(last_xy[:, 1] / cell).astype(np.int64)
    ix0, iy0 = int(ix.min()) - 1, int(iy.min()) - 1
    ny = int(iy.max()) - iy0 + 2
    keys = (ix - ix0) * ny + (iy - iy0)
    order = np.argsort(keys, kind="stable")
    return order, keys[order], cell, ix0, iy0, ny


@njit(cache=True, nogil=True)
def _within(a: np.ndarray, b: np.ndarray, eps2: float) -> bool:
    """``a, b (T, 2)``: True when every waypoint pair is within sqrt(eps2), checked last first."""
    for t in range(a.shape[0] - 1, -1, -1):
        dx = a[t, 0] - b[t, 0]
        dy = a[t, 1] - b[t, 1]
        if dx * dx + dy * dy > eps2:
            return False
    return True


@njit(cache=True, nogil=True)
def first_cover_index(
    query_xy: np.ndarray,
    ref_xy: np.ndarray,
    order: np.ndarray,
    skeys: np.ndarray,
    cell: float,
    ix0: int,
    iy0: int,
    ny: int,
    eps2: float,
    first_only: bool,
) -> np.ndarray:
    """For each query ``(Q, T, 2)`` the smallest index of a reference ``(R, T, 2)`` within ε.

    -1 where none. With ``first_only`` the scan stops at the first match found (any index, not
    the smallest): enough for a covered/not-covered answer and much faster.
    """
    Q, T = query_xy.shape[0], query_xy.shape[1]
    out = np.full(Q, -1, np.int64)
    if skeys.shape[0] == 0:
        return out
    nx_max = (skeys[-1] // ny) + 1
    for q in range(Q):
        qx = query_xy[q, T - 1, 0]
        qy = query_xy[q, T - 1, 1]
        cx = np.int64(np.floor(qx / cell)) - ix0
        cy = np.int64(np.floor(qy / cell)) - iy0
        best = -1
        if cy < 0 or cy >= ny or cx < -1 or cx > nx_max:
            continue
        for dx in range(-1, 2):
            col = cx + dx
            if col < 0 or col > nx_max:
                continue
            lo_y = max(cy - 1, 0)
            hi_y = min(cy + 1, ny - 1)
            k_lo = col * ny + lo_y
            k_hi = col * ny + hi_y
            i = np.searchsorted(skeys, k_lo, side="left")
            j = np.searchsorted(skeys, k_hi, side="right")
            for s in range(i, j):
                r = order[s]
                if best >= 0 and r >= best:
                    continue
                if _within(query_xy[q], ref_xy[r], eps2):
                    best = r
                    if first_only:
                        break
            if first_only and best >= 0:
                break
        out[q] = best
    return out


@njit(cache=True, nogil=True)
def neighbour_lists(
    query_xy: np.ndarray,
    ref_xy: np.ndarray,
    order: np.ndarray,
    skeys: np.ndarray,
    cell: float,
    ix0: int,
    iy0: int,
    ny: int,
    eps2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists ``(indptr (Q+1,), indices)``: the references within ε of each query."""
    Q, T = query_xy.shape[0], query_xy.shape[1]
    indptr = np.zeros(Q + 1, np.int64)
    cap = max(16, 4 * Q)
    idx = np.empty(cap, np.int64)
    n = 0
    nx_max = (skeys[-1] // ny) + 1 if skeys.shape[0] > 0 else -2
    for q in range(Q):
        qx = query_xy[q, T - 1, 0]
        qy = query_xy[q, T - 1, 1]
        cx = np.int64(np.floor(qx / cell)) - ix0
        cy = np.int64(np.floor(qy / cell)) - iy0
        if skeys.shape[0] > 0 and 0 <= cy < ny and -1 <= cx <= nx_max:
            for dx in range(-1, 2):
                col = cx + dx
                if col < 0 or col > nx_max:
                    continue
                k_lo = col * ny + max(cy - 1, 0)
                k_hi = col * ny + min(cy + 1, ny - 1)
                i = np.searchsorted(skeys, k_lo, side="left")
                j = np.searchsorted(skeys, k_hi, side="right")
                for s in range(i, j):
                    r = order[s]
                    if _within(query_xy[q], ref_xy[r], eps2):
                        if n == cap:
                            cap *= 2
                            grown = np.empty(cap, np.int64)
                            grown[:n] = idx[:n]
                            idx = grown
                        idx[n] = r
                        n += 1
        indptr[q + 1] = n
    return indptr, idx[:n].copy()

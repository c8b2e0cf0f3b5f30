"""Numba kernels behind :mod:`trace_forecast.evaluate.metrics` (exact ε-tube tests, grid-hashed).

Two trajectories ``a, b`` on the same time grid are *within ε* when ``max_t ||a_t - b_t|| <= ε``.
That implies their last waypoints are within ε, so a grid of cell size >= ε on the last waypoint
of one set finds every candidate of the other in the 3 × 3 cells around it; the exact test then runs
waypoint by waypoint, the last first and then in bisection order (:func:`check_order`), exiting
at the first waypoint farther than ε.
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


def check_order(T: int) -> np.ndarray:
    """Waypoint order for the exact test: the last, then by bisection (T/2, T/4, 3T/4, ...).

    Neighbouring waypoints are strongly correlated, so after the last one the most informative
    next test is the one farthest from those already done; rejections come after ~2-3 tests.
    """
    order = [T - 1]
    seen = {T - 1}
    step = T
    while len(order) < T:
        step = max(step // 2, 1)
        for t in range(step, T, step):
            if t not in seen:
                seen.add(t)
                order.append(t)
        if step == 1 and 0 not in seen:
            order.append(0)
            seen.add(0)
    return np.asarray(order[:T], dtype=np.int64)


def sorted_refs(ref_xy: np.ndarray, order: np.ndarray) -> np.ndarray:
    """References in grid order and time-major layout ``(T, 2, R)``: a cell's candidates are then
    contiguous at every waypoint (the last-waypoint test streams through memory)."""
    return np.ascontiguousarray(ref_xy[order].transpose(1, 2, 0))


@njit(cache=True, nogil=True, inline="always")
def _within(a: np.ndarray, ref_t: np.ndarray, s: int, eps2: float, order: np.ndarray) -> bool:
    """Query ``a (T, 2)`` vs sorted reference ``s``: all waypoints within sqrt(eps2)?

    ``order[0]`` (the last waypoint) is tested by the caller; this tests the rest in ``order``.
    """
    for i in range(1, order.shape[0]):
        t = order[i]
        dx = a[t, 0] - ref_t[t, 0, s]
        dy = a[t, 1] - ref_t[t, 1, s]
        if dx * dx + dy * dy > eps2:
            return False
    return True


@njit(cache=True, nogil=True)
def first_cover_index(
    query_xy: np.ndarray,
    ref_t: np.ndarray,
    order: np.ndarray,
    skeys: np.ndarray,
    cell: float,
    ix0: int,
    iy0: int,
    ny: int,
    eps2: float,
    first_only: bool,
    order_t: np.ndarray,
) -> np.ndarray:
    """For each query ``(Q, T, 2)`` the smallest index of a reference within ε (-1 where none).

    ``ref_t`` is :func:`sorted_refs` of the references; ``order`` maps sorted positions back to
    reference indices. With ``first_only`` the scan stops at the first match found (any index,
    not the smallest): enough for a covered/not-covered answer and much faster.
    """
    Q, T = query_xy.shape[0], query_xy.shape[1]
    out = np.full(Q, -1, np.int64)
    if skeys.shape[0] == 0:
        return out
    nx_max = (skeys[-1] // ny) + 1
    last = T - 1
    for q in range(Q):
        qx = query_xy[q, last, 0]
        qy = query_xy[q, last, 1]
        cx = np.int64(np.floor(qx / cell)) - ix0
        cy = np.int64(np.floor(qy / cell)) - iy0
        best = -1
        if cy < 0 or cy >= ny or cx < -1 or cx > nx_max:
            continue
        for m in range(3):
            col = cx + (0, -1, 1)[m]  # own column first: the likeliest match, for the early exit
            if col < 0 or col > nx_max:
                continue
            k_lo = col * ny + max(cy - 1, 0)
            k_hi = col * ny + min(cy + 1, ny - 1)
            i = np.searchsorted(skeys, k_lo, side="left")
            j = np.searchsorted(skeys, k_hi, side="right")
            for s in range(i, j):
                dx = qx - ref_t[last, 0, s]
                dy = qy - ref_t[last, 1, s]
                if dx * dx + dy * dy > eps2:
                    continue
                r = order[s]
                if best >= 0 and r >= best:
                    continue
                if _within(query_xy[q], ref_t, s, eps2, order_t):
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
    ref_t: np.ndarray,
    order: np.ndarray,
    skeys: np.ndarray,
    cell: float,
    ix0: int,
    iy0: int,
    ny: int,
    eps2: float,
    order_t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists ``(indptr (Q+1,), indices)``: the references within ε of each query."""
    Q, T = query_xy.shape[0], query_xy.shape[1]
    indptr = np.zeros(Q + 1, np.int64)
    cap = max(16, 4 * Q)
    idx = np.empty(cap, np.int64)
    n = 0
    last = T - 1
    nx_max = (skeys[-1] // ny) + 1 if skeys.shape[0] > 0 else -2
    for q in range(Q):
        qx = query_xy[q, last, 0]
        qy = query_xy[q, last, 1]
        cx = np.int64(np.floor(qx / cell)) - ix0
        cy = np.int64(np.floor(qy / cell)) - iy0
        if skeys.shape[0] > 0 and 0 <= cy < ny and -1 <= cx <= nx_max:
            for dcol in range(-1, 2):
                col = cx + dcol
                if col < 0 or col > nx_max:
                    continue
                k_lo = col * ny + max(cy - 1, 0)
                k_hi = col * ny + min(cy + 1, ny - 1)
                i = np.searchsorted(skeys, k_lo, side="left")
                j = np.searchsorted(skeys, k_hi, side="right")
                for s in range(i, j):
                    dx = qx - ref_t[last, 0, s]
                    dy = qy - ref_t[last, 1, s]
                    if dx * dx + dy * dy > eps2:
                        continue
                    if _within(query_xy[q], ref_t, s, eps2, order_t):
                        if n == cap:
                            cap *= 2
                            grown = np.empty(cap, np.int64)
                            grown[:n] = idx[:n]
                            idx = grown
                        idx[n] = order[s]
                        n += 1
        indptr[q + 1] = n
    return indptr, idx[:n].copy()

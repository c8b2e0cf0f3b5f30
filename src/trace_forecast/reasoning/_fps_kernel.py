"""Numba twin of the greedy loop of :func:`trace_forecast.reasoning.selection.farthest_point`.

TRACE selects 128 outputs from ~6,000 candidates at every update; numpy's loop makes five passes
over a (T, M) array per pick. This fused loop does the same arithmetic (float64,
``dx·dx + dy·dy``, max over time, no fast-math contraction) and breaks ties like ``np.argmax``
(the first maximum), so it returns the same picks; ``tests/test_trace_selection.py`` checks it.
Imported lazily: the core import path does not load numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _lower_to(x: np.ndarray, y: np.ndarray, j: int, mind: np.ndarray) -> None:
    """``mind[i] = min(mind[i], max_t |p_i(t) - p_j(t)|²)`` for every candidate ``i``.

    ``x, y (M, T)``: one candidate's waypoints are contiguous. A candidate's scan (from the last
    waypoint back: candidates that share a start are farthest apart late) stops at the first
    waypoint whose distance reaches ``mind[i]``: its maximum is then at least ``mind[i]``, which
    the minimum keeps, so the result is the full scan's (picked ones, at -1, stop at once).
    """
    M, T = x.shape
    for i in range(M):
        cap = mind[i]
        best = 0.0
        for t in range(T - 1, -1, -1):  # last first: trajectories from one start part there
            dx = x[i, t] - x[j, t]
            dy = y[i, t] - y[j, t]
            s = dx * dx + dy * dy
            if s > best:
                best = s
                if best >= cap:
                    break
        if best < cap:
            mind[i] = best


@njit(cache=True, nogil=True)
def fps_picks(x: np.ndarray, y: np.ndarray, start: np.ndarray, n: int) -> np.ndarray:
    """``x, y (M, T)`` (C-contiguous), chosen ``start`` indices → ``n`` picks (``start`` first)."""
    M = x.shape[0]
    n = min(n, M)
    picked = np.empty(n, np.int64)
    mind = np.full(M, np.inf)
    k = 0
    for j in start:
        picked[k] = j
        k += 1
        _lower_to(x, y, j, mind)
    for q in range(k):
        mind[picked[q]] = -1.0
    while k < n:
        j = 0
        top = mind[0]
        for i in range(1, M):
            if mind[i] > top:
                top = mind[i]
                j = i
        picked[k] = j
        k += 1
        _lower_to(x, y, j, mind)
        for q in range(k):
            mind[picked[q]] = -1.0
    return picked

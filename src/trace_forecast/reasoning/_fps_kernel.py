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
def _lower_to(
    x: np.ndarray,
    y: np.ndarray,
    xl: np.ndarray,
    yl: np.ndarray,
    sl: np.ndarray,
    j: int,
    mind: np.ndarray,
) -> None:
    """``mind[i] = min(mind[i], max_t |p_i(t) - p_j(t)|²)`` for every candidate ``i``.

    ``x, y (M, T)``: one candidate's waypoints are contiguous; ``xl, yl (M,)``: the last
    waypoints, contiguous (``sl (M,)`` scratch). The result is ``max_t`` of the same float64
    ``dx·dx + dy·dy`` values in any order (NaN never replaces the running best, as before), so the
    last waypoints go first in one branch-free pass over all candidates (trajectories from one
    start part there: it settles most of them); a candidate's scan then goes back from the
    second-last waypoint and stops at the first whose distance reaches ``mind[i]``: its maximum is
    then at least ``mind[i]``, which the minimum keeps, so the result is the full scan's.
    """
    M, T = x.shape
    xj = xl[j]
    yj = yl[j]
    for i in range(M):
        dx = xl[i] - xj
        dy = yl[i] - yj
        sl[i] = dx * dx + dy * dy
    for i in range(M):
        cap = mind[i]
        best = 0.0
        s = sl[i]
        if s > best:
            best = s
        if best >= cap:
            continue
        for t in range(T - 2, -1, -1):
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
    """``x, y (M, T)`` (C-contiguous), chosen ``start`` indices → ``n`` picks
    (``start`` first)."""
    M, T = x.shape
    n = min(n, M)
    if T == 0:  # no waypoint: every distance is the 0.0 the scan starts from
        xl, yl = np.zeros(M), np.zeros(M)
    else:
        xl = np.ascontiguousarray(x[:, T - 1])
        yl = np.ascontiguousarray(y[:, T - 1])
    sl = np.empty(M)
    picked = np.empty(n, np.int64)
    mind = np.full(M, np.inf)
    k = 0
    for j in start:
        picked[k] = j
        k += 1
        _lower_to(x, y, xl, yl, sl, j, mind)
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
        _lower_to(x, y, xl, yl, sl, j, mind)
        for q in range(k):
            mind[picked[q]] = -1.0
    return picked

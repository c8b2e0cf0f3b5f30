"""Numba twins of the within-radius tests of :func:`~.selection.supported_cover` and ``thin``.

Both ask, for pairs of members, whether ``max_waypoint_distance(a, b) <= r``, i.e.
``sqrt(max_t (dx·dx + dy·dy)) <= r``. numpy builds the whole ``(M, M, T)`` array for that; here a
pair is scanned waypoint by waypoint and left at the first waypoint beyond the radius.

Exactness: the squared distance of a waypoint is the same float64 arithmetic (``dx·dx + dy·dy``,
no fast-math contraction), and the radius test is made on it against :func:`sq_cap` ``(r)``, the
largest float64 ``S`` with ``sqrt(S) <= r``. The square root is correctly rounded, hence monotone
(non-decreasing), so ``{s >= 0 : sqrt(s) <= r}`` is exactly ``[0, S]`` and ``sqrt(s) <= r`` equals
``s <= S`` for every float ``s``, NaN included (both false). A pair is within the radius iff its
maximum is ``<= S`` iff every waypoint's ``s <= S`` (a NaN waypoint makes numpy's maximum NaN and
fails the test here too), so the early exit gives the numpy matrix's boolean bit for bit. The
matrix is symmetric exactly (``a - b = -(b - a)`` in floats), so half the pairs are computed.
``tests/test_trace_selection.py`` and ``tests/test_props_selection.py`` check it against numpy,
radius-boundary cases included. Imported lazily: the core import path does not load numba.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def sq_cap(radius_m: float) -> float:
    """The largest float64 ``S`` with ``sqrt(S) <= radius_m`` (``-inf`` where there is none).

    Starts at ``r·r`` (within an ulp or two of it) and steps to the exact boundary with
    ``nextafter``: the square root is monotone, so the local boundary is the global one.
    """
    r = float(radius_m)
    if math.isnan(r) or r < 0.0:
        return -math.inf  # sqrt(s) >= 0 > r (or a NaN radius): nothing is within it
    s = r * r
    while s > 0.0 and math.sqrt(s) > r:
        s = math.nextafter(s, -math.inf)
    while s < math.inf and math.sqrt(math.nextafter(s, math.inf)) <= r:
        s = math.nextafter(s, math.inf)
    return s


@njit(cache=True, nogil=True, inline="always")
def _within(x: np.ndarray, y: np.ndarray, i: int, j: int, cap: float) -> bool:
    """``max_t |p_i(t) - p_j(t)|² <= cap`` with an exit at the first waypoint past it."""
    T = x.shape[1]
    for t in range(T - 1, -1, -1):  # last first: members from one start part there
        dx = x[i, t] - x[j, t]
        dy = y[i, t] - y[j, t]
        s = dx * dx + dy * dy
        if not s <= cap:  # also NaN, as numpy's NaN maximum fails ``<= r``
            return False
    return True


@njit(cache=True, nogil=True)
def near_matrix(x: np.ndarray, y: np.ndarray, cap: float) -> np.ndarray:
    """``x, y (M, T)`` (C-contiguous) → ``(M, M)`` bool: the pairs within ``cap`` (a sq_cap)."""
    M = x.shape[0]
    near = np.zeros((M, M), np.bool_)
    for i in range(M):
        near[i, i] = _within(x, y, i, i, cap)  # itself: False only for a NaN waypoint
        for j in range(i + 1, M):
            if _within(x, y, i, j, cap):
                near[i, j] = True
                near[j, i] = True
    return near


@njit(cache=True, nogil=True)
def take_apart(
    x: np.ndarray, y: np.ndarray, order: np.ndarray, cap: float, n_max: int
) -> np.ndarray:
    """:func:`~.selection._take_apart` without the matrix: walk ``order``, taking each member not
    within ``cap`` of a taken one, at most ``n_max``. Stopping once all are covered (numpy's walk)
    changes nothing: every later member would be skipped."""
    picked = np.empty(min(n_max, len(order)), np.int64)
    k = 0
    for q in range(len(order)):
        if k >= n_max:
            break
        i = order[q]
        covered = False
        for p in range(k):
            if _within(x, y, i, picked[p], cap):
                covered = True
                break
        if not covered:
            picked[k] = i
            k += 1
    return picked[:k]

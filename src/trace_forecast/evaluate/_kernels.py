"""Numba kernels behind :mod:`trace_forecast.evaluate.metrics` (exact ε-tube tests, grid-hashed).

Two trajectories ``a, b`` on the same time grid are *within ε* when ``max_t ||a_t - b_t|| <= ε``.
That implies their last waypoints are within ε, so a grid of cell size >= ε on the last waypoint
of one set finds every candidate of the other in the 3 × 3 cells around it; the exact test then runs
waypoint by waypoint, the last first and then in bisection order (:func:`check_order`), exiting
at the first waypoint farther than ε. :func:`first_cover_index` (coverage) also buckets the
queries by their cells at a few waypoints and filters the candidates once per bucket against the
bucket's bounding box, a necessary condition: exact, and far fewer tests where little is covered.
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


@njit(cache=True, nogil=True, inline="always")
def _box_within(
    box: np.ndarray, ref_t: np.ndarray, s: int, eps2: float, order_t: np.ndarray, nbox: int
) -> bool:
    """False when reference ``s`` is farther than sqrt(eps2) from the box at one of the first
    ``nbox`` waypoints of ``order_t``."""
    for k in range(nbox):
        t = order_t[k]
        x = ref_t[t, 0, s]
        y = ref_t[t, 1, s]
        dx = max(max(box[t, 0] - x, x - box[t, 2]), 0.0)
        dy = max(max(box[t, 1] - y, y - box[t, 3]), 0.0)
        if dx * dx + dy * dy > eps2:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _first_out(a: np.ndarray, ref_t: np.ndarray, s: int, eps2: float, order_t: np.ndarray):
    """The first waypoint (in ``order_t``) where ``a (T, 2)`` is farther than ε from ``s``; -1."""
    for k in range(order_t.shape[0]):
        t = order_t[k]
        dx = a[t, 0] - ref_t[t, 0, s]
        dy = a[t, 1] - ref_t[t, 1, s]
        if dx * dx + dy * dy > eps2:
            return t
    return -1


KEY_WAYPOINTS = 3  # waypoints (first of check_order) whose cells group the queries into buckets
MAX_BUCKET = 256  # queries per bucket at most (one bounding box, one candidate list)
BOX_WAYPOINTS = 16  # waypoints (first of check_order) of the bucket box filter


@njit(cache=True, nogil=True)
def bucket_keys(query_xy: np.ndarray, cell: float, waypoints: np.ndarray) -> np.ndarray:
    """One int64 key per query ``(Q, T, 2)``: its grid cells (size ``cell``) at ``waypoints``.

    Queries with equal keys are near each other at those waypoints, so a bucket of them has a
    small bounding box. Only a grouping heuristic: correctness never depends on it (components
    that would overflow int64 are dropped).
    """
    Q = query_xy.shape[0]
    nc = 2 * waypoints.shape[0]
    idx = np.empty((Q, nc), np.int64)
    for q in range(Q):
        for c in range(nc):
            idx[q, c] = np.int64(np.floor(query_xy[q, waypoints[c // 2], c % 2] / cell))
    key = np.zeros(Q, np.int64)
    if Q == 0:
        return key
    span = 1.0
    for c in range(nc):
        lo = idx[:, c].min()
        n = idx[:, c].max() - lo + 1
        if span * n >= 2.0**62:
            break
        span *= n
        for q in range(Q):
            key[q] = key[q] * n + (idx[q, c] - lo)
    return key


@njit(cache=True, nogil=True)
def first_cover_index(
    query_xy: np.ndarray,
    qorder: np.ndarray,
    qkeys: np.ndarray,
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
    max_bucket: int,
    nbox: int,
) -> np.ndarray:
    """For each query ``(Q, T, 2)`` the smallest index of a reference within ε (-1 where none).

    Queries are taken in buckets: runs of ``qorder`` (queries sorted by :func:`bucket_keys`,
    ``qkeys`` the sorted keys) of equal key and equal last-waypoint cell, at most ``max_bucket``.
    Per bucket the references of the 3 x 3 last-waypoint cells are filtered against the bucket's
    per-waypoint bounding box (a reference farther than ε from the box at some waypoint is farther
    than ε from every member: the box gap never exceeds a member's distance, also in floating
    point, as subtraction and rounding are monotone), and each member is then tested exactly
    against the few survivors only. Each candidate first re-tests the waypoint where it failed
    the previous member (neighbours in a bucket fail alike). With ``first_only`` the answer is
    any covering index (found sooner: the last match is moved to the front of the list).
    ``ref_t`` is :func:`sorted_refs` of the references; ``order`` maps sorted positions back.
    """
    Q, T = query_xy.shape[0], query_xy.shape[1]
    out = np.full(Q, -1, np.int64)
    R = ref_t.shape[2]
    if R == 0 or Q == 0:
        return out
    nx_max = (skeys[-1] // ny) + 1
    last = T - 1
    nbox = min(nbox, T)
    box = np.empty((T, 4))  # per waypoint: min x, min y, max x, max y of the bucket
    cand = np.empty(R, np.int64)
    rej = np.empty(R, np.int64)
    a = 0
    while a < Q:
        q0 = qorder[a]
        cx = np.int64(np.floor(query_xy[q0, last, 0] / cell)) - ix0
        cy = np.int64(np.floor(query_xy[q0, last, 1] / cell)) - iy0
        b = a + 1
        while b < Q and b - a < max_bucket and qkeys[b] == qkeys[a]:
            qb = qorder[b]
            if (
                np.int64(np.floor(query_xy[qb, last, 0] / cell)) - ix0 != cx
                or np.int64(np.floor(query_xy[qb, last, 1] / cell)) - iy0 != cy
            ):
                break  # the 3 x 3 candidate cells must hold for every member
            b += 1
        if cy < 0 or cy >= ny or cx < -1 or cx > nx_max:
            a = b
            continue
        for k in range(nbox):
            t = order_t[k]
            box[t, 0] = np.inf
            box[t, 1] = np.inf
            box[t, 2] = -np.inf
            box[t, 3] = -np.inf
        for i in range(a, b):
            qi = qorder[i]
            for k in range(nbox):
                t = order_t[k]
                x = query_xy[qi, t, 0]
                y = query_xy[qi, t, 1]
                box[t, 0] = min(box[t, 0], x)
                box[t, 1] = min(box[t, 1], y)
                box[t, 2] = max(box[t, 2], x)
                box[t, 3] = max(box[t, 3], y)
        nc = 0
        for m in range(3):
            col = cx + (0, -1, 1)[m]  # own column first: likelier matches, for first_only
            if col < 0 or col > nx_max:
                continue
            i = np.searchsorted(skeys, col * ny + max(cy - 1, 0), side="left")
            j = np.searchsorted(skeys, col * ny + min(cy + 1, ny - 1), side="right")
            for s in range(i, j):
                if _box_within(box, ref_t, s, eps2, order_t, nbox):
                    cand[nc] = s
                    rej[nc] = last
                    nc += 1
        if nc == 0:
            a = b
            continue
        if not first_only:  # ascending reference index: the first match is the smallest
            cs = cand[:nc].copy()
            cand[:nc] = cs[np.argsort(order[cs])]
        for i in range(a, b):
            qi = qorder[i]
            qa = query_xy[qi]
            for c in range(nc):
                s = cand[c]
                t = rej[c]
                dx = qa[t, 0] - ref_t[t, 0, s]
                dy = qa[t, 1] - ref_t[t, 1, s]
                if dx * dx + dy * dy > eps2:
                    continue
                t = _first_out(qa, ref_t, s, eps2, order_t)
                if t >= 0:
                    rej[c] = t
                    continue
                out[qi] = order[s]
                if first_only and c > 0:  # move to front
                    rt = rej[c]
                    for k in range(c, 0, -1):
                        cand[k] = cand[k - 1]
                        rej[k] = rej[k - 1]
                    cand[0] = s
                    rej[0] = rt
                break
        a = b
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

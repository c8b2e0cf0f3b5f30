"""Cutting a candidate set to the output budget N without looking at Γ* or the truth.

The rule (the same for every strategy): feasible candidates first; among them, farthest-point
sampling on the max-waypoint distance ``max_t ‖p_a(t) − p_b(t)‖`` (the distance coverage uses), seeded
with the first candidate (the generator's first answer, i.e. what it ranked first). If fewer than N
are feasible, the rest is filled the same way from the infeasible ones, so Γ† has N members where
there are N candidates; coverage counts only the feasible ones.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import max_waypoint_distance

# The metric itself lives with the kinematics (one definition; coverage's kernels are its fast
# exact twin); re-exported here, where it has always been importable from.
__all__ = ["farthest_point", "max_waypoint_distance", "select_n", "supported_cover", "thin"]


def farthest_point(
    traj: np.ndarray, n: int, first: int = 0, start: np.ndarray | None = None
) -> np.ndarray:
    """Indices of ``n`` members of ``traj (M, T, >=2)`` by greedy farthest-point sampling.

    ``start``: indices already chosen (in order); they open the result and the greedy picks
    continue from them (each next pick is the member farthest from everything chosen so far).
    Without it the first pick is ``first`` (and ``n >= M`` returns ``arange(M)``). Vectorised over
    the candidates; the Python loop runs over the picks only.
    """
    return _farthest_point(traj, None, n, first, start)


def _farthest_point(
    traj: np.ndarray, rows: np.ndarray | None, n: int, first: int, start: np.ndarray | None
) -> np.ndarray:
    """:func:`farthest_point` of ``traj[rows]`` (``rows`` None: all of ``traj``); the kernel's
    path gathers only the x and y it reads instead of copying the members whole."""
    m = len(traj) if rows is None else len(rows)
    if start is None or len(start) == 0:
        if n >= m:
            return np.arange(m)
        if n <= 0:
            return np.zeros(0, int)
        start = np.asarray([first], int)
    start = np.asarray(start, int)[: max(n, 0)]
    if n <= len(start):
        return start
    a = np.asarray(traj)
    sel = slice(None) if rows is None else rows
    big = m * n >= 20_000  # large selections (TRACE's output): always the fused loop
    valid = len(start) <= m and bool(((start >= 0) & (start < m)).all())  # else numpy's errors
    if big and not valid:  # the fused loop reads without bounds checks
        raise IndexError(
            f"farthest_point: start indices must lie in [0, {m}) and be at most {m}; "
            f"got {len(start)} from {int(start.min())} to {int(start.max())}"
        )
    if big or (a.ndim == 3 and a.shape[1] > 0 and valid):
        # The fused loop (_fps_kernel) picks as numpy's loop below does wherever every
        # coordinate is finite (numpy's maximum propagates a NaN, the loop skips it): smaller
        # selections take it there, and numpy's loop (its NaN rule, its errors) elsewhere.
        xm = np.ascontiguousarray(a[sel, :, 0], dtype=float)  # (M, T)
        ym = np.ascontiguousarray(a[sel, :, 1], dtype=float)
        if big or (np.isfinite(xm).all() and np.isfinite(ym).all()):
            from ._fps_kernel import fps_picks

            return fps_picks(xm, ym, start.astype(np.int64), int(n)).astype(int)
    # x and y as (T, M) arrays: the max over time is then an elementwise maximum across rows of
    # M values (vectorised over the candidates), several times faster than reducing short rows.
    tr = np.asarray(a[sel], float)
    x, y = np.ascontiguousarray(tr[..., 0].T), np.ascontiguousarray(tr[..., 1].T)

    def sq_to(j: int) -> np.ndarray:
        # max_waypoint_distance(traj, traj[j])², unrolled in place: one pick is the hot loop.
        dx = x - x[:, j : j + 1]
        dx *= dx
        dy = y - y[:, j : j + 1]
        dy *= dy
        dx += dy
        return dx.max(axis=0)

    picked = [int(j) for j in start]
    mind = np.full(m, np.inf)
    for j in picked:
        np.minimum(mind, sq_to(j), out=mind)
    mind[picked] = -1.0
    for _ in range(min(n, m) - len(picked)):
        j = int(np.argmax(mind))
        picked.append(j)
        np.minimum(mind, sq_to(j), out=mind)
        mind[picked] = -1.0
    return np.asarray(picked, int)


def select_n(
    cands: np.ndarray, feasible: np.ndarray, n: int, lead: np.ndarray | None = None
) -> np.ndarray:
    """Indices into ``cands (M, T, 4)`` of the output set: feasible first (farthest-point sampled),
    then infeasible ones to fill up to ``n``; feasible members come first in the result.

    ``lead``: candidate indices a strategy ranks first (TRACE: the generator's best-supported
    proposals, see :func:`supported_cover`). Their feasible members open the output in that order
    (at most ``n``); the farthest-point sampling then continues from them over the other feasible
    candidates. None or empty: the rule above, seeded with the first feasible candidate."""
    feasible = np.asarray(feasible, bool)
    fi = np.flatnonzero(feasible)
    ii = np.flatnonzero(~feasible)
    start = None
    if lead is not None and len(lead) and len(fi):
        pos = np.full(len(cands), -1)
        pos[fi] = np.arange(len(fi))
        lp = pos[np.asarray(lead, int)]
        start = lp[lp >= 0]
    take_f = fi[_farthest_point(cands, fi, min(n, len(fi)), 0, start)] if len(fi) else fi
    rest = n - len(take_f)
    take_i = (
        ii[_farthest_point(cands, ii, min(rest, len(ii)), 0, None)]
        if rest > 0 and len(ii)
        else ii[:0]
    )
    return np.concatenate([take_f, take_i]).astype(int)


def supported_cover(traj: np.ndarray, radius_m: float, n_max: int) -> np.ndarray:
    """The best-supported members of ``traj (M, T, >=2)``, most supported first (at most ``n_max``).

    The support of a member is how many members lie within ``radius_m`` of it (max-waypoint
    distance, itself included): where a generator's own proposals agree, the likely future. Greedy:
    take the most supported member not yet within ``radius_m`` of a taken one, until every member
    is within ``radius_m`` of a taken one or ``n_max`` are taken. Ties: the earlier member (the
    generator's own order). Sees only the trajectories.
    """
    m = len(traj)
    if m == 0 or n_max <= 0:
        return np.zeros(0, int)
    near = _near(traj, radius_m)
    support = near.sum(axis=1)
    order = np.lexsort((np.arange(m), -support))  # most supported first, then candidate order
    return _take_apart(near, order, n_max)


def thin(traj: np.ndarray, radius_m: float, n_max: int) -> np.ndarray:
    """Indices of the members of ``traj (M, T, >=2)``, in their own order, that lie farther than
    ``radius_m`` from every member kept before them (at most ``n_max``): :func:`supported_cover`'s
    rule with the order given instead of by support (TRACE thins its lead with it)."""
    m = len(traj)
    if m == 0 or n_max <= 0:
        return np.zeros(0, int)
    xy = _xy(traj)
    if xy is None:
        return _take_apart(_near_reference(traj, radius_m), np.arange(m), n_max)
    from ._cover_kernel import sq_cap, take_apart

    # The walk tests each member against the taken ones only (at most n_max), pair by pair.
    return take_apart(*xy, np.arange(m, dtype=np.int64), sq_cap(radius_m), int(n_max)).astype(int)


def _xy(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``traj (M, T, >=2)`` → contiguous float64 ``x, y (M, T)`` for the kernels; None where
    there is no waypoint (``T = 0``: the reference raises numpy's error for that)."""
    tr = np.asarray(traj, float)
    if tr.ndim != 3 or tr.shape[1] == 0:
        return None
    return np.ascontiguousarray(tr[..., 0]), np.ascontiguousarray(tr[..., 1])


def _near_reference(traj: np.ndarray, radius_m: float) -> np.ndarray:
    """``(M, M)`` bool: ``max_waypoint_distance <= radius_m`` per pair (numpy: the definition)."""
    return max_waypoint_distance(traj, traj) <= radius_m


def _near(traj: np.ndarray, radius_m: float) -> np.ndarray:
    """:func:`_near_reference`, bit for bit, by the early-exit kernel (``_cover_kernel``): no
    ``(M, M, T)`` arrays."""
    xy = _xy(traj)
    if xy is None:
        return _near_reference(traj, radius_m)
    from ._cover_kernel import near_matrix, sq_cap

    return near_matrix(*xy, sq_cap(radius_m))


def _take_apart(near: np.ndarray, order: np.ndarray, n_max: int) -> np.ndarray:
    """Walk ``order``, taking each member not ``near`` (a symmetric within-radius matrix) a taken
    one, until all are near a taken one or ``n_max`` are taken."""
    covered = np.zeros(len(near), bool)
    picked: list[int] = []
    for i in order:
        if covered[i]:
            continue
        picked.append(int(i))
        covered |= near[i]
        if len(picked) >= n_max or covered.all():
            break
    return np.asarray(picked, int)

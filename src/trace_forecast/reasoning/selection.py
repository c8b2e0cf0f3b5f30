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
__all__ = ["farthest_point", "max_waypoint_distance", "select_n"]


def farthest_point(traj: np.ndarray, n: int, first: int = 0) -> np.ndarray:
    """Indices of ``n`` members of ``traj (M, T, >=2)`` by greedy farthest-point sampling.

    Vectorised over the candidates; the Python loop runs over the ``n`` picks only.
    """
    m = len(traj)
    if n >= m:
        return np.arange(m)
    if n <= 0:
        return np.zeros(0, int)
    # x and y as separate contiguous (M, T) arrays: one pick is then four passes over memory.
    tr = np.asarray(traj, float)
    x, y = np.ascontiguousarray(tr[..., 0]), np.ascontiguousarray(tr[..., 1])

    def sq_to(j: int) -> np.ndarray:
        # max_waypoint_distance(traj, traj[j])², unrolled in place: one pick is the hot loop.
        dx = x - x[j]
        dx *= dx
        dy = y - y[j]
        dy *= dy
        dx += dy
        return dx.max(axis=1)

    picked = [first]
    mind = sq_to(first)
    mind[first] = -1.0
    for _ in range(n - 1):
        j = int(np.argmax(mind))
        picked.append(j)
        np.minimum(mind, sq_to(j), out=mind)
        mind[picked] = -1.0
    return np.asarray(picked, int)


def select_n(cands: np.ndarray, feasible: np.ndarray, n: int) -> np.ndarray:
    """Indices into ``cands (M, T, 4)`` of the output set: feasible first (farthest-point sampled),
    then infeasible ones to fill up to ``n``; feasible members come first in the result."""
    feasible = np.asarray(feasible, bool)
    fi = np.flatnonzero(feasible)
    ii = np.flatnonzero(~feasible)
    take_f = fi[farthest_point(cands[fi], min(n, len(fi)))] if len(fi) else fi
    rest = n - len(take_f)
    take_i = ii[farthest_point(cands[ii], min(rest, len(ii)))] if rest > 0 and len(ii) else ii[:0]
    return np.concatenate([take_f, take_i]).astype(int)

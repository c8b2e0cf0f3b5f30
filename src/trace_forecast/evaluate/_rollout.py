"""The Γ* lattice rollout: control pairs, segment lengths, and the regeneration of members from
the BFS tree (what the compact cache entries store; see :mod:`.groundtruth`)."""

from __future__ import annotations

import numpy as np

from ..scenario.scenario import Limits, Scenario
from ..scenario.schema import LatticeSpec


def segment_steps(n_steps: int, segments: int) -> list[int]:
    """Steps per segment: ``n_steps`` split as evenly as possible, longer segments first."""
    segments = min(segments, n_steps)
    base, extra = divmod(n_steps, segments)
    return [base + (1 if i < extra else 0) for i in range(segments)]


def _controls(lattice: LatticeSpec, lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """Every (accel [m/s²], curvature level) pair of the lattice, accel-major order."""
    acc = np.array(
        [a * (lim.max_accel_mps2 if a >= 0 else lim.max_decel_mps2) for a in lattice.accel_levels]
    )
    aa, kk = np.meshgrid(acc, np.asarray(lattice.curvature_levels, dtype=float), indexing="ij")
    return aa.ravel(), kk.ravel()


def _roll_segment(
    start: np.ndarray, accel: np.ndarray, klevel: np.ndarray, steps: int, dt_s: float, lim: Limits
) -> np.ndarray:
    """``start (B, 4)`` → ``(B, steps, 4)`` new waypoints under constant (accel, curvature level)."""
    from ._lattice_kernels import roll_segments

    return roll_segments(
        np.ascontiguousarray(start, dtype=float),
        np.ascontiguousarray(accel, dtype=float),
        np.ascontiguousarray(klevel, dtype=float),
        int(steps),
        float(dt_s),
        lim.min_speed_mps,
        lim.max_speed_mps,
        lim.max_accel_mps2,
        lim.max_decel_mps2,
        lim.max_curvature_1pm,
        lim.max_yaw_rate_radps,
    )


def rollout_tree(
    sc: Scenario,
    roots: np.ndarray,
    level_sizes: tuple[int, ...],
    parent: np.ndarray,
    control: np.ndarray,
    lattice: LatticeSpec,
) -> tuple[np.ndarray, np.ndarray]:
    """``(members (M, T+1, 4), root_index (M,))`` regenerated from the BFS tree of
    :func:`_enumerate` (``level_sizes`` as in :class:`GroundTruth`).

    Each node's segment is rolled once from its parent's last state (shared prefixes are not
    rolled again), by the same row-by-row kernel from the same float64 start states as the
    enumeration, and the members are assembled along their ancestry: bit-identical to the
    enumerated leaves (the cache checks this when it writes and, by a fingerprint, when it reads).
    """
    from ._lattice_kernels import place_segments

    levels = segment_steps(sc.n_steps, lattice.segments)
    if len(level_sizes) != len(levels) + 1 or level_sizes[-1] == 0:
        return np.zeros((0, sc.n_steps + 1, 4)), np.zeros(0, np.int64)
    acc, klev = _controls(lattice, sc.limits)
    parent = np.asarray(parent, dtype=np.int64)
    control = np.asarray(control, dtype=np.int64)
    last = np.asarray(roots, dtype=float)
    segs, pars, off = [], [], 0
    for li, steps in enumerate(levels):
        n = int(level_sizes[li + 1])
        p, c = parent[off : off + n], control[off : off + n]
        off += n
        seg = _roll_segment(last[p], acc[c], klev[c], steps, sc.dt_s, sc.limits)
        last = seg[:, -1]
        segs.append(seg)
        pars.append(p)
    M = int(level_sizes[-1])
    out = np.empty((M, sc.n_steps + 1, 4))
    idx = np.arange(M)
    k = sc.n_steps + 1
    for li in range(len(levels) - 1, -1, -1):
        steps = levels[li]
        place_segments(out, segs[li], idx, k - steps)
        k -= steps
        idx = pars[li][idx]
    out[:, 0] = np.asarray(roots, dtype=float)[idx]
    return out, idx

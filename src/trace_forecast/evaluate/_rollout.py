"""The Γ* lattice rollout: the controls (acceleration × curvature level, plus the map's lane
curvatures), segment lengths, and the regeneration of members from the BFS tree (what the compact
cache entries store; see :mod:`.groundtruth`)."""

from __future__ import annotations

import numpy as np

from ..kinematics import limits_vector, wrap_angle
from ..scenario.scenario import Limits, Scenario
from ..scenario.schema import LatticeSpec


def segment_steps(n_steps: int, segments: int) -> list[int]:
    """Steps per segment: ``n_steps`` split as evenly as possible, longer segments first."""
    segments = min(segments, n_steps)
    base, extra = divmod(n_steps, segments)
    return [base + (1 if i < extra else 0) for i in range(segments)]


# A lane bend enters the lattice when its centre line turns by at least this much per metre
# (radius <= 500 m) at two or more consecutive vertices: a sampled curve, not a single kink.
_MIN_LANE_CURVATURE_1PM = 2e-3


def lane_curvatures(sc: Scenario) -> np.ndarray:
    """The map's own curves [1/m]: per lane or channel, the median curvature of each run of
    consecutive centre-line vertices that turn the same way by at least ``2e-3`` 1/m (one value per
    run; a single kink is not a curve), with both signs (a curve can be driven either way or
    mirrored by a manoeuvre), rounded to 1e-4 1/m, within the tightest legal curvature; sorted."""
    out: set[float] = set()
    kmax = sc.limits.max_curvature_1pm
    for lane in sc.lanes:
        c = np.asarray(lane.centerline, dtype=float)
        if len(c) < 4:
            continue
        d = np.diff(c, axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        turn = wrap_angle(np.diff(np.arctan2(d[:, 1], d[:, 0])))
        kap = turn / np.maximum(0.5 * (seg[:-1] + seg[1:]), 1e-9)
        sign = np.where(np.abs(kap) >= _MIN_LANE_CURVATURE_1PM, np.sign(kap), 0.0)
        start = 0
        for i in range(1, len(sign) + 1):
            if i == len(sign) or sign[i] != sign[start]:
                if sign[start] != 0 and i - start >= 2:
                    k = float(np.median(np.abs(kap[start:i])))
                    out.add(round(min(k, kmax), 4))
                start = i
    return np.array(sorted({s * k for k in out for s in (-1.0, 1.0)}), dtype=float)


def _controls(sc: Scenario, lattice: LatticeSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every control of the lattice, accel-major: ``(accel [m/s²], curvature level, fixed
    curvature [1/m])``. The levels (× the tightest legal curvature at the step's speed) come
    first, then the map's lane curvatures (:func:`lane_curvatures`, level 0)."""
    lim = sc.limits
    acc = np.array(
        [a * (lim.max_accel_mps2 if a >= 0 else lim.max_decel_mps2) for a in lattice.accel_levels]
    )
    lev = np.asarray(lattice.curvature_levels, dtype=float)
    fixed = lane_curvatures(sc)
    klev = np.r_[lev, np.zeros(len(fixed))]
    kabs = np.r_[np.zeros(len(lev)), fixed]
    aa = np.repeat(acc, len(klev))
    return aa, np.tile(klev, len(acc)), np.tile(kabs, len(acc))


def _roll_segment(
    start: np.ndarray,
    accel: np.ndarray,
    klevel: np.ndarray,
    steps: int,
    dt_s: float,
    lim: Limits,
    kabs: np.ndarray | None = None,
) -> np.ndarray:
    """``start (B, 4)`` → ``(B, steps, 4)`` new waypoints under constant (accel, curvature level,
    fixed curvature ``kabs`` [1/m], default 0)."""
    from ._lattice_kernels import roll_segments

    accel = np.ascontiguousarray(accel, dtype=float)
    kabs = np.zeros(len(accel)) if kabs is None else np.ascontiguousarray(kabs, dtype=float)
    return roll_segments(
        np.ascontiguousarray(start, dtype=float),
        accel,
        np.ascontiguousarray(klevel, dtype=float),
        kabs,
        int(steps),
        float(dt_s),
        limits_vector(lim),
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
    acc, klev, kabs = _controls(sc, lattice)
    parent = np.asarray(parent, dtype=np.int64)
    control = np.asarray(control, dtype=np.int64)
    last = np.asarray(roots, dtype=float)
    segs, pars, off = [], [], 0
    for li, steps in enumerate(levels):
        n = int(level_sizes[li + 1])
        p, c = parent[off : off + n], control[off : off + n]
        off += n
        seg = _roll_segment(last[p], acc[c], klev[c], steps, sc.dt_s, sc.limits, kabs[c])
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

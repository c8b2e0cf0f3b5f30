"""Ground truth Γ*(t): every lattice trajectory from a state consistent with Ω(t) that satisfies F.

Enumeration (docs/protocol.md, "Ground truth"):

* **roots** — one position: the start every method gets (the estimate moved to the nearest legal
  position inside the observation gate, :func:`~trace_forecast.observe.estimate.legal_start`;
  the estimate itself where it is legal), with ``heading_samples`` headings evenly spread over
  ``heading ± gate_sigmas · heading_sigma`` and ``speed_samples`` speeds over
  ``speed ± gate_sigmas · speed_sigma`` (the observation gate, clipped to the limits; duplicates
  after clipping dropped); if no lattice trajectory survives from there, the other positions of
  the gate are tried, nearest first (:func:`gate_offsets`);
* **control lattice** — the horizon (``scenario.n_steps`` steps) is cut into ``segments`` segments;
  each segment holds one (acceleration, curvature) pair: ``accel level × max accel`` (× max decel
  when negative) and ``curvature level × the tightest legal curvature at the step's mean speed``,
  i.e. ``min(1 / min_turn_radius, max_yaw_rate / v)`` (a plain ``× 1 / min_turn_radius`` would be
  clipped to the same yaw-rate-limited turn at most car speeds, collapsing the levels); plus, per
  acceleration, the map's own lane curvatures (±, :func:`~._rollout.lane_curvatures`) as fixed
  curvatures, so a car can follow a curved lane (T5's slip lane) and not only approximate it;
* **BFS** — level by level: every node is continued with every control pair through the one
  kinematic model (:func:`~trace_forecast.sim.kinematics.arc_step`); children that violate F are
  pruned (the world model checks the whole prefix from ``t0_s``, so rules that depend on the
  encounter geometry at ``t0_s`` see it; F is per transition, so pruning a prefix is exact); the
  survivors are deduplicated on an (x, y, heading, speed) grid of their end states, keeping the
  first in BFS order;
* Γ* is the set of surviving full-length leaves.

Results are cached on disk (``TRACE_FORECAST_CACHE`` or ``~/.cache/trace-forecast``) as ``.npz``
keyed by scenario id + spec hash + rounded estimate + lattice; loaded with ``allow_pickle=False``.
An entry stores the BFS tree (per node: parent index, control-pair index; ~6 bytes per member)
and the roots; loading regenerates the members with the same rollout, bit-identical, checked
against a fingerprint (:mod:`._store`; older float64 entries are still read).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import StateEstimate
from ..observe.estimate import gate_offsets, legal_offsets
from ..scenario.scenario import Scenario
from ..scenario.schema import LatticeSpec
from ..sim.kinematics import wrap_angle
from ._cache import _load, _rounded, _save, _spec_hash, cache_root, config_hash
from ._rollout import _controls, _roll_segment, rollout_tree, segment_steps
from ._store import _entry_members, _members_from_entry

__all__ = [
    "GroundTruth",
    "default_world",
    "enumerate_lattice",
    "first_feasible_per_cell",
    "gate_offsets",
    "ground_truth",
    "initial_roots",
    "rollout_tree",
    "root_offsets",
    "segment_steps",
]


@dataclass(frozen=True)
class GroundTruth:
    """Γ* for one measurement update.

    Attributes:
        trajectories: ``(M, T+1, 4)`` [x m, y m, heading rad, speed m/s] on ``t0_s + k * dt_s``.
        t0_s: the update time (the estimate's time) [s].
        dt_s: the scenario's step [s].
        epsilon_m: the scenario's coverage radius ε [m].
        seconds: wall time of this call [s] (a cache hit only loads).
        roots: ``(R, 4)`` the initial states the lattice started from.
        config_hash: the cache key (scenario id, spec, rounded estimate, lattice, code version).
        build_seconds: wall time of the enumeration itself [s] (stored with the cache entry).
        cached: True when this came from the disk cache.
        level_sizes: surviving nodes after each BFS level (roots first).
        root_index: ``(M,)`` which root each member starts from.
        position_offset_m: (dx, dy) the roots were moved from the estimate's position [m]; (0, 0)
            unless noise put the estimate where it is not legal (the methods' start moves by the
            same offset, :func:`~trace_forecast.observe.estimate.legal_start`) or where Γ* is
            empty (see :func:`ground_truth`).
    """

    trajectories: np.ndarray
    t0_s: float
    dt_s: float
    epsilon_m: float
    seconds: float
    roots: np.ndarray
    config_hash: str
    build_seconds: float = 0.0
    cached: bool = False
    level_sizes: tuple[int, ...] = ()
    root_index: np.ndarray | None = None
    position_offset_m: tuple[float, float] = (0.0, 0.0)

    def __len__(self) -> int:
        return int(self.trajectories.shape[0])

    @property
    def size(self) -> int:
        return len(self)


_WORLDS: dict[str, Any] = {}


def default_world(sc: Scenario) -> Any:
    """The scenario's :class:`~trace_forecast.world.model.WorldModel`, built once per spec."""
    key = _spec_hash(sc)
    if key not in _WORLDS:
        from ..world.model import WorldModel  # imported lazily: it compiles numba kernels

        _WORLDS[key] = WorldModel(sc)
    return _WORLDS[key]


def _is_standard_world(world: Any, sc: Scenario) -> bool:
    """True for a default-configured WorldModel of this very spec: its Γ* is the cached one."""
    from ..world.model import WorldConfig, WorldModel

    own = getattr(world, "scenario", None)
    return (
        isinstance(world, WorldModel)
        and own is not None
        and world.config == WorldConfig()
        and _spec_hash(own) == _spec_hash(sc)
    )


def _spread(center: float, half_width: float, n: int) -> np.ndarray:
    if n <= 1 or half_width <= 0:
        return np.array([center])
    return center + np.linspace(-half_width, half_width, n)


def initial_roots(
    sc: Scenario,
    estimate: StateEstimate,
    lattice: LatticeSpec,
    offsets: np.ndarray | None = None,
) -> np.ndarray:
    """``(R, 4)`` initial states covering the observation gate of ŝ(t).

    Positions: the estimate's plus ``offsets`` [m] (default none); headings: ``heading_samples``
    values over ``h ± gate_sigmas · σ_h``; speeds: ``speed_samples`` over ``v ± gate_sigmas · σ_v``
    clipped to the speed limits (coinciding samples dropped). Position-major order.
    """
    lim = sc.limits
    gate = float(sc.spec.observation.gate_sigmas)
    x, y, h, v = (float(c) for c in np.asarray(estimate.state, dtype=float)[:4])
    hs = _spread(h, gate * float(estimate.heading_sigma_rad), lattice.heading_samples)
    vs = np.clip(
        _spread(v, gate * float(estimate.speed_sigma_mps), lattice.speed_samples),
        lim.min_speed_mps,
        lim.max_speed_mps,
    )
    vs = np.unique(np.round(vs, 12))  # clipping can make samples coincide
    hh, vv = np.meshgrid(wrap_angle(hs), vs, indexing="ij")
    off = np.zeros((1, 2)) if offsets is None else np.asarray(offsets, float).reshape(-1, 2)
    P, n = len(off), hh.size
    return np.c_[
        np.repeat(x + off[:, 0], n),
        np.repeat(y + off[:, 1], n),
        np.tile(hh.ravel(), P),
        np.tile(vv.ravel(), P),
    ]


def root_offsets(sc: Scenario, estimate: StateEstimate, world: Any) -> np.ndarray:
    """``(1, 2)`` the root position [m] relative to ŝ(t): the start every method gets
    (:func:`~trace_forecast.observe.estimate.legal_start`: the nearest legal position inside the
    observation gate); zeros where nothing in the gate is legal (Γ* is then empty).

    One position, not a spread over the gate: the gate's radius (3 σ = 0.9 m for the cars, 1.5 m
    for the boats) is at or below the dedup cell and far below ε, so roots spread over it mostly
    add near-duplicate members (measured: |Γ*| ×1.1–2.7, no update gained the truth;
    docs/protocol.md).
    """
    start = legal_offsets(sc, estimate, world)
    return start[:1] if len(start) else np.zeros((1, 2))


def _dedup_keys(states: np.ndarray, lattice: LatticeSpec) -> np.ndarray:
    """One int64 key per end state ``(B, 4)`` on the (x, y, heading, speed) dedup grid."""
    nh = max(1, int(np.ceil(360.0 / lattice.dedup_heading_deg)))
    kx = np.floor(states[:, 0] / lattice.dedup_cell_m).astype(np.int64)
    ky = np.floor(states[:, 1] / lattice.dedup_cell_m).astype(np.int64)
    kh = np.floor((wrap_angle(states[:, 2]) + np.pi) / np.radians(lattice.dedup_heading_deg))
    kh = np.mod(kh.astype(np.int64), nh)
    kv = np.floor(states[:, 3] / lattice.dedup_speed_mps).astype(np.int64)
    kx -= kx.min()
    ky -= ky.min()
    kv -= kv.min()
    ny, nv = int(ky.max()) + 1, int(kv.max()) + 1
    return ((kx * ny + ky) * nh + kh) * nv + kv


_FULL_ROUNDS = 2  # cells settled one candidate at a time before checking all the rest at once
_CHUNK = 65536  # children per world-model call (bounds the prefix copies in memory)


def _check(
    world: Any,
    prefix: np.ndarray,
    seg: np.ndarray,
    parent: np.ndarray,
    cand: np.ndarray,
    t0_s: float,
) -> np.ndarray:
    """Feasibility of children ``cand`` (indices into ``seg`` / ``parent``): whole prefix from t0."""
    out = np.empty(len(cand), dtype=bool)
    for i in range(0, len(cand), _CHUNK):
        c = cand[i : i + _CHUNK]
        batch = np.concatenate([prefix[parent[c]], seg[c]], axis=1)
        out[i : i + _CHUNK] = np.asarray(world.feasible_mask(batch, t0_s)[0], dtype=bool)
    return out


def first_feasible_per_cell(
    keys: np.ndarray, is_feasible: Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """For each distinct key, the first index (in index order) whose candidate is feasible.

    The same answer as "check every candidate, then keep the first feasible one per cell", with
    far fewer checks: each cell's candidates are tried one at a time for ``_FULL_ROUNDS`` rounds
    (most cells are settled by their first), then the unsettled rest all at once. Returns the
    chosen indices, sorted.
    """
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(keys, kind="stable")  # stable: BFS order inside a cell
    sk = keys[order]
    new = np.r_[True, sk[1:] != sk[:-1]]
    gstart = np.flatnonzero(new)
    gid = np.cumsum(new) - 1
    rank = np.arange(len(sk)) - gstart[gid]
    chosen = np.full(len(gstart), -1, dtype=np.int64)
    for r in range(_FULL_ROUNDS):
        pos = np.flatnonzero((rank == r) & (chosen[gid] < 0))
        if len(pos) == 0:
            break
        ok = is_feasible(order[pos])
        chosen[gid[pos[ok]]] = order[pos[ok]]
    pos = np.flatnonzero((rank >= _FULL_ROUNDS) & (chosen[gid] < 0))
    if len(pos):
        pos = pos[is_feasible(order[pos])]
        if len(pos):
            # pos is sorted by (cell, BFS order): a cell's first is where the cell id changes.
            firsts = pos[np.r_[True, gid[pos[1:]] != gid[pos[:-1]]]]
            chosen[gid[firsts]] = order[firsts]
    return np.sort(chosen[chosen >= 0])


def enumerate_lattice(
    sc: Scenario,
    roots: np.ndarray,
    t0_s: float,
    world: Any,
    lattice: LatticeSpec,
    progress: Callable[[int, int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """BFS over the lattice; returns ``(leaves (M, T+1, 4), root_index (M,), level_sizes)``."""
    leaves, root_idx, _, sizes = _enumerate(sc, roots, t0_s, world, lattice, progress)
    return leaves, root_idx, sizes


def _enumerate(
    sc: Scenario,
    roots: np.ndarray,
    t0_s: float,
    world: Any,
    lattice: LatticeSpec,
    progress: Callable[[int, int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray], tuple[int, ...]]:
    """:func:`enumerate_lattice` plus the BFS tree ``(parent, control)``: for every surviving
    node of levels 1.. (concatenated in level order), its parent's index in the level before and
    its control-pair index (into :func:`_controls`); what :func:`rollout_tree` regenerates from."""
    lim, dt = sc.limits, sc.dt_s
    acc, klev, kabs = _controls(sc, lattice)
    C = acc.size
    # Roots are not checked on their own: waypoint 0 is part of every prefix the world model sees.
    prefix = np.asarray(roots, dtype=float)[:, None, :]  # (N, 1, 4)
    root_idx = np.arange(len(roots), dtype=np.int64)
    levels = segment_steps(sc.n_steps, lattice.segments)
    parents, ctrls = [], []
    sizes = [len(prefix)]
    for li, steps in enumerate(levels):
        if len(prefix) == 0:
            break
        n = len(prefix)
        start = np.repeat(prefix[:, -1], C, axis=0)
        seg = _roll_segment(
            start, np.tile(acc, n), np.tile(klev, n), steps, dt, lim, np.tile(kabs, n)
        )
        parent = np.repeat(np.arange(n), C)

        def feasible(c, prefix=prefix, seg=seg, parent=parent):
            return _check(world, prefix, seg, parent, c, t0_s)

        keep = first_feasible_per_cell(_dedup_keys(seg[:, -1], lattice), feasible)
        prefix = np.concatenate([prefix[parent[keep]], seg[keep]], axis=1)
        root_idx = root_idx[parent[keep]]
        # kept child k of the level is node k // C of the level before, under control k % C
        parents.append((keep // C).astype(np.int64))
        ctrls.append((keep % C).astype(np.int64))
        sizes.append(len(prefix))
        if progress is not None:
            progress(li + 1, len(levels), len(prefix))
    none = [np.zeros(0, np.int64)]
    tree = (np.concatenate(parents + none), np.concatenate(ctrls + none))
    if len(prefix) == 0 or prefix.shape[1] != sc.n_steps + 1:  # pruned to nothing
        return np.zeros((0, sc.n_steps + 1, 4)), np.zeros(0, np.int64), tree, tuple(sizes)
    return np.ascontiguousarray(prefix), root_idx, tree, tuple(sizes)


def ground_truth(
    scenario: Scenario,
    estimate: StateEstimate,
    *,
    cache_dir: str | os.PathLike | None = None,
    world: Any = None,
    use_cache: bool = True,
    progress: Callable[[int, int, int], None] | None = None,
) -> GroundTruth:
    """Γ* for one measurement update (see the module docstring for the enumeration).

    Args:
        scenario: the compiled scenario; its ``spec.evaluation`` gives ε and the lattice.
        estimate: ŝ(t) with its sigmas; Γ* starts at ``estimate.t_s`` and spans ``n_steps`` steps
            (the rolling horizon of docs/decisions.md).
        cache_dir: cache folder (default ``$TRACE_FORECAST_CACHE`` or ``~/.cache/trace-forecast``).
        world: anything with ``feasible_mask(batch, t0_s) -> (feasible (B,), first_step (B,))``;
            default the scenario's :class:`~trace_forecast.world.model.WorldModel`. Anything but a
            default-configured WorldModel of the same spec is not part of the cache key, so it
            bypasses the cache.
        use_cache: False to always enumerate (nothing is read or written).
        progress: called ``(level, n_levels, surviving_nodes)`` after each BFS level.
    """
    t_start = time.perf_counter()
    ev = scenario.spec.evaluation
    est = _rounded(estimate)
    key = config_hash(scenario, est)
    cacheable = use_cache and (world is None or _is_standard_world(world, scenario))
    folder = cache_root(cache_dir) / "groundtruth"
    # Compact entries get their own name: code from before them reads only the legacy name
    # (float64 members), which this code still reads but no longer writes.
    path = folder / f"{scenario.id}-{key}.tree.npz"
    legacy = folder / f"{scenario.id}-{key}.npz"
    data = (_load(path, key) or _load(legacy, key)) if cacheable else None
    if data is not None:
        got = _members_from_entry(scenario, data)
        if got is not None:
            return GroundTruth(
                trajectories=got[0],
                t0_s=float(data["t0_s"]),
                dt_s=scenario.dt_s,
                epsilon_m=ev.epsilon_m,
                seconds=time.perf_counter() - t_start,
                roots=data["roots"],
                config_hash=key,
                build_seconds=float(data["build_seconds"]),
                cached=True,
                level_sizes=tuple(int(s) for s in data["level_sizes"]),
                root_index=got[1],
                position_offset_m=(float(data["offset"][0]), float(data["offset"][1])),
            )
    w = world if world is not None else default_world(scenario)
    t_build = time.perf_counter()
    lat = ev.lattice
    offs = root_offsets(scenario, est, w)
    roots = initial_roots(scenario, est, lat, offs)
    leaves, root_idx, tree, sizes = _enumerate(scenario, roots, est.t_s, w, lat, progress)
    if not len(leaves):
        # Nothing survives from the legal start (e.g. every continuation soon leaves the road):
        # try the other positions of the gate, nearest first; still states consistent with Ω(t).
        tried = offs[0].copy()
        for off in gate_offsets(est, scenario.spec.observation.gate_sigmas):
            if np.array_equal(off, tried):
                continue
            offs = off[None]
            roots = initial_roots(scenario, est, lat, offs)
            leaves, root_idx, tree, sizes = _enumerate(scenario, roots, est.t_s, w, lat, progress)
            if len(leaves):
                break
    offset = (float(offs[0, 0]), float(offs[0, 1]))
    build = time.perf_counter() - t_build
    if cacheable:
        _save(
            path,
            **_entry_members(scenario, leaves, roots, root_idx, tree, sizes),
            roots=roots,
            t0_s=np.float64(est.t_s),
            build_seconds=np.float64(build),
            level_sizes=np.asarray(sizes, dtype=np.int64),
            config_hash=np.str_(key),
            offset=np.asarray(offset),
        )
    return GroundTruth(
        trajectories=leaves,
        t0_s=est.t_s,
        dt_s=scenario.dt_s,
        epsilon_m=ev.epsilon_m,
        seconds=time.perf_counter() - t_start,
        roots=roots,
        config_hash=key,
        build_seconds=build,
        cached=False,
        level_sizes=sizes,
        root_index=root_idx,
        position_offset_m=offset,
    )

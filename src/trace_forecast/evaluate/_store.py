"""Γ* cache entries: the members stored as their BFS tree (a few bytes per member) and
regenerated on load, bit-identically, or as float64 where regeneration would not be exact."""

from __future__ import annotations

import numpy as np

from ..scenario.scenario import Scenario
from ._cache import fingerprint
from ._rollout import rollout_tree


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-for-bit equality of two float64 arrays (unlike ==, -0.0 and 0.0 differ), no copies."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))


def _entry_members(
    sc: Scenario,
    leaves: np.ndarray,
    roots: np.ndarray,
    root_idx: np.ndarray,
    tree: tuple[np.ndarray, np.ndarray],
    sizes: tuple[int, ...],
) -> dict[str, np.ndarray]:
    """What a cache entry stores of the members: the BFS tree (parent index + control index per
    node, a few bytes per member) when it regenerates them bit-identically here, else the float64
    members themselves."""
    fp = fingerprint(leaves)
    parent, control = tree
    again, ri = rollout_tree(sc, roots, sizes, parent, control, sc.spec.evaluation.lattice)
    if _same_bits(again, leaves) and np.array_equal(ri, root_idx):
        pdt = np.uint16 if max(sizes, default=0) <= 65536 else np.uint32
        cdt = np.uint8 if control.max(initial=0) < 256 else np.uint16
        return {
            "tree_parent": parent.astype(pdt),
            "tree_control": control.astype(cdt),
            "fingerprint": fp,
        }
    return {"root_index": root_idx, "trajectories": leaves, "fingerprint": fp}


def _members_from_entry(
    sc: Scenario, data: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(members, root_index)`` of a cache entry (either form); None when regeneration does not
    reproduce the stored fingerprint (e.g. written by another build: the entry is recomputed)."""
    if "trajectories" in data:  # full float64 (older entries, or regeneration was not exact)
        return data["trajectories"], data["root_index"].astype(np.int64)
    sizes = tuple(int(s) for s in data["level_sizes"])
    traj, ri = rollout_tree(
        sc,
        data["roots"],
        sizes,
        data["tree_parent"],
        data["tree_control"],
        sc.spec.evaluation.lattice,
    )
    if not np.array_equal(fingerprint(traj), data["fingerprint"]):
        return None
    return traj, ri

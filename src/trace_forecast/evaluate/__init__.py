"""Evaluation: the ground truth Γ* (:mod:`.groundtruth`) and the metrics (:mod:`.metrics`).

Names resolve lazily so importing the package does not load numba.
"""

from __future__ import annotations

from .._lazy import lazy_getattr

_LAZY = {
    "GroundTruth": "groundtruth",
    "ground_truth": "groundtruth",
    "coverage": "metrics",
    "covered_mask": "metrics",
    "oracle_coverage": "metrics",
    "oracle_curve": "metrics",
    "greedy_cover": "metrics",
    "invalid_fraction": "metrics",
    "hit": "metrics",
    "min_ade_fde": "metrics",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY, globals())

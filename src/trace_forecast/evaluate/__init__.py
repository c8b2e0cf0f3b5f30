"""Evaluation: the ground truth Γ* (:mod:`.groundtruth`) and the metrics (:mod:`.metrics`).

Names resolve lazily so importing the package does not load numba.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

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


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'trace_forecast.evaluate' has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value

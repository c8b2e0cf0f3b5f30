"""The world model: kinematic, map and rule feasibility F of trajectory batches (docs/world.md)."""

from __future__ import annotations

from typing import Any

__all__ = ["WorldConfig", "WorldModel"]


def __getattr__(name: str) -> Any:
    # Lazy, so importing the package does not load numba until a model is built.
    if name in __all__:
        from . import model

        return getattr(model, name)
    raise AttributeError(f"module 'trace_forecast.world' has no attribute {name!r}")

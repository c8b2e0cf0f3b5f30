"""Forecasting strategies over the shared slots: CoT, GIoT, ToT, TRACE and model-based baselines.

Import :func:`~trace_forecast.reasoning.registry.make_strategy` to build one by name.
"""

from __future__ import annotations

from .base import Strategy, UpdateContext, UpdateResult
from .registry import METHODS, make_strategy

__all__ = ["METHODS", "Strategy", "UpdateContext", "UpdateResult", "make_strategy"]

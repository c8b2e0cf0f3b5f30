"""Observations Ω(t) and the state estimate ŝ(t)."""

from .estimate import estimate_state

__all__ = ["estimate_state"]

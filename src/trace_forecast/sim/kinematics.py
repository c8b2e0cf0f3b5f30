"""Re-export of :mod:`trace_forecast.kinematics`, where the one kinematic model now lives.

Kept so that ``from trace_forecast.sim.kinematics import rollout`` (and the other historical
names) keeps working; new code imports :mod:`trace_forecast.kinematics`.
"""

from __future__ import annotations

from ..kinematics import (
    MIN_ARC_M,
    arc_step,
    clip_controls,
    derive_states,
    invert,
    limits_vector,
    rollout,
    rollout_compiled,
    step,
    wrap,
    wrap_angle,
)

__all__ = [
    "MIN_ARC_M",
    "arc_step",
    "clip_controls",
    "derive_states",
    "invert",
    "limits_vector",
    "rollout",
    "rollout_compiled",
    "step",
    "wrap",
    "wrap_angle",
]

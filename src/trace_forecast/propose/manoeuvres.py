"""Re-export of the offline proposer's manoeuvre model, now the package
:mod:`trace_forecast.propose.backends.offline` (routes, encounter, scene, candidates, sampling,
pursuit). Kept so that imports of ``trace_forecast.propose.manoeuvres`` keep working.
"""

from __future__ import annotations

from .backends.offline.candidates import FAMILIES, Candidates, F
from .backends.offline.pursuit import believed_limits, invert_controls, simulate, smoothstep
from .backends.offline.routes import Route, successor_chains
from .backends.offline.sampling import (
    family_weights,
    nominal,
    right_setup,
    sample_prior,
    start_offset,
)
from .backends.offline.scene import COMFORT_ACCEL_MPS2, SceneContext, read_scene, speed_scale

__all__ = [
    "COMFORT_ACCEL_MPS2",
    "FAMILIES",
    "Candidates",
    "F",
    "Route",
    "SceneContext",
    "believed_limits",
    "family_weights",
    "invert_controls",
    "nominal",
    "read_scene",
    "right_setup",
    "sample_prior",
    "simulate",
    "smoothstep",
    "speed_scale",
    "start_offset",
    "successor_chains",
]

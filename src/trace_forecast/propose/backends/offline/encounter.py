"""The offline proposer's reading of the COLREG encounter with the observer (its own, by design).

It classifies the observer *as a VLM would read the picture*: head-on when the observer is within
``head_on_bearing_deg`` of the target's bow on a course within ``reciprocal_deg`` of the
reciprocal; give way when, not head-on, the observer is on the starboard side forward of
``give_way_bearing_deg`` (Rule 15's "crossing from starboard" read off the bearing alone). The
tolerances are the prior's (``encounter:`` in ``prior-v1.yaml``: 20°, 20°, 112.5°), passed
explicitly.

Why not the world model's classifier (``world/kernels.py``, ``WorldModel.encounters``): F's is
a different criterion, not the same one with other numbers: it requires a risk of collision
(closing, CPA within ``cpa_m`` inside the look-ahead), tests each vessel within the sector of
the *other's* bow (not a reciprocal course), and splits overtaking from crossing. Reusing it
would change the proposals (docs/offline.md), and the offline proposer must not consult the
world model at all (it plays a VLM that only sees the scene; tests/test_offline_proposer.py
guards that it imports nothing from ``world`` or ``evaluate``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ....kinematics import wrap
from .prior import EncounterTolerances


@dataclass(frozen=True)
class Encounter:
    """The observer relative to the target: bearing from the bow [rad] (+ = port), range [m],
    and the two classes the prior reacts to."""

    bearing_rad: float
    range_m: float
    head_on: bool
    give_way: bool


def classify_encounter(
    target: np.ndarray, observer: np.ndarray, tol: EncounterTolerances
) -> Encounter:
    """``target (4,)``, ``observer (>=3,)`` [x m, y m, heading rad, ...] → :class:`Encounter`."""
    rel = observer[:2] - target[:2]
    h = float(target[2])
    bearing = float(wrap(math.atan2(rel[1], rel[0]) - h))
    reciprocal = abs(float(wrap(observer[2] - h + math.pi))) < math.radians(tol.reciprocal_deg)
    head_on = abs(bearing) < math.radians(tol.head_on_bearing_deg) and reciprocal
    give_way = (not head_on) and -math.radians(tol.give_way_bearing_deg) < bearing < 0.0
    return Encounter(bearing, float(np.hypot(*rel)), head_on, give_way)

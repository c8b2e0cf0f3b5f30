"""Manoeuvre families and the candidate batch (parameter vectors, one row per candidate)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FAMILIES: tuple[str, ...] = (
    "keep",  # keep lane / channel / course and speed
    "slow",  # slow down on the same path
    "speed_up",  # speed up on the same path
    "stop",  # come to (near) standstill
    "shift_starboard",  # lateral shift to starboard / right, same path
    "shift_port",  # lateral shift to port / left, same path
    "alter_starboard",  # open-loop course alteration to starboard
    "alter_port",  # open-loop course alteration to port
    "branch",  # follow another lane / channel at a junction
    "imitate",  # replay the controls of a feedback example from here
)


F = {name: i for i, name in enumerate(FAMILIES)}


@dataclass
class Candidates:
    """A batch of M manoeuvre parameter vectors (all arrays ``(M,)`` unless noted)."""

    family: np.ndarray  # int index into FAMILIES
    route: np.ndarray  # int index into SceneContext.routes
    offset_m: np.ndarray  # final lateral offset from the route [m], + = port / left
    dv_mps: np.ndarray  # final speed change [m/s]
    turn_rad: np.ndarray  # open-loop course change [rad], + = port
    t_on: np.ndarray  # onset, fraction of the segment
    ramp: np.ndarray  # duration of the change, fraction of the segment
    lookahead: np.ndarray  # pure-pursuit lookahead factor (x nominal)
    slop: np.ndarray  # believed-limit factor (1 = the true limits)
    prior: np.ndarray  # prior weight of each candidate (unnormalised)
    controls: np.ndarray | None = None  # (M, H, 2) open-loop controls for "imitate", else None
    # Re-estimated start speed offset [m/s], reached at once (recorded targets: the estimated
    # speed is uncertain by its sigma); None = 0 for every candidate.
    dv0_mps: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.family)

    @staticmethod
    def concat(parts: list[Candidates], horizon: int) -> Candidates:
        def cat(name):
            return np.concatenate([getattr(c, name) for c in parts])

        ctrl = np.concatenate(
            [
                c.controls if c.controls is not None else np.full((len(c), horizon, 2), np.nan)
                for c in parts
            ]
        )
        names = (
            "family",
            "route",
            "offset_m",
            "dv_mps",
            "turn_rad",
            "t_on",
            "ramp",
            "lookahead",
            "slop",
            "prior",
        )
        dv0 = np.concatenate(
            [c.dv0_mps if c.dv0_mps is not None else np.zeros(len(c)) for c in parts]
        )
        return Candidates(**{n: cat(n) for n in names}, controls=ctrl, dv0_mps=dv0)

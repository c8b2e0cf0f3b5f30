"""The scenario's rules as flat parameter arrays for the kernels, with their defaults and checks.

Every rule parameter has a documented default (docs/world.md). An unknown parameter name is an
error (a misspelt ``max_port_deg`` must not silently fall back to the default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..scenario.scenario import Scenario

# COLREG encounter parameters shared by r13, r14, r15 and r17 (each rule reads its own copy).
_ENCOUNTER = {
    "range_m": 50.0,  # encounter only when the initial range is at most this [m]
    "cpa_m": None,  # ... and the predicted closest approach is at most this [m]; default range_m / 2
    "head_on_sector_deg": 6.0,  # head-on: each within this of the other's bow [deg]
    "overtaking_deg": 112.5,  # overtaking: |relative bearing from the overtaken bow| >= this [deg]
}

DEFAULTS: dict[str, dict[str, float | None]] = {
    "sep.observer": {"min_sep_m": 5.0},
    "colreg.r13": {**_ENCOUNTER, "clear_m": 5.0},
    "colreg.r14": {**_ENCOUNTER, "max_port_deg": 5.0},
    "colreg.r15": {**_ENCOUNTER, "ahead_m": 20.0},
    "colreg.r17": {**_ENCOUNTER, "max_port_deg": 5.0},
    "colreg.r9": {"port_tolerance_m": 0.0},
    "road.wrong_way": {"max_contraflow_s": 0.0},
    "road.oncoming_lane": {"max_contraflow_s": 0.0},
}

# Index of each COLREG rule in the (4, 7) encounter parameter array the kernels read.
COLREG_ROWS = ("colreg.r13", "colreg.r14", "colreg.r15", "colreg.r17")


@dataclass(frozen=True)
class RuleArrays:
    """Rule parameters in kernel form (angles in radians).

    ``colreg[i]`` for rule ``COLREG_ROWS[i]``: enabled, range_m, cpa_m, head_on_rad,
    overtaking_rad, rule value (clear_m | max_port_rad | ahead_m | max_port_rad), unused.
    """

    sep_enabled: bool
    min_sep_m: float
    colreg: np.ndarray  # (4, 7)
    r9_enabled: bool
    port_tolerance_m: float
    contraflow_enabled: bool
    max_contraflow_s: float


def rule_params(sc: Scenario) -> dict[str, dict[str, float]]:
    """Each rule of ``sc`` with its parameters filled from the defaults; raises on unknown names."""
    out: dict[str, dict[str, float]] = {}
    for i, r in enumerate(sc.rules):
        known = DEFAULTS[r.id]
        bad = sorted(set(r.params) - set(known))
        if bad:
            raise ScenarioError(
                sc.source or sc.id,
                f"rules[{i}].params",
                f"unknown parameter(s) {', '.join(bad)} for rule {r.id}; "
                f"known: {', '.join(sorted(known))} (see docs/world.md)",
            )
        p = {k: v for k, v in known.items() if v is not None}
        p.update(r.params)
        if "cpa_m" in known and "cpa_m" not in r.params:
            p["cpa_m"] = 0.5 * p["range_m"]
        out[r.id] = {k: float(v) for k, v in p.items()}
    return out


def compile_rules(sc: Scenario) -> RuleArrays:
    """Flatten :func:`rule_params` for the kernels."""
    p = rule_params(sc)
    colreg = np.zeros((4, 7))
    for i, rid in enumerate(COLREG_ROWS):
        if rid not in p:
            continue
        q = p[rid]
        value = {
            "colreg.r13": q.get("clear_m", 0.0),
            "colreg.r14": math.radians(q.get("max_port_deg", 0.0)),
            "colreg.r15": q.get("ahead_m", 0.0),
            "colreg.r17": math.radians(q.get("max_port_deg", 0.0)),
        }[rid]
        colreg[i] = (
            1.0,
            q["range_m"],
            q["cpa_m"],
            math.radians(q["head_on_sector_deg"]),
            math.radians(q["overtaking_deg"]),
            value,
            0.0,
        )
    cf = p.get("road.oncoming_lane") or p.get("road.wrong_way")
    return RuleArrays(
        sep_enabled="sep.observer" in p,
        min_sep_m=p.get("sep.observer", {}).get("min_sep_m", 0.0),
        colreg=colreg,
        r9_enabled="colreg.r9" in p,
        port_tolerance_m=p.get("colreg.r9", {}).get("port_tolerance_m", 0.0),
        contraflow_enabled=cf is not None,
        max_contraflow_s=(cf or {}).get("max_contraflow_s", 0.0),
    )

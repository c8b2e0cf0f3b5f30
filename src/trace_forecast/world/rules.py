"""The scenario's rules as flat parameter arrays for the kernels, with their defaults and checks.

Every rule parameter has a documented default (docs/world.md). An unknown parameter name is an
error (a misspelt ``max_port_deg`` must not silently fall back to the default), and so is a rule
listed twice.

COLREG steering rules (13, 14, 15, 17) apply on every marine task whether its file lists them or
not: the encounter that is classified decides which one binds (docs/world.md, "COLREG
encounters"). A rule the file does not list takes its encounter parameters from the first COLREG
rule it does list (the encounter is one situation, whichever rule then binds) and its own value
from the defaults; ``{id: colreg.r15, enabled: false}`` switches one off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..scenario.scenario import Scenario

# COLREG encounter parameters shared by r13, r14, r15 and r17 (each rule reads its own copy).
_ENCOUNTER: dict[str, float | None] = {
    "range_m": math.inf,  # optional gate: encounter only if the range at waypoint 0 is <= this [m]
    "cpa_m": None,  # risk of collision: predicted closest approach <= this [m]; range_m / 2, else 25
    "lookahead_s": None,  # ... reached within this time from waypoint 0 [s]; 1.5 * horizon_s
    "head_on_sector_deg": 6.0,  # head-on: each within this of the other's bow [deg]
    "doubt_deg": 0.0,  # Rule 14(c): head-on also within this beyond the sector [deg]
    "doubt_sigmas": 2.0,  # ... and within this many heading sigmas given to check() [-]
    "overtaking_deg": 112.5,  # overtaking: |relative bearing from the overtaken bow| >= this [deg]
}
_CPA_DEFAULT_M = 25.0
_LOOKAHEAD_HORIZONS = 1.5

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

# Index of each COLREG rule in the (4, N_COLREG) encounter parameter array the kernels read.
COLREG_ROWS = ("colreg.r13", "colreg.r14", "colreg.r15", "colreg.r17")
# Columns of that array.
(
    C_ON,
    C_RANGE,
    C_CPA,
    C_HEAD_ON,
    C_OVERTAKING,
    C_VALUE,
    C_LOOKAHEAD,
    C_DOUBT,
    C_DOUBT_SIGMAS,
) = range(9)
N_COLREG = 9


@dataclass(frozen=True)
class RuleArrays:
    """Rule parameters in kernel form (angles in radians).

    ``colreg[i]`` for rule ``COLREG_ROWS[i]``, columns ``C_*``: enabled, range_m, cpa_m,
    head_on_rad, overtaking_rad, rule value (clear_m | max_port_rad | ahead_m | max_port_rad),
    lookahead_s, doubt_rad, doubt_sigmas.
    """

    sep_enabled: bool
    min_sep_m: float
    colreg: np.ndarray  # (4, N_COLREG)
    r9_enabled: bool
    port_tolerance_m: float
    contraflow_enabled: bool
    max_contraflow_s: float


def _fill(sc: Scenario, rid: str, given: dict[str, float]) -> dict[str, float]:
    known = DEFAULTS[rid]
    p = {k: v for k, v in known.items() if v is not None}
    p.update(given)
    if "cpa_m" in known and "cpa_m" not in given:
        p["cpa_m"] = 0.5 * p["range_m"] if math.isfinite(p["range_m"]) else _CPA_DEFAULT_M
    if "lookahead_s" in known and "lookahead_s" not in given:
        p["lookahead_s"] = _LOOKAHEAD_HORIZONS * float(sc.spec.horizon_s)
    return {k: float(v) for k, v in p.items()}


def rule_params(sc: Scenario) -> dict[str, dict[str, float]]:
    """Each rule ``sc`` lists and has not switched off, with its parameters filled from the
    defaults; raises on unknown names and on a rule listed twice."""
    out: dict[str, dict[str, float]] = {}
    seen: set[str] = set()
    for i, r in enumerate(sc.rules):
        if r.id in seen:
            raise ScenarioError(
                sc.source or sc.id,
                f"rules[{i}].id",
                f"rule {r.id} is listed twice; list it once with all its params",
            )
        seen.add(r.id)
        known = DEFAULTS[r.id]
        bad = sorted(set(r.params) - set(known))
        if bad:
            raise ScenarioError(
                sc.source or sc.id,
                f"rules[{i}].params",
                f"unknown parameter(s) {', '.join(bad)} for rule {r.id}; "
                f"known: {', '.join(sorted(known))} (see docs/world.md)",
            )
        if getattr(r, "enabled", True):
            out[r.id] = _fill(sc, r.id, dict(r.params))
    return out


def applied_rules(sc: Scenario) -> dict[str, dict[str, float]]:
    """The rules the world model applies: :func:`rule_params` plus, on a marine task, every
    COLREG steering rule (13, 14, 15, 17) the file neither lists nor switches off (encounter
    parameters from the first listed COLREG rule, the rule's own value from its default)."""
    p = rule_params(sc)
    if sc.spec.domain != "marine":
        return p
    listed = {r.id for r in sc.rules}
    first = next((r for r in sc.rules if r.id in COLREG_ROWS), None)
    shared = {k: v for k, v in (first.params if first else {}).items() if k in _ENCOUNTER}
    for rid in COLREG_ROWS:
        if rid not in listed:
            p[rid] = _fill(sc, rid, shared)
    return p


def compile_rules(sc: Scenario) -> RuleArrays:
    """Flatten :func:`applied_rules` for the kernels."""
    p = applied_rules(sc)
    colreg = np.zeros((4, N_COLREG))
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
        row = np.zeros(N_COLREG)
        row[C_ON] = 1.0
        row[C_RANGE] = q["range_m"]
        row[C_CPA] = q["cpa_m"]
        row[C_HEAD_ON] = math.radians(q["head_on_sector_deg"])
        row[C_OVERTAKING] = math.radians(q["overtaking_deg"])
        row[C_VALUE] = value
        row[C_LOOKAHEAD] = q["lookahead_s"]
        row[C_DOUBT] = math.radians(q["doubt_deg"])
        row[C_DOUBT_SIGMAS] = q["doubt_sigmas"]
        colreg[i] = row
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

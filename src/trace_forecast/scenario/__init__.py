"""Scenarios: the map, the agents, the rules and the observation model (stage 1 of the data flow)."""

from .registry import builtin_ids, list_scenarios, make_scenario, resolve_id
from .scenario import Limits, Scenario

__all__ = ["Limits", "Scenario", "builtin_ids", "list_scenarios", "make_scenario", "resolve_id"]

"""Two tiny scenarios (marine, road) for the critic's tests, the tiny training configuration and the
benchmark when the built-in tasks are not at hand. Same schema as the built-in YAMLs."""

from __future__ import annotations

from typing import Any

from ..scenario.registry import load_spec
from ..scenario.scenario import Scenario


def toy_marine_spec() -> dict[str, Any]:
    """100 m × 60 m of water, a buoy (disc) in the middle, a restricted box, a two-way channel."""
    return {
        "id": "T0-toy-marine-v1",
        "domain": "marine",
        "summary": "toy channel with a buoy",
        "dt_s": 2.0,
        "horizon_s": 60.0,
        "map": {
            "bounds": [0.0, 0.0, 100.0, 60.0],
            "navigable": [
                {"kind": "rect", "center": [50.0, 30.0], "length_m": 96.0, "width_m": 50.0}
            ],
            "obstacles": [{"kind": "circle", "center": [50.0, 30.0], "radius_m": 4.0}],
            "restricted": [
                {
                    "kind": "polygon",
                    "exterior": [[70.0, 45.0], [85.0, 45.0], [85.0, 55.0], [70.0, 55.0]],
                }
            ],
            "lanes": [
                {
                    "id": "ch",
                    "centerline": [[2.0, 30.0], [98.0, 30.0]],
                    "width_m": 40.0,
                    "direction": "both",
                    "kind": "channel",
                }
            ],
        },
        "target": {
            "limits": {"max_speed_mps": 1.029, "max_accel_mps2": 0.15, "min_turn_radius_m": 4.0},
            "footprint": {"length_m": 1.8, "width_m": 0.9},
            "initial": {"x": 20.0, "y": 25.0, "heading_deg": 0.0, "speed_mps": 0.9},
            "behaviours": [{"name": "keep", "weight": 1.0}],
        },
        "observer": {
            "footprint": {"length_m": 1.8, "width_m": 0.9},
            "plan": {"waypoints": [[95.0, 35.0], [5.0, 35.0]], "speed_mps": 0.8},
        },
        "rules": [
            {"id": "colreg.r9", "text": "In a narrow channel keep to the starboard side."},
            {
                "id": "sep.observer",
                "params": {"min_sep_m": 3.0},
                "text": "Keep at least 3 m from the observer.",
            },
        ],
        "observation": {"min_interval_s": 2.0, "max_interval_s": 6.0, "position_sigma_m": 0.5},
        "evaluation": {"epsilon_m": 2.0},
    }


def toy_road_spec() -> dict[str, Any]:
    """A straight two-lane road (one lane each way, wide shoulders) 120 m long, a parked car ahead."""
    return {
        "id": "T0-toy-road-v1",
        "domain": "road",
        "summary": "toy two-lane road with a parked car",
        "dt_s": 0.25,
        "horizon_s": 7.5,
        "map": {
            "bounds": [0.0, -20.0, 120.0, 20.0],
            "navigable": [
                {"kind": "rect", "center": [60.0, 0.0], "length_m": 120.0, "width_m": 24.0}
            ],
            "obstacles": [
                {"kind": "rect", "center": [70.0, -2.0], "length_m": 4.5, "width_m": 1.8}
            ],
            "lanes": [
                {"id": "east", "centerline": [[0.0, -2.0], [120.0, -2.0]], "width_m": 4.0},
                {"id": "west", "centerline": [[120.0, 2.0], [0.0, 2.0]], "width_m": 4.0},
            ],
        },
        "target": {
            "limits": {
                "max_speed_mps": 15.0,
                "max_accel_mps2": 3.0,
                "min_turn_radius_m": 5.0,
                "max_yaw_rate_radps": 0.6,
            },
            "footprint": {"length_m": 4.5, "width_m": 1.8},
            "initial": {"x": 10.0, "y": -2.0, "heading_deg": 0.0, "speed_mps": 10.0},
            "behaviours": [{"name": "keep", "weight": 1.0}],
        },
        "observer": {
            "footprint": {"length_m": 4.5, "width_m": 1.8},
            "plan": {"waypoints": [[0.0, -30.0], [1.0, -30.0]], "speed_mps": 0.1},
        },
        "rules": [{"id": "road.wrong_way", "text": "Drive in the direction of the lane."}],
        "observation": {"min_interval_s": 0.5, "max_interval_s": 1.0, "position_sigma_m": 0.3},
        "evaluation": {"epsilon_m": 1.5},
    }


def toy_scenario(kind: str = "marine") -> Scenario:
    spec = toy_marine_spec() if kind == "marine" else toy_road_spec()
    return Scenario(load_spec(spec, spec["id"]), source=spec["id"])

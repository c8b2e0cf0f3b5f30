"""Small synthetic scenarios for the world model's tests and benchmark (not built-in tasks)."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from ..scenario.registry import load_spec
from ..scenario.scenario import Scenario


def base_spec(domain: str = "road") -> dict[str, Any]:
    """A minimal valid scenario mapping: a 200 m square map, no obstacles, no rules.

    ``road``: car-like limits (15 m/s, 5 m radius, 3 m/s², 0.6 rad/s, 4.5 m x 1.8 m, dt 0.25 s);
    ``marine``: ASV-like (1.029 m/s, 4 m, 0.15 m/s², 1.8 m x 0.9 m, dt 2 s)."""
    road = domain == "road"
    return {
        "id": f"synthetic-{domain}",
        "domain": domain,
        "summary": "synthetic scenario for world-model tests",
        "dt_s": 0.25 if road else 2.0,
        "horizon_s": 7.5 if road else 60.0,
        "map": {"bounds": [0.0, 0.0, 200.0, 200.0]},
        "target": {
            "limits": {
                "max_speed_mps": 15.0 if road else 1.029,
                "max_accel_mps2": 3.0 if road else 0.15,
                "min_turn_radius_m": 5.0 if road else 4.0,
                **({"max_yaw_rate_radps": 0.6} if road else {}),
            },
            "footprint": {"length_m": 4.5, "width_m": 1.8}
            if road
            else {"length_m": 1.8, "width_m": 0.9},
            "initial": {"x": 100.0, "y": 100.0, "heading_deg": 0.0, "speed_mps": 1.0},
            "behaviours": [{"name": "straight", "weight": 1.0}],
        },
        "observer": {
            "footprint": {"length_m": 1.8, "width_m": 0.9},
            "plan": {"waypoints": [[-500.0, -500.0], [-600.0, -500.0]], "speed_mps": 1.0},
        },
        "rules": [],
        "observation": {"min_interval_s": 1.0, "max_interval_s": 2.0, "position_sigma_m": 0.5},
        "evaluation": {"epsilon_m": 2.0},
    }


def make(spec: dict[str, Any], **overrides: Any) -> Scenario:
    """Validate ``spec`` (deep-copied, top-level keys replaced by ``overrides``) into a Scenario."""
    s = copy.deepcopy(spec)
    s.update(overrides)
    return Scenario(load_spec(s, s["id"]), source=s["id"])


def random_rects(n: int, size_m: float, seed: int, min_m: float = 2.0, max_m: float = 12.0) -> list:
    """``n`` rotated rectangle obstacle specs uniformly placed in ``[0, size_m]²``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append(
            {
                "kind": "rect",
                "center": [float(v) for v in rng.uniform(0.1 * size_m, 0.9 * size_m, 2)],
                "length_m": float(rng.uniform(min_m, max_m)),
                "width_m": float(rng.uniform(min_m, max_m)),
                "heading_deg": float(rng.uniform(0, 180)),
            }
        )
    return out


def rect_map_scenario(n_rects: int = 50, size_m: float = 200.0, seed: int = 0) -> Scenario:
    """The benchmark map: ``size_m`` square, ``n_rects`` rotated rectangles, car limits."""
    spec = base_spec("road")
    spec["map"] = {
        "bounds": [0.0, 0.0, size_m, size_m],
        "obstacles": random_rects(n_rects, size_m, seed),
    }
    return make(spec)

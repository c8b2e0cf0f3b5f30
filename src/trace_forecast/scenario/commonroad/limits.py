"""Kinematic limits of a recorded obstacle, from its CommonRoad type and its shape.

Speed and acceleration come from CommonRoad's vehicle parameter sets (commonroad-vehicle-models
3.0.2: ``parameters_vehicle2``, BMW 320i, for cars; ``parameters_vehicle4``, semi-trailer truck,
for trucks and buses): ``longitudinal.v_max`` and ``longitudinal.a_max`` (11.5 m/s², the friction
limit, used for braking and accelerating alike). The minimum turning radius comes from the shape:
the wheelbase is taken as 0.57 × length (the mean wheelbase / length of CommonRoad's three car
parameter sets: 2.393/4.298, 2.579/4.508, 2.472/4.569) with a 35° road-wheel lock
(``R = wheelbase / tan 35°``; 3.7 m for a 4.5 m car, about half a 10–11 m kerb-to-kerb turning
circle). The yaw-rate limit is the largest one reachable on that circle at the acceleration limit:
``ω = √(a_max / R)``. Values are in docs/real-traffic.md ("Limits"); none comes from T4/T5.
"""

from __future__ import annotations

import math

# type -> (max speed [m/s], max accel = max decel [m/s²]); CommonRoad vehicle parameter sets.
_BY_TYPE: dict[str, tuple[float, float]] = {
    "car": (50.8, 11.5),  # parameters_vehicle2 (BMW 320i)
    "priorityVehicle": (50.8, 11.5),
    "taxi": (50.8, 11.5),
    "motorcycle": (50.8, 11.5),
    "truck": (22.22, 11.5),  # parameters_vehicle4 (semi-trailer truck)
    "bus": (22.22, 11.5),
    "trailer": (22.22, 11.5),
    "bicycle": (12.0, 3.0),  # documented default: a fast cyclist
    "pedestrian": (3.0, 3.0),  # documented default: a running pedestrian
}
WHEELBASE_PER_LENGTH = 0.57
LOCK_RAD = math.radians(35.0)
MIN_RADIUS_M = 0.5  # pedestrians and tiny shapes


def limits_for(obstacle_type: str, length_m: float) -> dict[str, float]:
    """``LimitsSpec`` fields for an obstacle of this CommonRoad type and length [m].

    Unknown types get the car limits (the most permissive vehicle class)."""
    vmax, amax = _BY_TYPE.get(obstacle_type, _BY_TYPE["car"])
    radius = max(WHEELBASE_PER_LENGTH * length_m / math.tan(LOCK_RAD), MIN_RADIUS_M)
    return {
        "max_speed_mps": vmax,
        "min_speed_mps": 0.0,
        "max_accel_mps2": amax,
        "max_decel_mps2": amax,
        "min_turn_radius_m": round(radius, 4),
        "max_yaw_rate_radps": round(math.sqrt(amax / radius), 4),
    }

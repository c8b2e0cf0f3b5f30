"""Hypothesis property: the world model's footprint test agrees with shapely.

A footprint (the target's rectangle at a pose, written out here from the pose, not with the
project's corner helper) collides iff shapely says it intersects an obstacle, and is off-road iff
the navigable region does not cover it. Poses closer than 1 mm to a boundary are left out: there
the world model is conservative by design (a 1e-6 m contact margin, docs/world.md), and the
exact-at-contact behaviour is pinned in test_world_geometry.py.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

SIZE_M = 60.0
TOL_M = 1e-3


def _scene():
    spec = base_spec("road")
    spec["map"] = {
        "bounds": [0.0, 0.0, SIZE_M, SIZE_M],
        "obstacles": [
            {
                "kind": "rect",
                "center": [20.0, 20.0],
                "length_m": 8.0,
                "width_m": 3.0,
                "heading_deg": 30.0,
            },
            {
                "kind": "rect",
                "center": [40.0, 35.0],
                "length_m": 5.0,
                "width_m": 5.0,
                "heading_deg": 45.0,
            },
            {"kind": "circle", "center": [15.0, 45.0], "radius_m": 4.0},
            {"kind": "polygon", "exterior": [[35, 8], [50, 10], [42, 20]]},
        ],
    }
    spec["target"]["initial"] = {"x": 5.0, "y": 5.0, "heading_deg": 0.0, "speed_mps": 1.0}
    sc = make(spec)
    return sc, WorldModel(sc)


SC, WM = _scene()


def footprint(x: float, y: float, h: float) -> shapely.Polygon:
    length, width = SC.footprint
    u = np.array([math.cos(h), math.sin(h)]) * length / 2
    v = np.array([-math.sin(h), math.cos(h)]) * width / 2
    c = np.array([x, y])
    return shapely.Polygon([c + u + v, c - u + v, c - u - v, c + u - v])


poses = st.tuples(
    st.floats(-3.0, SIZE_M + 3.0), st.floats(-3.0, SIZE_M + 3.0), st.floats(-math.pi, math.pi)
)


@settings(max_examples=150, deadline=None)
@given(poses)
def test_footprint_collision_and_offroad_match_shapely(pose):
    x, y, h = pose
    fp = footprint(x, y, h)
    obstacles = list(SC.obstacles)
    nav = SC.navigable
    d_obs = min(shapely.distance(fp, o) for o in obstacles)
    hits = any(o.intersects(fp) for o in obstacles)
    assume(hits or d_obs > TOL_M)
    inside = nav.covers(fp)
    assume(not inside or shapely.distance(fp, nav.boundary) > TOL_M)
    assume(inside or not nav.buffer(TOL_M).covers(fp))  # not within 1 mm of leaving it
    # A target standing still at the pose for two waypoints: only the map checks can fail.
    traj = np.array([[[x, y, h, 0.0], [x, y, h, 0.0]]])
    reasons = set(WM.check(traj, 0.0).reasons[0])
    assert ("map.collision" in reasons) == hits
    assert ("map.offroad" in reasons) == (not inside)
    assert reasons <= {"map.collision", "map.offroad"}

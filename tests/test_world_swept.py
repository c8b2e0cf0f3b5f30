"""Swept footprints: the footprint is judged between waypoints too (docs/world.md, "Swept
footprint"), so that no clip deeper than ``sweep_tol_m`` (1 cm) passes; against shapely on the
swept polygon (world.reference.swept_polygon)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import shapely.ops

from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import WorldConfig, WorldModel
from trace_forecast.world.kernels import sweep_substeps
from trace_forecast.world.reference import footprints, swept_polygon
from trace_forecast.world.synthetic import base_spec, make, random_rects

MAP = {"map.offroad", "map.collision", "map.restricted"}


def marine_with(obstacles):
    s = base_spec("marine")
    s["map"] = {"bounds": [-100.0, -100.0, 100.0, 100.0], "obstacles": obstacles}
    return make(s)


def pole(x, y, half=0.01):
    return {"kind": "rect", "center": [x, y], "length_m": 2 * half, "width_m": 2 * half}


def straight(speed=1.0, steps=3):
    # Marine: dt 2 s, footprint 1.8 m x 0.9 m; at 1 m/s consecutive footprints leave 0.2 m gaps.
    return np.array([[[2.0 * speed * k, 0.0, 0.0, speed] for k in range(steps + 1)]])


def test_pole_between_waypoints_is_hit_only_with_the_sweep():
    sc = marine_with([pole(1.0, 0.0)])  # between the footprints at x = 0 and x = 2
    traj = straight()
    assert WorldModel(sc, WorldConfig(sweep_tol_m=0.0)).check(traj).reasons[0] == []
    v = WorldModel(sc).check(traj)
    assert v.reasons[0] == ["map.collision"] and v.first_violation_step[0] == 1  # step 0 -> 1


def test_straight_sweep_is_exact_touching_is_a_hit():
    # The swept band of a straight run is |y| <= 0.45 m; a pole whose edge lies on it touches.
    wm_touch = WorldModel(marine_with([pole(1.0, 0.45 + 0.01)]))
    assert wm_touch.check(straight()).reasons[0] == ["map.collision"]
    wm_clear = WorldModel(marine_with([pole(1.0, 0.45 + 0.01 + 1e-4)]))
    assert wm_clear.check(straight()).reasons[0] == []


def test_substeps_bound_the_sagitta():
    # n sub-steps: (arc + R phi) phi / (8 n^2) <= tol, and chord per sub-step <= 2 reach.
    arc, phi, radius, tol = 3.0, 0.6, 2.4, 0.01
    n = sweep_substeps(arc, phi, radius, tol, 0.0)
    assert (arc + radius * phi) * phi / (8 * n * n) <= tol
    assert (arc + radius * phi) * phi / (8 * (n - 1) ** 2) > tol  # and not more than needed
    assert sweep_substeps(arc, 0.0, radius, tol, 0.0) == 1  # straight: the hull is exact
    assert sweep_substeps(arc, 0.0, radius, tol, 0.5) == 3  # 3 m at most 1 m per sub-step


def _turn_case(domain, depth_m):
    """One step turning at the tightest the limits allow, and a 4 mm pole at ``depth_m`` inside
    (> 0) or outside (< 0) the outer edge of the swept area, at the point where that edge bulges
    farthest beyond the convex hull of the step's two end footprints (so neither the waypoint
    footprints nor that hull reach the pole: only the sweep does)."""
    s = base_spec(domain)
    s["map"] = {"bounds": [-100.0, -100.0, 100.0, 100.0]}
    sc = make(s)
    lim = sc.limits
    v = min(lim.max_speed_mps, lim.max_yaw_rate_radps / lim.max_curvature_1pm)
    ctrl = np.zeros((1, 1, 2))
    ctrl[0, :, 1] = lim.max_curvature_1pm
    traj = rollout(np.array([[0.0, 0.0, 0.0, v]]), ctrl, sc.dt_s, lim)  # one step
    sw = swept_polygon(sc, traj[0])
    hull = shapely.convex_hull(shapely.union_all(footprints(sc, traj)[0]))
    ring = np.asarray(sw.exterior.coords)
    d = shapely.distance(hull, shapely.points(ring))
    far = ring[np.argmax(d)]
    assert d.max() > depth_m + 0.004  # the sweep bulges beyond the hull by more than that
    near = shapely.get_coordinates(shapely.ops.nearest_points(hull, shapely.Point(far))[0])[0]
    out = (far - near) / np.linalg.norm(far - near)
    half = 0.002
    c = far - out * (depth_m - half)
    s["map"] = {"bounds": [-100.0, -100.0, 100.0, 100.0], "obstacles": [pole(*c, half=half)]}
    return make(s), traj


@pytest.mark.parametrize("domain", ["road", "marine"])
def test_clip_deeper_than_the_tolerance_between_waypoints_is_rejected(domain):
    sc, traj = _turn_case(domain, 0.012)  # 1.2 cm into the swept area, outside the end hull
    sw = swept_polygon(sc, traj[0])
    assert sw.intersects(sc.obstacles[0])
    assert not shapely.convex_hull(shapely.union_all(footprints(sc, traj)[0])).intersects(
        sc.obstacles[0]
    )
    assert WorldModel(sc, WorldConfig(sweep_tol_m=0.0)).check(traj).reasons[0] == []
    v = WorldModel(sc).check(traj)
    assert v.reasons[0] == ["map.collision"] and v.first_violation_step[0] == 1


@pytest.mark.parametrize("domain", ["road", "marine"])
def test_clear_by_more_than_the_tolerance_passes(domain):
    sc, traj = _turn_case(domain, -0.02)  # 2 cm outside the swept area
    assert not swept_polygon(sc, traj[0]).intersects(sc.obstacles[0])
    assert WorldModel(sc).check(traj).reasons[0] == []


def _random_rollouts(sc, n, T, rng, around):
    lim = sc.limits
    xy = around[:2] + rng.normal(0, 2.0, (n, 2))
    h = around[2] + rng.normal(0, 0.3, n)
    v = rng.uniform(0.3, 1.0, n) * lim.max_speed_mps
    ctrl = np.stack(
        [
            rng.uniform(-lim.max_decel_mps2, lim.max_accel_mps2, (n, T - 1)),
            rng.uniform(-1, 1, (n, T - 1)) * lim.max_curvature_1pm,
        ],
        -1,
    )
    return rollout(np.c_[xy, h, v], ctrl, sc.dt_s, lim)


def _judge(sc, traj, wm, tol=0.01):
    """(false accepts: accepted with a clip deeper than tol, loose rejects: rejected for the map
    although the swept area is clear by more than tol + 1 mm)."""
    v = wm.check(traj)
    nav = sc.navigable
    blocking = shapely.union_all(list(sc.obstacles) + list(sc.restricted))
    deep = blocking.buffer(-tol) if not blocking.is_empty else blocking
    nav_out = nav.buffer(tol)
    nav_in = nav.buffer(-tol - 1e-3)
    near = blocking.buffer(tol + 1e-3) if not blocking.is_empty else blocking
    fa = fr = 0
    for b in range(len(traj)):
        sw = swept_polygon(sc, traj[b])
        clipped = (not deep.is_empty and sw.intersects(deep)) or not nav_out.covers(sw)
        touching = (not near.is_empty and sw.intersects(near)) or not nav_in.covers(sw)
        map_hit = bool(set(v.reasons[b]) & MAP)
        fa += (not map_hit) and clipped
        fr += map_hit and not touching
    return fa, fr


@pytest.mark.parametrize("task", ["T4", "T5"])
def test_road_maps_against_shapely_swept(task):
    sc = make_scenario(task)
    i = sc.spec.target.initial
    rng = np.random.default_rng(7)
    traj = _random_rollouts(sc, 120, 12, rng, np.array([i.x, i.y, math.radians(i.heading_deg)]))
    fa, fr = _judge(sc, traj, WorldModel(sc))
    assert fa == 0 and fr == 0


def test_rectangles_against_shapely_swept():
    s = base_spec("road")
    s["map"] = {"bounds": [0.0, 0.0, 100.0, 100.0], "obstacles": random_rects(25, 100.0, seed=3)}
    sc = make(s)
    rng = np.random.default_rng(3)
    traj = _random_rollouts(sc, 150, 10, rng, np.array([50.0, 50.0, 0.0]))
    traj[:, :, :2] += rng.uniform(-40, 40, (150, 1, 2))
    fa, fr = _judge(sc, traj, WorldModel(sc))
    assert fa == 0 and fr == 0

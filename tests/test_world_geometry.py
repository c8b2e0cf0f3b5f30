"""World model, map checks: exact and conservative against the shapely reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.scenario.registry import builtin_ids, make_scenario
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import WorldConfig, WorldModel
from trace_forecast.world.compile import convex_parts
from trace_forecast.world.reference import GeometrySTRtree, geometry_loop
from trace_forecast.world.synthetic import base_spec, make, random_rects

MAP_CODES = {"map.offroad", "map.collision", "map.restricted"}


def layered_spec():
    """A non-convex navigable region with a hole, rotated rectangles, a circle, restricted zones."""
    s = base_spec("road")
    s["map"] = {
        "bounds": [0.0, 0.0, 120.0, 120.0],
        "navigable": [
            {
                "kind": "polygon",
                "exterior": [[5, 5], [115, 5], [115, 115], [60, 70], [5, 115]],
                "holes": [[[40, 30], [80, 30], [60, 50]]],
            },
            {"kind": "rect", "center": [60, 100], "length_m": 30, "width_m": 12, "heading_deg": 20},
        ],
        "obstacles": [
            *random_rects(12, 120.0, seed=5, min_m=1.0, max_m=8.0),
            {"kind": "circle", "center": [90, 80], "radius_m": 4.0},
        ],
        "restricted": [
            {"kind": "polygon", "exterior": [[20, 60], [35, 60], [35, 62], [22, 75], [20, 75]]},
            {"kind": "circle", "center": [30, 20], "radius_m": 6.0},
        ],
    }
    return s


def random_batch(sc, B, T, rng):
    lo, hi = np.array(sc.bounds[:2]) - 5, np.array(sc.bounds[2:]) + 5
    lim = sc.limits
    init = np.c_[
        rng.uniform(lo, hi, (B, 2)),
        rng.uniform(-np.pi, np.pi, B),
        rng.uniform(0, lim.max_speed_mps, B),
    ]
    ctrl = np.stack(
        [
            rng.uniform(-lim.max_decel_mps2, lim.max_accel_mps2, (B, T - 1)),
            rng.uniform(-1, 1, (B, T - 1)) * lim.max_curvature_1pm,
        ],
        -1,
    )
    return rollout(init, ctrl, sc.dt_s, lim)


@pytest.fixture(scope="module")
def layered():
    # The waypoint footprints only (sweep_tol_m=0): exact against the per-waypoint reference.
    # The swept check between waypoints is compared with shapely in test_world_swept.py.
    sc = make(layered_spec())
    return sc, WorldModel(sc, WorldConfig(sweep_tol_m=0.0))


def test_no_false_accepts_against_shapely(layered):
    sc, wm = layered
    rng = np.random.default_rng(0)
    traj = random_batch(sc, 3000, 16, rng)
    ref = GeometrySTRtree(sc).ok(traj)
    v = wm.check(traj)
    ours = v.feasible
    assert not (ours & ~ref).any(), "false accept"
    false_reject = (~ours & ref).mean()
    assert false_reject == 0.0  # exact on random data; contact within 1e-6 m is the only slack
    assert 0.05 < ref.mean() < 0.95  # the sample exercises both outcomes
    # Same codes as the per-trajectory shapely loop on a subsample.
    ok_loop, reasons = geometry_loop(sc, traj[:300])
    np.testing.assert_array_equal(ok_loop, ref[:300])
    for ours_r, ref_r in zip(v.reasons[:300], reasons, strict=True):
        assert set(ours_r) & MAP_CODES == set(ref_r)


def test_touching_is_a_hit_and_a_hair_away_is_not():
    s = base_spec("road")
    s["map"] = {
        "bounds": [0.0, 0.0, 100.0, 100.0],
        "obstacles": [{"kind": "rect", "center": [50, 50], "length_m": 10, "width_m": 10}],
    }
    wm = WorldModel(make(s))
    hl = 4.5 / 2
    x_touch = 45.0 - hl  # front edge of the footprint on the obstacle's west face
    for x, hit in ((x_touch, True), (x_touch - 1e-3, False), (x_touch + 0.01, True)):
        t = np.array([[[x, 50.0, 0.0, 0.0], [x, 50.0, 0.0, 0.0]]])
        v = wm.check(t)
        assert ("map.collision" in v.reasons[0]) is hit, (x, v.reasons)
    # Rotated 45°: the footprint corner reaching the face.
    c = math.cos(math.pi / 4)
    reach = c * (4.5 / 2 + 1.8 / 2)
    t = np.array([[[45.0 - reach - 1e-3, 50.0, math.pi / 4, 0.0]] * 2])
    assert wm.check(t).feasible[0]
    t[..., 0] += 2e-3
    assert wm.check(t).reasons[0] == ["map.collision"]


def test_offroad_far_outside_and_at_the_edge():
    s = base_spec("road")
    wm = WorldModel(make(s))  # navigable = bounds [0, 200]²
    far = np.array([[[1e5, 3.0, 0.0, 0.0]] * 2])
    assert wm.check(far).reasons[0] == ["map.offroad"]
    inside = np.array([[[2.25 + 1e-3, 100.0, 0.0, 0.0]] * 2])
    assert wm.check(inside).feasible[0]
    out = inside.copy()
    out[..., 0] -= 2e-3
    v = wm.check(out)
    assert v.reasons[0] == ["map.offroad"] and v.first_violation_step[0] == 0


def test_first_violation_step_is_the_first_waypoint_that_touches():
    s = base_spec("road")
    s["map"] = {
        "bounds": [0.0, 0.0, 200.0, 200.0],
        "restricted": [{"kind": "rect", "center": [100, 50], "length_m": 4, "width_m": 40}],
    }
    wm = WorldModel(make(s))
    xs = np.arange(60.0, 100.0, 2.5)  # 10 m/s, dt 0.25
    t = np.c_[xs, np.full_like(xs, 50.0), np.zeros_like(xs), np.full_like(xs, 10.0)][None]
    v = wm.check(t)
    # Footprint front x + 2.25 reaches the zone's west face at 98 once x >= 95.75: waypoint 15.
    assert v.reasons[0] == ["map.restricted"] and v.first_violation_step[0] == 15
    ok, first = wm.feasible_mask(t)
    assert not ok[0] and first[0] == 15


def test_convex_parts_cover_the_polygon_exactly():
    from shapely.geometry import Polygon

    p = Polygon([[0, 0], [10, 0], [10, 10], [5, 3], [0, 10]], [[[2, 1], [4, 1], [3, 2]]])
    parts = [Polygon(r) for r in convex_parts(p)]
    assert all(q.convex_hull.area == pytest.approx(q.area) for q in parts)
    assert sum(q.area for q in parts) == pytest.approx(p.area)
    box = Polygon([[0, 0], [1, 0], [1, 1], [0, 1]])
    assert len(convex_parts(box)) == 1


@pytest.mark.parametrize("sid", builtin_ids())
def test_builtin_maps_no_false_accepts(sid):
    sc = make_scenario(sid)
    wm = WorldModel(sc)
    traj = random_batch(sc, 1500, 12, np.random.default_rng(7))
    ref = GeometrySTRtree(sc).ok(traj)
    v = wm.check(traj)
    geo_ok = np.array([not (set(r) & MAP_CODES) for r in v.reasons])
    assert not (geo_ok & ~ref).any()
    assert (~geo_ok & ref).mean() == 0.0
    # The fast path (early exits, rules and lanes included) agrees with the full check.
    ok, first = wm.feasible_mask(traj, t0_s=2 * sc.dt_s)
    v2 = wm.check(traj, t0_s=2 * sc.dt_s)
    np.testing.assert_array_equal(ok, v2.feasible)
    np.testing.assert_array_equal(first, v2.first_violation_step)


def test_exact_at_contact_found_by_bisection(layered):
    """Slide footprints towards contact (found with shapely by bisection): just past contact we
    must reject (no false accept), 1e-4 m before it we must accept (no needless reject)."""
    import shapely

    sc, wm = layered
    ref = GeometrySTRtree(sc)
    rng = np.random.default_rng(11)
    n_checked = 0
    for _ in range(300):
        s0 = np.r_[rng.uniform(10, 110, 2), rng.uniform(-np.pi, np.pi), 0.0]
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)

        def at(t, s0=s0, d=d):
            s = s0.copy()
            s[:2] += t * d
            return np.stack([s, s])[None]

        if not ref.ok(at(0.0))[0]:
            continue
        lo, hi = 0.0, 20.0
        if ref.ok(at(hi))[0]:
            continue
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ref.ok(at(mid))[0] else (lo, mid)
        assert not wm.check(at(hi)).feasible[0]  # shapely: touching or inside
        assert wm.check(at(lo - 1e-4)).feasible[0]
        n_checked += 1
    assert n_checked > 50
    assert shapely.__version__ >= "2"

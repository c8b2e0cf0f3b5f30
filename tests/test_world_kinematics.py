"""World model, kinematic checks: the exact inverse of sim/kinematics.py, closed-form cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trace_forecast.errors import TrajectoryError
from trace_forecast.sim.kinematics import rollout
from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

# Large empty maps so only the kinematics can fail.
ROAD = base_spec("road")
ROAD["map"] = {"bounds": [-5000.0, -5000.0, 5000.0, 5000.0]}
MARINE = base_spec("marine")
MARINE["map"] = {"bounds": [-5000.0, -5000.0, 5000.0, 5000.0]}


@pytest.fixture(scope="module")
def road():
    return WorldModel(make(ROAD))


@pytest.fixture(scope="module")
def marine():
    return WorldModel(make(MARINE))


def kin_codes(reasons):
    return {c for c in reasons if c.startswith("kin.")}


def circle(radius_m, speed_mps, dt_s, n, ccw=True):
    """Exact states on a circle about the origin, starting at (radius, 0)."""
    w = speed_mps / radius_m * (1 if ccw else -1)
    th = w * dt_s * np.arange(n)
    xy = radius_m * np.c_[np.cos(th), np.sin(th)]
    h = th + (np.pi / 2 if ccw else -np.pi / 2)
    return np.c_[xy, h, np.full(n, speed_mps)][None]


def straight(speeds, dt_s, heading=0.0):
    """States on a straight line whose step lengths match the speed profile exactly."""
    v = np.asarray(speeds, dtype=float)
    s = np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * dt_s)]
    return np.c_[s * math.cos(heading), s * math.sin(heading), np.full(len(v), heading), v][None]


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    domain=st.sampled_from(["road", "marine"]),
    steps=st.integers(1, 30),
    curv_scale=st.floats(0.0, 3.0),
)
def test_rollout_within_limits_is_kinematically_feasible(
    road, marine, seed, domain, steps, curv_scale
):
    wm = road if domain == "road" else marine
    lim = wm.scenario.limits
    rng = np.random.default_rng(seed)
    B = 64
    init = np.c_[
        rng.uniform(-50, 50, (B, 2)),
        rng.uniform(-np.pi, np.pi, B),
        rng.uniform(lim.min_speed_mps, lim.max_speed_mps, B),
    ]
    # Controls beyond the limits on purpose: rollout clips them, and the clipped result must pass.
    acc = rng.uniform(-2 * lim.max_decel_mps2, 2 * lim.max_accel_mps2, (B, steps))
    curv = rng.uniform(-1, 1, (B, steps)) * curv_scale * lim.max_curvature_1pm
    traj = rollout(init, np.stack([acc, curv], -1), wm.scenario.dt_s, lim)
    v = wm.check(traj)
    assert all(not kin_codes(r) for r in v.reasons), [r for r in v.reasons if r][:3]
    assert v.feasible.all()


def test_circle_at_min_radius_passes_tighter_fails(marine):
    r = marine.scenario.limits.min_turn_radius_m
    ok = marine.check(circle(r, 1.0, 2.0, 31))
    assert ok.feasible[0], ok.reasons
    tight = marine.check(circle(r * (1 - 1e-3), 1.0, 2.0, 31))
    assert not tight.feasible[0]
    assert kin_codes(tight.reasons[0]) == {"kin.curvature"}
    assert tight.first_violation_step[0] == 1


def test_circle_clockwise_and_from_positions_only(marine):
    r = marine.scenario.limits.min_turn_radius_m
    assert marine.check(circle(r, 1.0, 2.0, 31, ccw=False)).feasible[0]
    xy = circle(r, 1.0, 2.0, 31)[..., :2]  # heading and speed derived (exact on a circle)
    assert marine.check(xy).feasible[0]
    tight = marine.check(circle(r * (1 - 1e-3), 1.0, 2.0, 31)[..., :2])
    assert "kin.curvature" in tight.reasons[0]


def test_overspeed_flagged_at_the_right_step(road):
    vmax = road.scenario.limits.max_speed_mps
    speeds = [14.8] * 7 + [vmax * 1.01] * 5  # accel 0.35 / 0.25 = 1.4 m/s² is within limits
    v = road.check(straight(speeds, 0.25))
    assert v.reasons[0] == ["kin.speed"]
    assert v.first_violation_step[0] == 7


def test_over_acceleration_flagged_at_the_right_step(road):
    amax = road.scenario.limits.max_accel_mps2
    dt = 0.25
    ok = [5.0, 5.0, 5.0, 5.0 + amax * dt, 5.0 + 2 * amax * dt]  # exactly at the limit
    assert road.check(straight(ok, dt)).feasible[0]
    bad = [5.0, 5.0, 5.0, 5.0 + amax * dt * 1.01, 5.0 + amax * dt * 1.01]
    v = road.check(straight(bad, dt))
    assert v.reasons[0] == ["kin.accel"] and v.first_violation_step[0] == 3
    braking = [10.0, 10.0, 10.0 - 1.2 * amax * dt]
    v = road.check(straight(braking, dt))
    assert v.reasons[0] == ["kin.accel"] and v.first_violation_step[0] == 2


def test_yaw_rate_limit(road):
    # 10 m/s on a 10 m circle: curvature 0.1 < 0.2 1/m is fine, yaw 1 rad/s > 0.6 is not.
    v = road.check(circle(10.0, 10.0, 0.25, 8))
    assert v.reasons[0] == ["kin.yaw_rate"] and v.first_violation_step[0] == 1
    # 5 m/s on a 10 m circle: 0.5 rad/s passes.
    assert road.check(circle(10.0, 5.0, 0.25, 8)).feasible[0]


def test_heading_inconsistent_sideways_and_reversing(road):
    t = straight([5.0] * 6, 0.25)
    sideways = t.copy()
    sideways[0, :, 2] += math.radians(30)
    v = road.check(sideways)
    assert v.reasons[0] == ["kin.heading"] and v.first_violation_step[0] == 1
    rev = t.copy()
    rev[0, :, 2] += math.pi  # pointing backwards while moving forwards
    assert "kin.heading" in road.check(rev).reasons[0]
    slow = t.copy()
    slow[0, 3:, 3] = 4.0  # speed column disagrees with the distance travelled
    assert "kin.heading" in road.check(slow).reasons[0]


def test_turning_in_place_and_standing_still(road):
    still = np.zeros((1, 5, 4))
    assert road.check(still).feasible[0]
    spin = still.copy()
    spin[0, 2:, 2] = 0.3
    v = road.check(spin)
    assert "kin.curvature" in v.reasons[0] and v.first_violation_step[0] == 2


def test_non_finite_and_bad_shapes(road):
    t = straight([5.0] * 6, 0.25)
    t[0, 4, 1] = np.nan
    v = road.check(t)
    assert v.reasons[0] == ["parse.invalid"] and v.first_violation_step[0] == 4
    with pytest.raises(TrajectoryError, match="B, T>=2"):
        road.check(np.zeros((2, 1, 4)))
    with pytest.raises(TrajectoryError):
        road.check(np.zeros((2, 5, 3)))
    assert road.check(straight([5.0] * 4, 0.25)[0]).feasible.shape == (1,)  # (T, 4) is one row


def test_feasible_mask_matches_check_and_chunks_match_whole(road):
    rng = np.random.default_rng(3)
    B = 400
    init = np.c_[rng.uniform(-20, 20, (B, 2)), rng.uniform(-3, 3, B), rng.uniform(0, 15, B)]
    ctrl = np.stack([rng.uniform(-3, 3, (B, 12)), rng.uniform(-0.2, 0.2, (B, 12))], -1)
    traj = rollout(init, ctrl, 0.25, road.scenario.limits)
    # Break some: overspeed from step 6, a heading kink at step 9.
    traj[:100, 6:, 3] += 5.0
    traj[50:150, 9:, 2] += 0.5
    v = road.check(traj)
    ok, first = road.feasible_mask(traj)
    np.testing.assert_array_equal(ok, v.feasible)
    np.testing.assert_array_equal(first, v.first_violation_step)
    assert 0 < ok.mean() < 1
    # Step by step on 2-waypoint chunks: a trajectory is feasible iff every chunk is.
    chunks = np.stack([road.feasible_mask(traj[:, k : k + 2], t0_s=0.25 * k)[0] for k in range(12)])
    np.testing.assert_array_equal(chunks.all(axis=0), ok)

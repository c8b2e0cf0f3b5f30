"""The offline proposer on imported road maps: lanes continue through their successor lanelets,
speed changes are sized for traffic, and its proposals are judged by the multi-agent world model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString

from trace_forecast import make_scenario
from trace_forecast.cli.propose_cmds import build_request
from trace_forecast.propose.backends.offline import OfflineProposer
from trace_forecast.propose.manoeuvres import (
    COMFORT_ACCEL_MPS2,
    F,
    read_scene,
    sample_prior,
    speed_scale,
    successor_chains,
)
from trace_forecast.scenario.commonroad import load_commonroad
from trace_forecast.scenario.commonroad.reader import read_commonroad
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.recorded import scenario_for_run
from trace_forecast.world.model import WorldModel

DATA = Path(__file__).parent / "data" / "commonroad"
LANKER = DATA / "USA_Lanker-1_1_T-1.xml"
PEACH = DATA / "USA_Peach-4_8_T-1.xml"


@pytest.mark.parametrize("path", [LANKER, PEACH], ids=["2018b", "2020a"])
def test_lanes_continue_through_the_files_successors(path):
    """Geometric continuation = the file's own successor relation (lanelets of 7-55 m)."""
    sc = load_commonroad(path)
    cr = read_commonroad(path)
    by_id = {str(ll.id): ll for ll in cr.lanelets}
    lanes = {lane.id: lane for lane in sc.lanes}
    checked = 0
    for lid, ll in by_id.items():
        if lid not in lanes or not ll.successors:
            continue
        pts = np.asarray(lanes[lid].centerline, float)
        chains = successor_chains(sc, pts, lid, reach_m=_len(pts) + 1.0)
        first = {str(via[0].id) for _, via in chains if via}
        want = {str(s) for s in ll.successors if str(s) in lanes}
        assert first == want, lid
        checked += 1
    assert checked >= 20


def _len(pts: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


@pytest.fixture(scope="module")
def lanker_request():
    base = load_commonroad(LANKER)
    sc = scenario_for_run(base, 0)
    ep = make_episode(sc, 0)
    return sc, ep, build_request(sc, ep, 2, k=32, strategy="tot")


def test_the_main_route_follows_the_road_past_the_lanelets_end(lanker_request):
    sc, _ep, req = lanker_request
    start = np.asarray(req.node[-1], float)
    ctx = read_scene(req, start, req.t0_s, sc.horizon_s)
    assert ctx.lane_id is not None
    own = next(lane for lane in sc.lanes if lane.id == ctx.lane_id)
    main = LineString(ctx.routes[0].points)
    # Where the own lanelet ends, the route goes on along a successor (not straight off it).
    ahead = successor_chains(sc, np.asarray(own.centerline), own.id, 1e9)
    assert ahead[0][1], "this target's lanelet has a successor in the file"
    succ = ahead[0][1][0]
    mid = LineString(succ.centerline).interpolate(0.5, normalized=True)
    assert main.distance(mid) < 0.05
    assert main.length > _len(np.asarray(own.centerline))


def test_speed_changes_are_sized_for_traffic_not_for_the_top_speed(lanker_request):
    sc, _ep, req = lanker_request
    start = np.asarray(req.node[-1], float)
    ctx = read_scene(req, start, req.t0_s, sc.horizon_s)
    assert sc.limits.max_speed_mps > 40  # a car's physical limit (CommonRoad parameters)
    scale = speed_scale(sc, sc.horizon_s)
    assert ctx.speed_scale_mps == pytest.approx(scale)
    assert scale == pytest.approx(COMFORT_ACCEL_MPS2 * sc.horizon_s / 0.6)
    assert req.estimate.speed_sigma_mps > 0
    assert ctx.speed_sigma_mps == pytest.approx(req.estimate.speed_sigma_mps)
    rng = np.random.default_rng(0)
    c = sample_prior(
        ctx, rng, 4000, sc.limits, sc.footprint[1], p_sloppy=0.0, slop_max=1.0,
        lookahead_max=1.0, offset_scale=1.0,
    )  # fmt: skip
    up = c.dv_mps[c.family == F["speed_up"]]
    assert len(up) and up.max() <= 0.6 * scale + 1e-9
    sig = ctx.speed_sigma_mps
    assert np.abs(c.dv0_mps).max() <= 2 * sig + 1e-12 and c.dv0_mps.std() > 0.5 * sig
    # Built-in tasks are untouched: the scale is the limit, no start-speed spread.
    t4 = make_scenario("T4")
    assert speed_scale(t4, 7.5) == t4.limits.max_speed_mps


def test_proposals_on_an_imported_map_are_mostly_feasible(lanker_request):
    sc, ep, req = lanker_request
    prop = OfflineProposer(seed=1).propose(req)
    traj = prop.trajectories
    assert traj.shape == (32, sc.n_steps + 1, 4) and np.isfinite(traj).all()
    np.testing.assert_allclose(traj[:, 0], np.repeat(req.node[-1:], 32, 0))
    v = WorldModel(sc).check(traj, t0_s=req.t0_s)
    assert v.feasible.mean() >= 0.5, [r for r in v.reasons if r][:5]
    # ... and near the recorded future: the best proposal within a few metres at every step.
    true = ep.true_future(2)
    worst = np.max(np.hypot(*(traj[..., :2] - true[None, :, :2]).T), axis=0)
    assert worst.min() < 2 * sc.spec.evaluation.epsilon_m
    assert math.isfinite(worst.min())

"""Γ* holds the truth (issue 10): roots over the observation gate, lane curves in the lattice;
and every method starts where Γ* is allowed to (issue 11 item 9: the legal start)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trace_forecast import make_scenario
from trace_forecast.core import StateEstimate
from trace_forecast.evaluate import _rollout
from trace_forecast.evaluate.groundtruth import default_world, ground_truth
from trace_forecast.evaluate.metrics import hit
from trace_forecast.observe.estimate import gate_offsets, legal_offsets, legal_start
from trace_forecast.sim.episode import make_episode


def _nearest_m(truth: np.ndarray, members: np.ndarray) -> float:
    """min over members of the max-waypoint distance to ``truth`` [m]."""
    n = min(len(truth), members.shape[1])
    d = np.hypot(*(members[:, :n, :2] - truth[None, :n, :2]).transpose(2, 0, 1))
    return float(d.max(axis=1).min())


def _first_step(sc, state: np.ndarray, t0_s: float) -> int:
    """The world model's first violating waypoint of a one-step straight continuation."""
    x, y, h, v = state
    b = np.array([[[x, y, h, v], [x + v * sc.dt_s * np.cos(h), y + v * sc.dt_s * np.sin(h), h, v]]])
    return int(default_world(sc).check(b, t0_s).first_violation_step[0])


@pytest.mark.parametrize(
    ("task", "seed", "update"),
    [
        # The estimate 2.4 σ off in heading and 3 σ in speed (the car is slowing down): with roots
        # at ± 1 σ Γ* collapsed to 668 members, the truth 19.7 m away.
        ("T4", 9, 2),
        # A free right turn 1.7 σ off in heading: with roots at ± 1 σ and no lane curvature the
        # closest member was 12.8 m away (either change alone brings it within ε).
        ("T5", 5, 3),
    ],
)
def test_truth_is_within_epsilon_where_the_old_roots_missed(task, seed, update):
    sc = make_scenario(task)
    ep = make_episode(sc, seed)
    g = ground_truth(sc, ep.estimate(update), use_cache=False)
    eps = sc.spec.evaluation.epsilon_m
    assert len(g) > 1000
    truth = ep.true_future(update)
    assert hit(truth, g.trajectories, eps), _nearest_m(truth, g.trajectories)


def test_lane_curvatures_are_the_maps_own_curves():
    # T5's slip lane is a quarter circle of radius 26.25 m (centre (-28, -28)); both signs.
    k = _rollout.lane_curvatures(make_scenario("T5"))
    assert len(k) == 2 and k[0] == -k[1]
    assert k[1] == pytest.approx(1 / 26.25, rel=0.02)
    # Straight lanes and T2's two gentle kinks (one vertex each above 1e-3 1/m) add nothing.
    for task in ("T1", "T2", "T3", "T4"):
        assert len(_rollout.lane_curvatures(make_scenario(task))) == 0
    sc = make_scenario("T5")
    acc, lev, kabs = _rollout._controls(sc, sc.spec.evaluation.lattice)
    n_acc, n_lev = (
        len(sc.spec.evaluation.lattice.accel_levels),
        len(sc.spec.evaluation.lattice.curvature_levels),
    )
    assert len(acc) == n_acc * (n_lev + 2)
    # A lane control is a fixed curvature, never scaled by a level.
    assert np.all(lev[kabs != 0] == 0) and set(np.unique(kabs[kabs != 0])) == set(k)


def test_lattice_follows_the_slip_lane():
    # The slip lane's centre line driven at 7 m/s from its start: a 41.2 m arc of radius 26.25 m,
    # then straight south. With the lane's curvature in the lattice a member follows it to 0.5 m
    # (the arc ends inside a segment); from the levels alone (× the tightest legal curvature at
    # the step's speed) the closest member was 7.9 m away, beyond ε = 4 m.
    sc = make_scenario("T5")
    v, r = 7.0, 26.25
    s = v * sc.dt_s * np.arange(sc.n_steps + 1)
    quarter = np.pi / 2 * r
    ang = np.minimum(s, quarter) / r
    x = np.where(s > quarter, -1.75, -28 + r * np.sin(ang))
    y = np.where(s > quarter, -28 - (s - quarter), -28 + r * np.cos(ang))
    truth = np.c_[x, y]
    est = StateEstimate(
        t_s=0.0,
        state=np.array([-28.0, -1.75, 0.0, v]),
        position_sigma_m=0.05,
        heading_sigma_rad=0.005,
        speed_sigma_mps=0.05,
    )
    g = ground_truth(sc, est, use_cache=False)
    assert _nearest_m(truth, g.trajectories) < 1.0


def test_legal_start_moves_an_offroad_estimate_inside_the_gate():
    # T5 seed 0, M1: the car estimated half off the road (y = -2.68 m with the road's southern
    # edge at -3.5 m and a 1.8 m wide car): waypoint 0 itself is illegal.
    sc = make_scenario("T5")
    est = make_episode(sc, 0).estimate(0)
    assert _first_step(sc, est.state, est.t_s) == 0
    start = legal_start(sc, est)
    d = start.state[:2] - est.state[:2]
    gate = sc.spec.observation.gate_sigmas * est.position_sigma_m
    assert 0 < np.hypot(*d) <= gate + 1e-9
    assert _first_step(sc, start.state, est.t_s) != 0
    # Only the position moves; the nearest legal grid point of the gate is taken.
    np.testing.assert_array_equal(start.state[2:], est.state[2:])
    assert (start.t_s, start.position_sigma_m) == (est.t_s, est.position_sigma_m)
    legal = legal_offsets(sc, est)
    np.testing.assert_allclose(d, legal[0])
    grid = gate_offsets(est, sc.spec.observation.gate_sigmas)
    nearer = grid[np.hypot(*grid.T) < np.hypot(*legal[0]) - 1e-9]
    assert all(_first_step(sc, est.state + np.r_[o, 0, 0], est.t_s) == 0 for o in nearer)
    # Γ* starts from the same position.
    g = ground_truth(sc, est, use_cache=False)
    # (Γ* runs from the estimate rounded to 1e-4 for its cache key.)
    np.testing.assert_allclose(
        g.roots[:, :2], np.broadcast_to(start.state[:2], (len(g.roots), 2)), atol=1e-3
    )
    np.testing.assert_allclose(g.position_offset_m, d, atol=1e-3)


def test_legal_start_keeps_a_legal_estimate_and_gives_up_without_a_legal_position():
    sc = make_scenario("T4")
    est = make_episode(sc, 0).estimate(1)
    assert legal_start(sc, est) is est
    # Deep inside nothing legal (far off the map): nothing to move to, the estimate stays.
    lost = dataclasses.replace(est, state=np.r_[-1e4, -1e4, est.state[2:]])
    assert len(legal_offsets(sc, lost)) == 0 and legal_start(sc, lost) is lost


def test_every_method_starts_legal_t5_seed0_m1(tmp_path):
    # Before: ToT's 264 proposals all failed at waypoint 0 (the estimate half off the road), and
    # so did CV's; coverage 0, invalid fraction 1.
    from trace_forecast.bench.episode import episode_contexts, run_method_episode

    sc = make_scenario("T5")
    ep = make_episode(sc, 0)
    (ctx,) = episode_contexts(sc, ep, 0, 1)
    np.testing.assert_array_equal(ctx.estimate.state, legal_start(sc, ep.estimate(0)).state)
    for method in ("tot", "cv"):
        run = run_method_episode("T5", method, 0, n_updates=1, cache_dir=tmp_path)
        row = run.rows[0]
        assert row["n_feasible_out"] > 0 and row["invalid_fraction"] < 1.0
        if method == "tot":
            assert row["coverage"] > 0.01 and row["hit"] == 1

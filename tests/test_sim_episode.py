"""Episodes: seeded, on the dt grid, with the documented observation model and estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.core import Observation
from trace_forecast.errors import TrajectoryError
from trace_forecast.observe.estimate import estimate_state
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.sim.kinematics import rollout

TASKS = ["T1", "T2", "T3", "T4", "T5"]


@pytest.mark.parametrize("task", TASKS)
def test_deterministic_and_seed_dependent(task):
    sc = make_scenario(task)
    a, b, c = make_episode(sc, 3), make_episode(sc, 3), make_episode(sc, 4)
    assert a.behaviour == b.behaviour
    np.testing.assert_array_equal(a.target, b.target)
    assert a.observations == b.observations
    assert a.observations != c.observations


@pytest.mark.parametrize("task", TASKS)
def test_grid_length_observations_and_updates(task):
    sc = make_scenario(task)
    o = sc.spec.observation
    for seed in range(6):
        ep = make_episode(sc, seed)
        n = len(ep.times_s)
        np.testing.assert_allclose(ep.times_s, np.arange(n) * sc.dt_s)
        assert ep.target.shape == (n, 4) and ep.observer.shape == (n, 4)
        ts = np.array([ob.t_s for ob in ep.observations])
        assert len(ts) == o.n_updates + 1 and np.all(np.diff(ts) > 0)
        np.testing.assert_allclose(ts / sc.dt_s, np.round(ts / sc.dt_s), atol=1e-9)  # on the grid
        # Consecutive received observations are at least one interval apart (snapping aside).
        assert np.diff(ts).min() >= o.min_interval_s - sc.dt_s
        np.testing.assert_array_equal(ep.update_times_s, ts[1:])
        # Long enough for the last update plus the horizon, and not longer.
        assert n == round(ep.update_times_s[-1] / sc.dt_s) + sc.n_steps + 1
        for i in range(ep.n_updates):
            f = ep.true_future(i)
            assert f.shape == (sc.n_steps + 1, 4)
            np.testing.assert_array_equal(f[0], ep.target[ep.update_step(i)])
        # Noise is truncated inside the observation gate.
        for ob in ep.observations:
            k = round(ob.t_s / sc.dt_s)
            err = math.dist(ob.xy, ep.target[k, :2])
            assert err < o.gate_sigmas * o.position_sigma_m
        np.testing.assert_allclose(ep.observer, sc.observer.states(ep.times_s))


def test_noise_has_the_configured_sigma():
    sc = make_scenario("T4")
    errs = []
    for seed in range(150):
        ep = make_episode(sc, seed)
        for ob in ep.observations:
            errs.append(np.subtract(ob.xy, ep.target[round(ob.t_s / sc.dt_s), :2]))
    e = np.array(errs)
    sigma = sc.spec.observation.position_sigma_m
    # Truncation at 3 sigma shrinks the per-axis std by ~1.7 %; 900 samples give ~±3 %.
    assert np.std(e, axis=0) == pytest.approx([sigma, sigma], rel=0.08)
    assert np.abs(e.mean(axis=0)).max() < 0.04


def test_dropouts_and_intervals_follow_the_spec():
    sc = make_scenario("T1")
    o = sc.spec.observation
    gaps = np.concatenate(
        [np.diff([ob.t_s for ob in make_episode(sc, s).observations]) for s in range(200)]
    )
    # A gap spans 1 + (number of dropped) intervals of mean (min+max)/2: mean gap = mean / (1 - p).
    mean_interval = 0.5 * (o.min_interval_s + o.max_interval_s)
    assert gaps.mean() == pytest.approx(mean_interval / (1 - o.dropout_prob), rel=0.06)
    assert gaps.min() >= o.min_interval_s - sc.dt_s


def test_estimate_closed_form():
    obs = (
        Observation(0.0, (0.0, 0.0), 0.5),
        Observation(4.0, (3.0, 4.0), 0.5),
        Observation(10.0, (3.0, 10.0), 0.5),
    )
    est = estimate_state(obs)
    assert est.t_s == 10.0
    np.testing.assert_allclose(est.state, [3.0, 10.0, math.pi / 2, 1.0])
    sd = math.hypot(0.5, 0.5)
    assert est.position_sigma_m == 0.5
    assert est.speed_sigma_mps == pytest.approx(sd / 6.0)
    assert est.heading_sigma_rad == pytest.approx(sd / 6.0)
    early = estimate_state(obs, t_s=5.0)
    np.testing.assert_allclose(early.state, [3.0, 4.0, math.atan2(4, 3), 5.0 / 4.0])
    assert estimate_state(obs, max_speed_mps=0.8).state[3] == 0.8
    with pytest.raises(TrajectoryError, match="two observations"):
        estimate_state(obs[:1])


def test_episode_estimate_uses_the_last_two_observations():
    sc = make_scenario("T2")
    ep = make_episode(sc, 7)
    for i in range(ep.n_updates):
        est = ep.estimate(i)
        a, b = ep.observations[i], ep.observations[i + 1]
        assert est.t_s == ep.update_times_s[i] == b.t_s
        np.testing.assert_allclose(est.state[:2], b.xy)
        d = np.subtract(b.xy, a.xy)
        assert est.state[2] == pytest.approx(math.atan2(d[1], d[0]))
    with pytest.raises(TrajectoryError, match="0 is M1"):
        ep.estimate(ep.n_updates)


@pytest.mark.parametrize("task", TASKS)
def test_true_trajectory_is_an_exact_rollout(task):
    """The simulator only ever integrates controls with the one kinematic model: recovering the
    per-step controls from the trajectory and rolling them out again reproduces it."""
    sc = make_scenario(task)
    ep = make_episode(sc, 1)
    tr = ep.target
    dt = sc.dt_s
    a = np.diff(tr[:, 3]) / dt
    s = 0.5 * (tr[:-1, 3] + tr[1:, 3]) * dt
    dh = np.angle(np.exp(1j * np.diff(tr[:, 2])))
    kappa = np.where(s > 1e-12, dh / np.maximum(s, 1e-12), 0.0)
    again = rollout(tr[:1], np.stack([a, kappa], axis=1)[None], dt, sc.limits)[0]
    np.testing.assert_allclose(again, tr, atol=1e-6)
    lim = sc.limits
    assert np.all(np.abs(a) <= lim.max_accel_mps2 + 1e-9)
    assert np.all(tr[:, 3] <= lim.max_speed_mps + 1e-9) and np.all(tr[:, 3] >= 0)
    assert np.all(np.abs(kappa) <= lim.max_curvature_1pm + 1e-9)


def test_forced_behaviour_keeps_the_other_draws():
    sc = make_scenario("T5")
    a = make_episode(sc, 5, behaviour="straight_on")
    b = make_episode(sc, 5, behaviour="free_right_turn")
    assert a.behaviour == "straight_on" and a.rare and not b.rare
    assert [o.t_s for o in a.observations] == [o.t_s for o in b.observations]
    # Straight on ends far east of the turn, which ends south of the main road.
    assert a.target[-1, 0] > 20 and b.target[-1, 1] < -10

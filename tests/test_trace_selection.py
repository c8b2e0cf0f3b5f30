"""TRACE's output selection: the generator's best-supported proposals first, then farthest-point."""

from __future__ import annotations

import numpy as np
import pytest

from test_reasoning_fakes import FakeCritic, FakeEpisode, FakeProposer, FakeWorld
from trace_forecast.propose.budget import max_k_under_cap
from trace_forecast.propose.vlm import output_cap
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.reasoning.selection import (
    farthest_point,
    max_waypoint_distance,
    select_n,
    supported_cover,
)
from trace_forecast.scenario.registry import make_scenario


def _lines(offsets):
    t = np.linspace(0, 10, 6)
    return np.stack([np.stack([t, np.full_like(t, o), 0 * t, 0 * t + 1], -1) for o in offsets])


def test_supported_cover_takes_the_densest_first_and_covers():
    # Five proposals agree near 0 (support 5 at radius 1), two near 10, one alone at 30.
    tr = _lines([30.0, 10.0, 0.0, 0.3, -0.3, 0.6, -0.6, 10.4])
    lead = supported_cover(tr, 1.0, 8)
    assert lead[0] == 2  # offset 0: within 1 m of all five of its cluster
    assert set(lead.tolist()) == {2, 1, 0}  # one per cluster: each cluster is then covered
    assert lead.tolist().index(1) < lead.tolist().index(0)  # the pair before the loner
    d = max_waypoint_distance(tr, tr[lead]).min(axis=1)
    assert (d <= 1.0).all()
    assert supported_cover(tr, 1.0, 2).tolist() == lead[:2].tolist()  # the cap keeps the order


def test_select_n_opens_with_the_lead_then_continues_farthest_point():
    tr = _lines([0.0, 1.0, 2.0, 10.0, 5.0, 7.0])
    feas = np.ones(6, bool)
    feas[5] = False
    idx = select_n(tr, feas, 4, lead=np.array([2, 5, 1]))  # 5 is infeasible: skipped
    assert idx[:2].tolist() == [2, 1]
    # From {2, 1} the farthest feasible is 10 (index 3), then the one farthest from {1, 2, 10}: 5.
    assert idx[2:].tolist() == [3, 4]
    # Without a lead: the old rule (seeded with the first feasible candidate).
    assert select_n(tr, feas, 3).tolist() == [0, 3, 4]


def test_farthest_point_from_a_start_set():
    tr = _lines([0.0, 1.0, 2.0, 10.0, 5.0])
    assert farthest_point(tr, 4, start=np.array([3])).tolist() == [3, 0, 4, 2]
    assert farthest_point(tr, 3).tolist() == farthest_point(tr, 3, start=np.array([0])).tolist()


def _ctx(sc):
    ep = FakeEpisode(sc, 0)
    est = ep.estimate(0)
    obs = tuple(o for o in ep.observations if o.t_s <= est.t_s + 1e-9)
    return UpdateContext(sc, est, sc.observer.states(est.t_s), obs, 1, seed=0)


@pytest.fixture(scope="module")
def sc():
    return make_scenario("T1")


def _generator_proposals(prop, world, reqs):
    from trace_forecast.reasoning.base import extend

    # The generator's own whole-horizon proposals: the root's answers and the last level's
    # children (the fake proposer answers a request the same way twice).
    gen = [
        extend(r.node, prop.propose(r).trajectories, r.horizon_steps)
        for r in reqs
        if r.round_index in (0, 2)
    ]
    gen = np.concatenate(gen)
    return gen[world.check(gen, reqs[0].t0_s).feasible]


def test_trace_output_opens_with_the_generators_best_supported_proposals(sc):
    prop = FakeProposer(0)
    world = FakeWorld(sc)
    # Without the fan (lead_fan=(1, 1)) the lead is the generator's proposals only.
    strat = make_strategy("trace", world=world, proposer=prop, critic=FakeCritic(), lead_fan=(1, 1))
    strat.reset()
    res = strat.update(_ctx(sc))
    reqs = list(prop.requests)
    assert reqs[0].horizon_steps == sc.n_steps  # the root answers whole-horizon forecasts
    gen = _generator_proposals(prop, world, reqs)
    n_lead = res.extra["lead"]
    assert n_lead >= 2
    head = res.hypotheses[:n_lead]
    assert (max_waypoint_distance(head, gen).min(axis=1) < 1e-9).all()  # all the generator's
    eps = float(sc.spec.evaluation.epsilon_m)
    want = supported_cover(gen, 0.5 * eps, n_lead)
    assert max_waypoint_distance(head[:1], gen[want[:1]])[0, 0] < 1e-9  # the most supported
    # ... and what follows is not: a candidate the generator did not propose comes after them.
    assert res.feasible[:n_lead].all()


def test_trace_lead_fans_its_best_forecasts_over_the_estimates_uncertainty(sc):
    from trace_forecast.reasoning._model_based import start_fan
    from trace_forecast.reasoning.base import controls_of
    from trace_forecast.sim.kinematics import rollout

    prop = FakeProposer(0)
    world = FakeWorld(sc)
    strat = make_strategy("trace", world=world, proposer=prop, critic=FakeCritic())
    strat.reset()
    ctx = _ctx(sc)
    res = strat.update(ctx)
    reqs = list(prop.requests)
    gen = _generator_proposals(prop, world, reqs)
    root = gen[: len(prop.propose(reqs[0]).trajectories)]  # the root's whole-horizon answers
    n_lead = res.extra["lead"]
    head = res.hypotheses[:n_lead]
    eps = float(sc.spec.evaluation.epsilon_m)
    assert n_lead <= 0.5 * int(sc.spec.evaluation.n_hypotheses)
    # No two lead members within ε/2 of each other: the fan adds only where it differs.
    d = max_waypoint_distance(head, head)
    assert (d[~np.eye(n_lead, dtype=bool)] > 0.5 * eps).all()
    # Each member is a generator proposal or one re-rooted at a start of the ±2σ fan: the same
    # controls from a heading / speed on the grid.
    grid = start_fan(ctx, 7, 7)
    own = max_waypoint_distance(head, gen).min(axis=1) < 1e-9
    fanned = 0
    for m in head[~own]:
        assert np.isclose(grid, m[0]).all(axis=1).any()
        again = rollout(
            np.repeat(m[:1], len(root), 0), controls_of(root, sc.dt_s), sc.dt_s, sc.limits
        )
        assert max_waypoint_distance(m[None], again).min() < 1e-6
        fanned += 1
    assert fanned >= 1 and own.sum() >= 1
    assert res.extra["lead_fan_checked"] == 2 * (len(grid) - 1)  # two forecasts, centre left out


def test_trace_requests_fit_the_output_token_cap(sc):
    prop = FakeProposer(0)
    strat = make_strategy("trace", world=FakeWorld(sc), proposer=prop, critic=FakeCritic())
    strat.reset()
    strat.update(_ctx(sc))
    for r in prop.requests:
        need = 1.25 * (r.k * (10 * (r.horizon_steps + 1) + 30) + 400)
        assert need <= 16384, (r.round_index, r.k, r.horizon_steps)


def test_trace_root_fits_the_proposers_own_output_cap(sc):
    # A backend with a smaller cap than 16384 gets a root request it can answer whole.
    prop = FakeProposer(0)
    prop.max_output_tokens = 6000
    strat = make_strategy("trace", world=FakeWorld(sc), proposer=prop, critic=FakeCritic())
    strat.reset()
    strat.update(_ctx(sc))
    root = prop.requests[0]
    assert root.horizon_steps == sc.n_steps
    assert root.k == max_k_under_cap(sc.n_steps + 1, 6000) < max_k_under_cap(sc.n_steps + 1)


def test_max_k_under_cap_is_the_largest_that_fits():
    for n_wp in (11, 31, 61):
        k = max_k_under_cap(n_wp)
        assert output_cap(k, n_wp) <= 16384
        assert 1.25 * ((k + 1) * (10 * n_wp + 30) + 400) > 16384  # one more would not fit
    assert max_k_under_cap(31) == 37


def test_the_fused_farthest_point_loop_picks_as_numpy_does():
    from trace_forecast.reasoning._fps_kernel import fps_picks

    rng = np.random.default_rng(3)
    tr = rng.normal(size=(50, 11, 4))[rng.integers(0, 50, 400)]  # copies: exact ties
    x, y = np.ascontiguousarray(tr[..., 0].T), np.ascontiguousarray(tr[..., 1].T)
    xm, ym = np.ascontiguousarray(tr[..., 0]), np.ascontiguousarray(tr[..., 1])  # the kernel's
    for start in ([0], [5, 9, 3]):
        got = fps_picks(xm, ym, np.asarray(start, np.int64), 60)
        # The numpy loop of farthest_point, written out (first maximum on ties).
        picked = list(start)
        d = lambda j: ((x - x[:, j : j + 1]) ** 2 + (y - y[:, j : j + 1]) ** 2).max(axis=0)  # noqa: E731
        mind = np.min([d(j) for j in picked], axis=0)
        mind[picked] = -1.0
        while len(picked) < 60:
            j = int(np.argmax(mind))
            picked.append(j)
            mind = np.minimum(mind, d(j))
            mind[picked] = -1.0
        assert got.tolist() == picked

"""The strategies over fake stages: budgets, tree shape, pruning, memory, selection, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from test_reasoning_fakes import FakeCritic, FakeEpisode, FakeProposer, FakeWorld
from trace_forecast.core import Observation
from trace_forecast.errors import MissingExtra
from trace_forecast.propose.budget import max_k_under_cap
from trace_forecast.reasoning import METHODS, UpdateContext, make_strategy
from trace_forecast.reasoning.giot import giot_plan
from trace_forecast.reasoning.selection import farthest_point, max_waypoint_distance, select_n
from trace_forecast.reasoning.tot import calls_per_level, segment_steps
from trace_forecast.scenario.registry import make_scenario


@pytest.fixture(scope="module")
def sc():
    return make_scenario("T1")


def contexts(sc, seed=0):
    ep = FakeEpisode(sc, seed)
    out = []
    for i in range(1, len(ep.update_times_s) + 1):
        est = ep.estimate(i - 1)
        obs = tuple(o for o in ep.observations if o.t_s <= est.t_s + 1e-9)
        out.append(UpdateContext(sc, est, sc.observer.states(est.t_s), obs, i, seed=seed))
    return ep, out


def build(name, sc, seed=0):
    prop = FakeProposer(seed)
    strat = make_strategy(
        name, world=FakeWorld(sc), proposer=prop, critic=FakeCritic() if name == "trace" else None
    )
    return strat, prop


# --- selection ---------------------------------------------------------------------------------
def _lines(offsets):
    t = np.linspace(0, 10, 6)
    return np.stack([np.stack([t, np.full_like(t, o), 0 * t, 0 * t + 1], -1) for o in offsets])


def test_max_waypoint_distance_is_the_largest_gap():
    a = _lines([0.0])
    b = _lines([3.0])
    b[0, 4, 1] = 7.0  # one waypoint far off
    assert max_waypoint_distance(a, b)[0, 0] == pytest.approx(7.0)


def test_farthest_point_picks_the_extremes_first():
    tr = _lines([0.0, 1.0, 2.0, 10.0, 5.0])
    # From line 0 the farthest is 10, then the one farthest from both {0, 10} is 5.
    assert farthest_point(tr, 3).tolist() == [0, 3, 4]


def test_select_n_takes_feasible_first_then_fills():
    tr = _lines([0, 1, 2, 3, 4, 5])
    feas = np.array([False, True, False, True, False, True])
    idx = select_n(tr, feas, 4)
    assert len(idx) == 4
    assert set(idx[:3].tolist()) == {1, 3, 5} and not feas[idx[3]]
    assert select_n(tr, feas, 2).tolist() == [1, 5]  # FPS among the feasible


# --- the tree plan -------------------------------------------------------------------------------
def test_segments_and_calls_plan():
    assert segment_steps(30, 3) == [10, 10, 10]
    assert segment_steps(31, 3) == [10, 10, 11]
    assert calls_per_level(12, 3) == [1, 5, 6]
    assert sum(calls_per_level(7, 4)) == 7


# --- every strategy: budgets and counts -----------------------------------------------------------
@pytest.mark.parametrize("name", [*METHODS, "trace-nocritic", "trace-randcf"])
def test_budgets_and_counts(sc, name):
    strat, prop = build(name, sc)
    ev = sc.spec.evaluation
    _, ctxs = contexts(sc)
    for ctx in ctxs[:3]:
        r = strat.update(ctx)
        assert r.calls <= ev.max_calls
        assert r.calls == (len(prop.requests) if strat.uses_generator else 0)
        assert r.hypotheses.shape[1:] == (sc.n_steps + 1, 4)
        assert 1 <= len(r.hypotheses) <= ev.n_hypotheses
        np.testing.assert_allclose(
            r.hypotheses[:, 0, :2],
            np.broadcast_to(ctx.estimate.state[:2], (len(r.hypotheses), 2)),
            atol=1e-9,
        )
        # F on the output agrees with what the strategy reports, feasible ones first.
        np.testing.assert_array_equal(
            FakeWorld(sc).check(r.hypotheses, ctx.t0_s).feasible, r.feasible
        )
        assert np.all(np.diff(r.feasible.astype(int)) <= 0)
        assert 0 <= r.rejected <= r.generated and 0.0 <= r.invalid_fraction <= 1.0
        assert r.wall_s >= r.own_s >= 0.0
        prop.requests.clear()
    if not strat.uses_generator:
        assert r.calls == 0 and r.tokens == 0


def test_cot_is_one_call_one_trajectory(sc):
    strat, prop = build("cot", sc)
    r = strat.update(contexts(sc)[1][0])
    assert r.calls == 1 and len(r.hypotheses) == 1
    assert prop.requests[0].strategy == "cot" and prop.requests[0].k == 1
    assert prop.requests[0].horizon_steps == sc.n_steps


def test_giot_iterates_without_concluding(sc):
    strat, prop = build("giot", sc)
    r = strat.update(contexts(sc)[1][0])
    ev = sc.spec.evaluation
    k_cap = max_k_under_cap(sc.n_steps + 1)  # 37 of 31 waypoints under 16384 output tokens
    n_iter, n_final = giot_plan(ev.n_hypotheses, ev.max_calls, k_cap)
    assert (n_iter, n_final) == (8, 4)
    assert [q.round_index for q in prop.requests] == list(range(ev.max_calls))
    assert all(q.strategy == "giot" and q.k <= k_cap for q in prop.requests)
    assert [q.final_n for q in prop.requests] == [0] * n_iter + [ev.n_hypotheses] * n_final
    assert sum(q.k for q in prop.requests[n_iter:]) == ev.n_hypotheses
    # The output is the final set: the last n_final answers (re-proposed with the same requests).
    final = np.concatenate(
        [FakeProposer(0).propose(q).trajectories for q in prop.requests[n_iter:]]
    )
    assert r.generated == ev.n_hypotheses == len(final)
    d = max_waypoint_distance(r.hypotheses, final).min(axis=1)
    assert np.all(d < 1e-9)


def test_tot_expands_only_feasible_partials(sc):
    strat, prop = build("tot", sc)
    ctx = contexts(sc)[1][0]
    strat.update(ctx)
    _, calls, k = strat.plan(sc)
    assert k == math.ceil(sc.spec.evaluation.n_hypotheses / calls[-1])
    assert [q.round_index for q in prop.requests].count(0) == 1
    world = FakeWorld(sc)
    for q in prop.requests:
        assert q.horizon_steps == 10 and q.k == k and q.strategy == "tot" and q.memory is None
        if len(q.node) > 1:  # every expanded node was feasible on its partial trajectory
            assert world.check(q.node[None], ctx.t0_s).feasible[0]
            assert len(q.node) - 1 in (10, 20)


def test_trace_memory_grows_and_persists(sc):
    strat, prop = build("trace", sc)
    _, ctxs = contexts(sc)
    r1 = strat.update(ctxs[0])
    kinds = [{e.kind for e in q.memory.examples} for q in prop.requests]
    assert kinds[0] == set()  # nothing learned before the first call
    assert {"feasible", "rejected", "edge_case"} <= kinds[-1]
    rej = [e for e in strat.memory.of_kind("rejected")]
    assert all(e.reasons for e in rej) and any("kin.speed" in e.reasons for e in rej)
    assert r1.extra["cf_generated"] > 0 and r1.extra["edge_cases"] > 0
    assert r1.generated > r1.calls * 1  # generator children plus counterfactuals
    n_mem = len(strat.memory.examples)
    prop.requests.clear()
    strat.update(ctxs[1])
    assert len(prop.requests[0].memory.examples) >= n_mem  # persists across updates
    strat.reset()
    assert strat.memory.examples == []


def test_trace_prunes_what_a_new_observation_contradicts(sc):
    strat, _ = build("trace-nocritic", sc)
    _, ctxs = contexts(sc)
    r1 = strat.update(ctxs[0])
    prev = r1.hypotheses[r1.feasible]
    c2 = ctxs[1]
    k = round((c2.t0_s - ctxs[0].t0_s) / sc.dt_s)
    # An observation far from every previous hypothesis: all branches pruned, no seeds.
    far = Observation(
        c2.t0_s, (float(prev[:, k, 0].max() + 50), float(prev[:, k, 1].max() + 50)), 0.5
    )
    strat.update(dataclasses.replace(c2, observations=(*ctxs[0].observations, far)))
    assert strat._acc["extra"]["pruned"] == len(prev) and strat._acc["extra"]["seeds"] == 0
    # An observation on one of them: it survives and is re-rooted at the new estimate.
    strat2, _ = build("trace-nocritic", sc)
    r1 = strat2.update(ctxs[0])
    prev = r1.hypotheses[r1.feasible]
    on = Observation(c2.t0_s, (float(prev[0, k, 0]), float(prev[0, k, 1])), 0.5)
    r2 = strat2.update(dataclasses.replace(c2, observations=(*ctxs[0].observations, on)))
    assert 1 <= strat2._acc["extra"]["seeds"] < len(prev)
    assert r2.extra["pruned"] >= 1


def test_trace_needs_the_critic_or_an_explicit_ablation(sc, monkeypatch):
    with pytest.raises(ValueError, match="trace-nocritic"):
        make_strategy("trace", world=FakeWorld(sc), proposer=FakeProposer())
    assert make_strategy("trace-nocritic", world=FakeWorld(sc), proposer=FakeProposer()).name == (
        "trace-nocritic"
    )
    import importlib

    from trace_forecast.bench import toolkit

    real = importlib.import_module

    def no_torch(name, *a, **kw):
        if name == "torch":
            raise ImportError("no torch")
        return real(name, *a, **kw)

    monkeypatch.setattr(importlib, "import_module", no_torch)
    with pytest.raises(MissingExtra, match="critic"):
        toolkit._load_critic()


def test_context_carries_no_ground_truth():
    names = {f.name for f in dataclasses.fields(UpdateContext)}
    assert names == {
        "scenario",
        "estimate",
        "observer_state",
        "observations",
        "update_index",
        "seed",
    }


@pytest.mark.parametrize("name", ["trace", "uniform", "tot"])
def test_deterministic_given_seed(sc, name):
    _, ctxs = contexts(sc)
    a = build(name, sc)[0].update(ctxs[0]).hypotheses
    b = build(name, sc)[0].update(ctxs[0]).hypotheses
    np.testing.assert_array_equal(a, b)

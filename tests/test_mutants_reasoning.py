"""The strategies' plans and the model-based baselines, pinned by value on the real world model.

Each test states a rule of docs/strategies.md in closed form (the tree's segment and call plan,
the cv / ctrv fans over ± 2 σ of the estimate, the uniform sampler's control ranges, the
generator requests of cot and giot) so that a changed constant or comparison fails here.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from test_loop_strategies import context
from trace_forecast.core import Observation, Proposal, StateEstimate, Usage
from trace_forecast.kinematics import invert, max_waypoint_distance, rollout
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.reasoning.base import extend
from trace_forecast.reasoning.giot import giot_plan
from trace_forecast.reasoning.tot import calls_per_level, segment_steps
from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

N_OUT = 8
SIGMA_H_RAD, SIGMA_V_MPS = 0.05, 0.5


@pytest.fixture(scope="module")
def scene():
    spec = base_spec("road")
    spec["evaluation"] = {"epsilon_m": 2.0, "n_hypotheses": N_OUT, "max_calls": 5}
    sc = make(spec)
    return sc, WorldModel(sc)


def ctx_at(sc, speed=5.0, heading=0.3, seed=0):
    state = np.array([100.0, 100.0, heading, speed])
    est = StateEstimate(0.0, state, 0.5, SIGMA_H_RAD, SIGMA_V_MPS)
    return UpdateContext(
        scenario=sc,
        estimate=est,
        observer_state=np.asarray(sc.observer.states(0.0), float),
        observations=(Observation(0.0, (100.0, 100.0), 0.5),),
        update_index=1,
        seed=seed,
    )


def steps_of(traj):
    d = np.diff(traj[..., :2], axis=-2)
    return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])


# --- the tree's plan ----------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.integers(1, 200), st.integers(1, 12))
def test_segments_cover_the_horizon_evenly(n_steps, depth):
    segs = segment_steps(n_steps, depth)
    assert sum(segs) == n_steps and len(segs) == min(depth, n_steps)
    assert max(segs) - min(segs) <= 1 and segs == sorted(segs)  # earlier ones not longer


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 8))
def test_calls_one_on_the_root_rest_spread_remainder_last(max_calls, depth):
    calls = calls_per_level(max_calls, depth)
    assert len(calls) == depth and sum(calls) == max_calls
    if depth > 1 and max_calls > 1:
        assert calls[0] == 1
        mid = calls[1:-1]
        assert all(c == (max_calls - 1) // (depth - 1) for c in mid)
        assert calls[-1] == (max_calls - 1) // (depth - 1) + (max_calls - 1) % (depth - 1)
    else:
        assert calls[0] == max_calls


def test_plan_k_fills_the_output_from_the_last_level(scene):
    sc, wm = scene
    tot = make_strategy("tot", world=wm, proposer=object())
    segs, calls, k = tot.plan(sc)
    assert segs == [10, 10, 10] and calls == [1, 2, 2]
    assert k == math.ceil(N_OUT / 2)
    assert make_strategy("tot", world=wm, proposer=object(), k=7).plan(sc)[2] == 7
    assert make_strategy("tot", world=wm, proposer=object(), depth=2).plan(sc)[:2] == (
        [15, 15],
        [1, 4],
    )


def test_extend_appends_continuations_to_a_prefix():
    prefix = np.arange(12, dtype=float).reshape(3, 4)
    kids = np.stack(
        [np.vstack([prefix[-1], prefix[-1] + i + 1, prefix[-1] + 2 * i + 2]) for i in range(2)]
    )
    out = extend(prefix, kids, 2)
    assert out.shape == (2, 5, 4)
    np.testing.assert_array_equal(out[:, :3], np.broadcast_to(prefix, (2, 3, 4)))
    np.testing.assert_array_equal(out[:, 3:], kids[:, 1:])
    assert extend(prefix, np.empty((0, 3, 4)), 2).shape == (0, 5, 4)
    longer = np.concatenate([kids, kids[:, -1:] + 1], axis=1)  # a row past the segment: cut
    np.testing.assert_array_equal(extend(prefix, longer, 2), out)
    one = extend(prefix, kids[:1, :2], 1)  # a single continuation of one step
    assert one.shape == (1, 4, 4) and np.array_equal(one[0, 3], kids[0, 1])


# --- the model-based baselines ------------------------------------------------------------------
def test_cv_is_straight_lines_over_the_estimate_fan(scene):
    sc, wm = scene
    ctx = ctx_at(sc)
    r = make_strategy("cv", world=wm).update(ctx)
    assert len(r.hypotheses) == N_OUT and r.calls == 0 and r.generated == 9  # a 3 x 3 fan
    assert r.generator_valid == 9 and r.rejected == 0
    seg, head = steps_of(r.hypotheses)
    # Each is straight at constant speed: one heading and one step length per trajectory.
    np.testing.assert_allclose(head - head[:, :1], 0.0, atol=1e-9)
    np.testing.assert_allclose(seg - seg[:, :1], 0.0, atol=1e-9)
    hs = np.round((head[:, 0] - 0.3) / SIGMA_H_RAD, 6)
    vs = np.round((seg[:, 0] / sc.dt_s - 5.0) / SIGMA_V_MPS, 6)
    assert set(hs) <= {-2.0, 0.0, 2.0} and set(vs) <= {-2.0, 0.0, 2.0}
    assert len(set(zip(hs, vs, strict=True))) == N_OUT
    np.testing.assert_allclose(r.hypotheses[:, 0, :2], 100.0)


def test_cv_speeds_are_clipped_to_the_limits(scene):
    sc, wm = scene
    r = make_strategy("cv", world=wm).update(ctx_at(sc, speed=0.2))
    seg, _ = steps_of(r.hypotheses)
    v = seg[:, 0] / sc.dt_s
    assert v.min() == pytest.approx(0.0, abs=1e-9)  # 0.2 - 2 * 0.5 clipped to the minimum 0
    assert np.isclose(v.max(), 1.2)


def test_ctrv_fans_turn_rates_over_half_the_maximum(scene):
    sc, wm = scene
    ctx = ctx_at(sc)
    r = make_strategy("ctrv", world=wm).update(ctx)
    assert len(r.hypotheses) == N_OUT and r.generated == 8 and r.calls == 0
    h = r.hypotheses
    speed = h[:, 0, 3]
    np.testing.assert_allclose(h[..., 3] - speed[:, None], 0.0, atol=1e-9)  # constant speed
    turn = np.diff(np.unwrap(h[..., 2], axis=1), axis=1) / sc.dt_s  # yaw rate [rad/s]
    np.testing.assert_allclose(turn - turn[:, :1], 0.0, atol=1e-6)  # constant turn rate
    half = 0.5 * sc.limits.max_yaw_rate_radps
    assert sorted(np.round(turn[:, 0] / half, 4)) == [-1.0] * 4 + [1.0] * 4
    assert sorted(np.round((speed - 5.0) / SIGMA_V_MPS, 4).tolist()) == sorted(
        np.round(np.linspace(-2, 2, 4), 4).tolist() * 2
    )


def test_uniform_controls_within_the_limits_and_seeded(scene):
    sc, wm = scene
    lim = sc.limits
    a = make_strategy("uniform", world=wm).update(ctx_at(sc, seed=3))
    b = make_strategy("uniform", world=wm).update(ctx_at(sc, seed=3))
    c = make_strategy("uniform", world=wm).update(ctx_at(sc, seed=4))
    np.testing.assert_array_equal(a.hypotheses, b.hypotheses)
    assert not np.array_equal(a.hypotheses, c.hypotheses)
    assert a.generated == 8 * N_OUT and a.generator_valid + a.rejected == a.generated
    h = a.hypotheses
    dv = np.diff(h[..., 3], axis=1) / sc.dt_s
    assert dv.min() >= -lim.max_decel_mps2 - 1e-9 and dv.max() <= lim.max_accel_mps2 + 1e-9
    # Piecewise-constant acceleration in 5 pieces of 6 steps (30 steps).
    for piece in range(5):
        blk = dv[:, 6 * piece : 6 * piece + 6]
        moving = (h[:, 6 * piece + 1 : 6 * piece + 7, 3] > 1e-6) & (
            h[:, 6 * piece + 1 : 6 * piece + 7, 3] < lim.max_speed_mps - 1e-6
        )
        ok = moving.all(axis=1)
        np.testing.assert_allclose(blk[ok] - blk[ok][:, :1], 0.0, atol=1e-6)
    # Start headings spread around the estimate (sampled with its sigma), positions at it.
    np.testing.assert_allclose(h[:, 0, :2], 100.0)
    assert np.abs(h[:, 0, 2] - 0.3).max() < 6 * SIGMA_H_RAD
    assert np.std(h[:, 0, 2]) > 0


# --- generator requests ---------------------------------------------------------------------------
class Straight:
    """k straight continuations of ``node[-1]`` at its speed."""

    name = "straight"

    def __init__(self):
        self.requests = []

    def propose(self, req):
        self.requests.append(req)
        x, y, h, v = np.asarray(req.node, float)[-1]
        s = np.arange(req.horizon_steps + 1) * v * req.scenario.dt_s
        one = np.stack([x + s * math.cos(h), y + s * math.sin(h), 0 * s + h, 0 * s + v], axis=1)
        return Proposal(np.repeat(one[None], req.k, 0), "why", Usage(1, 3, 4, 0.25), self.name)


def test_cot_asks_once_for_one_full_horizon_trajectory(scene):
    sc, wm = scene
    prop = Straight()
    r = make_strategy("cot", world=wm, proposer=prop).update(ctx_at(sc, seed=2))
    (q,) = prop.requests
    assert (q.k, q.horizon_steps, q.strategy, q.round_index, q.seed) == (1, 30, "cot", 0, 2000)
    assert len(r.hypotheses) == 1 and r.feasible.tolist() == [True]
    assert (r.calls, r.tokens, r.generated, r.generator_valid, r.rationale) == (1, 7, 1, 1, "why")
    assert r.generator_latency_s == pytest.approx(0.25)


def test_giot_spends_every_call_and_keeps_the_last_answer(scene):
    sc, wm = scene
    prop = Straight()
    r = make_strategy("giot", world=wm, proposer=prop).update(ctx_at(sc, seed=1))
    assert [q.round_index for q in prop.requests] == [0, 1, 2, 3, 4]
    assert [q.seed for q in prop.requests] == [1000, 1001, 1002, 1003, 1004]
    assert all(
        q.k == N_OUT and q.horizon_steps == 30 and q.strategy == "giot" for q in prop.requests
    )
    assert r.calls == 5 and r.tokens == 35 and r.generated == N_OUT  # only the last is kept
    assert r.generator_valid == N_OUT


@pytest.fixture(scope="module")
def small():
    """The scene with a budget of N = 1, then N = 4 outputs."""
    out = {}
    for n in (1, 4):
        spec = base_spec("road")
        spec["evaluation"] = {"epsilon_m": 2.0, "n_hypotheses": n, "max_calls": 2}
        sc = make(spec)
        out[n] = (sc, WorldModel(sc))
    return out


def test_cv_with_one_output_is_the_estimate_itself(small):
    sc, wm = small[1]
    r = make_strategy("cv", world=wm).update(ctx_at(sc, speed=5.0, heading=0.3))
    assert r.generated == 1 and len(r.hypotheses) == 1
    np.testing.assert_allclose(r.hypotheses[0, :, 2], 0.3)
    np.testing.assert_allclose(r.hypotheses[0, :, 3], 5.0)


def test_cv_with_four_outputs_is_a_two_by_two_fan(small):
    sc, wm = small[4]
    r = make_strategy("cv", world=wm).update(ctx_at(sc, speed=5.0, heading=0.3))
    assert r.generated == 4
    pairs = {
        (round((h - 0.3) / SIGMA_H_RAD, 6), round((v - 5.0) / SIGMA_V_MPS, 6))
        for h, v in r.hypotheses[:, 0, 2:]
    }
    assert pairs == {(-2.0, -2.0), (-2.0, 2.0), (2.0, -2.0), (2.0, 2.0)}


def test_fan_speeds_are_clipped_at_the_maximum_too(small):
    sc, wm = small[4]
    top = sc.limits.max_speed_mps
    r = make_strategy("cv", world=wm).update(ctx_at(sc, speed=top - 0.5, heading=0.3))
    assert r.hypotheses[..., 3].max() == pytest.approx(top)


def test_ctrv_fans_from_the_estimated_heading(scene, small):
    sc, wm = scene
    r = make_strategy("ctrv", world=wm).update(ctx_at(sc, heading=0.3))
    np.testing.assert_allclose(r.hypotheses[:, 0, 2], 0.3)  # one heading: the estimate's
    sc1, wm1 = small[1]
    assert make_strategy("ctrv", world=wm1).update(ctx_at(sc1)).generated == 4  # one rate x 4


class Many(Straight):
    """Answers with more (or fewer) continuations than asked."""

    def __init__(self, n):
        super().__init__()
        self.n = n

    def propose(self, req):
        p = super().propose(req)
        return Proposal(np.repeat(p.trajectories[:1], self.n, 0), "", p.usage, self.name)


def test_cot_keeps_one_answer_and_survives_none(scene):
    sc, wm = scene
    r = make_strategy("cot", world=wm, proposer=Many(3)).update(ctx_at(sc))
    assert len(r.hypotheses) == 1 and (r.generated, r.rejected) == (1, 0)
    for name in ("cot", "giot"):
        r = make_strategy(name, world=wm, proposer=Many(0)).update(ctx_at(sc))
        assert len(r.hypotheses) == 0 and r.generated == 0 and r.generator_valid == 0
        assert r.feasible.dtype == bool and r.hypotheses.shape == (0, sc.n_steps + 1, 4)


def test_trace_requests_carry_the_memory_bound(scene):
    sc, wm = scene
    prop = Straight()
    strat = make_strategy("trace-nocritic", world=wm, proposer=prop, memory_per_kind=3)
    strat.update(ctx_at(sc))
    assert prop.requests and all(q.memory.max_per_kind == 3 for q in prop.requests)


def test_registry_names_and_errors():
    from trace_forecast.errors import InputError
    from trace_forecast.reasoning import registry

    assert registry.generator_methods() == frozenset(
        {"cot", "giot", "tot", "trace", "trace-nocritic", "trace-randcf"}
    )
    assert registry.check_method("tot") == "tot"
    with pytest.raises(InputError, match=r"^--vlm-method: unknown method 'tott'"):
        registry.check_method("tott", "--vlm-method")


def test_requests_carry_the_context(scene):
    sc, wm = scene
    prop = Straight()
    ctx = ctx_at(sc, seed=4)
    make_strategy("cot", world=wm, proposer=prop).update(ctx)
    (q,) = prop.requests
    assert q.scenario is sc and q.estimate is ctx.estimate and q.t0_s == ctx.t0_s
    assert q.observations == tuple(ctx.observations) and q.memory is None
    np.testing.assert_array_equal(q.observer_state, ctx.observer_state)
    np.testing.assert_array_equal(q.node, ctx.estimate.state[None])


def test_a_strategy_cannot_call_past_its_budget(scene):
    from trace_forecast.errors import BudgetExceeded
    from trace_forecast.reasoning.base import Strategy

    sc, wm = scene

    class Greedy(Strategy):
        """Asks once more than allowed (a strategy author's mistake the base must stop)."""

        name = "greedy"

        def _forecast(self, ctx):
            for i in range(self.max_calls(ctx.scenario) + 1):
                self._propose(
                    ctx,
                    node=self.initial_state(ctx),
                    k=1,
                    horizon_steps=30,
                    strategy="cot",
                    round_index=i,
                )
            return np.empty((0, 31, 4)), None

    prop = Straight()
    with pytest.raises(
        BudgetExceeded, match=r"^greedy: generator call budget of 5 per update is spent$"
    ):
        Greedy(wm, prop).update(ctx_at(sc))
    assert len(prop.requests) == 5
    with pytest.raises(
        ValueError, match="strategy 'greedy' needs a proposer; pass one to make_strategy"
    ):
        Greedy(wm, None).update(ctx_at(sc))


def test_the_base_checks_and_shapes_what_a_strategy_returns(scene):
    from trace_forecast.reasoning.base import Strategy

    sc, wm = scene

    class Given(Strategy):
        name = "given"

        def __init__(self, world, cands):
            super().__init__(world)
            self.cands = cands

        def _forecast(self, ctx):
            return self.cands, None  # no verdict: the base asks F

    bad = (
        Straight()
        .propose(
            type(
                "R",
                (),
                {
                    "node": ctx_at(sc).estimate.state[None],
                    "horizon_steps": 30,
                    "k": 2,
                    "scenario": sc,
                },
            )()
        )
        .trajectories
    )
    bad[1, 1:, 3] = 99.0  # over the speed limit
    r = Given(wm, bad).update(ctx_at(sc))
    assert r.feasible.tolist() == [True, False] and r.feasible.dtype == bool
    assert (r.generated, r.generator_valid, r.calls, r.rationale) == (0, 0, 0, "")
    e = Given(wm, np.empty((0, 5, 4))).update(ctx_at(sc))
    assert (
        e.hypotheses.shape == (0, 31, 4) and e.feasible.shape == (0,) and e.feasible.dtype == bool
    )


# =================================================================================================
# Survivors of the final-tree mutation run of reasoning/ (issue 9), one test per rule. The scenes
# below are the road map again with other budgets; the generators and critics are small scripted
# stand-ins whose answers the real world model judges.
# =================================================================================================
@functools.cache
def _scene(n_out: int, max_calls: int):
    spec = base_spec("road")
    spec["evaluation"] = {"epsilon_m": 2.0, "n_hypotheses": n_out, "max_calls": max_calls}
    sc = make(spec)
    return sc, WorldModel(sc)


def _ctx(sc, xy=(100.0, 100.0), t0_s=0.0, heading=0.0, speed=5.0, observations=None, seed=0):
    return context(
        sc, xy, t0_s, observations, heading=heading, speed=speed,
        sigma_h=SIGMA_H_RAD, sigma_v=SIGMA_V_MPS, seed=seed,
    )  # fmt: skip


def _path(start, kappas_1pm, sc) -> np.ndarray:
    """The kinematic model's trajectory ``(len(kappas) + 1, 4)`` from ``start`` at constant speed
    with the given curvature per step."""
    u = np.zeros((1, len(kappas_1pm), 2))
    u[0, :, 1] = kappas_1pm
    return rollout(np.asarray(start, float)[None], u, sc.dt_s, sc.limits)[0]


def curve(kappa_1pm):
    return lambda start, steps, sc: _path(start, np.full(steps, kappa_1pm), sc)


def clothoid(k0_1pm, k1_1pm):
    """Curvature changing linearly over the call's steps: no two consecutive controls alike."""
    return lambda start, steps, sc: _path(start, np.linspace(k0_1pm, k1_1pm, steps), sc)


def speeding(kappa_1pm):
    """The arc with its speed column above the limit: F rejects it (positions are the arc's)."""

    def make_it(start, steps, sc):
        p = _path(start, np.full(steps, kappa_1pm), sc)
        p[1:, 3] = 1.5 * sc.limits.max_speed_mps
        return p

    return make_it


class Answers:
    """Per call, the first ``k`` of fixed answer makers continued from ``node[-1]``; records the
    requests (a test may swap ``makers`` between updates)."""

    name = "answers"

    def __init__(self, *makers, latency_s=0.0):
        self.makers, self.latency_s = makers, latency_s
        self.requests = []

    def propose(self, req):
        self.requests.append(req)
        start = np.asarray(req.node, float)[-1]
        out = [f(start, req.horizon_steps, req.scenario) for f in self.makers][: req.k]
        traj = np.stack(out) if out else np.empty((0, req.horizon_steps + 1, 4))
        return Proposal(traj, "r", Usage(1, 1, 1, self.latency_s), self.name)


class KwCritic:
    """A critic that takes ``draws`` and ``temperature`` (like the trained one): ``k`` arcs per
    parent and draw from the parent's start; records what each call asked."""

    def __init__(self, k=2):
        self.per = k  # not `k`: make_strategy would size the companion by it
        self.calls = []

    def counterfactuals(self, scenario, parents, t0_s, observations=(), draws=1, temperature=1.0):
        p = np.asarray(parents, float)
        self.calls.append(
            {"n": len(p), "T": p.shape[1], "draws": draws, "temperature": temperature}
        )
        m = self.per * int(draws)
        kap = np.linspace(-0.1, 0.1, m)
        out = [[_path(par[0], np.full(len(par) - 1, c), scenario) for c in kap] for par in p]
        return np.asarray(out).reshape(len(p), m, p.shape[1], 4)


class ProtocolCritic:
    """Only the Critic protocol's signature (no draws keyword): ``k`` arcs per parent row."""

    def __init__(self, k=2):
        self.k = k
        self.inputs = []

    def counterfactuals(self, scenario, parents, t0_s, observations):
        p = np.asarray(parents, float)
        self.inputs.append((p.copy(), t0_s, tuple(observations)))
        kap = np.linspace(-0.1, 0.1, self.k)
        return np.asarray(
            [[_path(par[0], np.full(len(par) - 1, c), scenario) for c in kap] for par in p]
        )


TREE = {"explore": 0, "tree": 0, "retime": 0, "root_full": False, "companion": None}


# --- the plan at its edges ------------------------------------------------------------------------
def test_calls_per_level_with_at_most_one_call_or_level():
    assert calls_per_level(1, 3) == [1, 0, 0]
    assert calls_per_level(0, 3) == [0, 0, 0]
    assert calls_per_level(1, 2) == [1, 0]
    assert calls_per_level(2, 2) == [1, 1]
    assert calls_per_level(3, 1) == [3] and calls_per_level(0, 1) == [0]


def test_plan_k_is_at_least_two_and_divides_by_at_least_one_call():
    sc2, wm2 = _scene(N_OUT, 2)
    assert make_strategy("tot", world=wm2, proposer=object(), depth=2).plan(sc2)[1:] == ([1, 1], 8)
    sc9, wm9 = _scene(N_OUT, 9)
    assert make_strategy("tot", world=wm9, proposer=object(), depth=2).plan(sc9)[1:] == ([1, 8], 2)
    sc1, wm1 = _scene(N_OUT, 1)
    assert make_strategy("tot", world=wm1, proposer=object()).plan(sc1)[1:] == ([1, 0, 0], 8)


# --- ToT's tree where levels are empty or infeasible ----------------------------------------------
def test_tot_with_one_call_has_no_full_horizon_candidate():
    sc, wm = _scene(N_OUT, 1)
    prop = Answers(curve(0.0), curve(0.05), speeding(0.0))
    r = make_strategy("tot", world=wm, proposer=prop).update(_ctx(sc))
    assert r.calls == 1 and len(prop.requests) == 1
    assert (r.generated, r.rejected) == (3, 1)  # the root's three first segments, checked once
    assert r.hypotheses.shape == (0, sc.n_steps + 1, 4) and r.feasible.dtype == bool


def test_tot_stops_where_a_level_has_no_children():
    sc, wm = _scene(N_OUT, 5)
    prop = Answers()  # answers nothing
    r = make_strategy("tot", world=wm, proposer=prop).update(_ctx(sc))
    assert r.calls == 1 and r.generated == 0 and len(r.hypotheses) == 0


def test_tot_goes_on_from_infeasible_nodes_when_nothing_is_feasible():
    sc, wm = _scene(N_OUT, 5)
    prop = Answers(speeding(0.0), speeding(0.05))
    ctx = _ctx(sc)
    r = make_strategy("tot", world=wm, proposer=prop).update(ctx)
    assert r.calls == 5 and r.generator_valid == 0
    deeper = [q for q in prop.requests if q.round_index > 0]
    assert deeper and not any(wm.check(q.node[None], ctx.t0_s).feasible[0] for q in deeper)


def test_tot_spends_each_levels_calls_where_nodes_are_plenty():
    sc, wm = _scene(N_OUT, 7)
    prop = Answers(*(curve(c) for c in (-0.06, -0.03, 0.0, 0.03, 0.06)))
    make_strategy("tot", world=wm, proposer=prop, k=5).update(_ctx(sc))
    assert [q.round_index for q in prop.requests] == [0, 1, 1, 1, 2, 2, 2]  # the plan 1, 3, 3


def test_tot_carries_spare_calls_over_several_levels():
    # One feasible answer per call: levels 1 and 2 have one node each, so their spare calls
    # (1, then 1 + 1) all reach the last level, which re-expands its node with them.
    sc, wm = _scene(N_OUT, 7)
    prop = Answers(speeding(0.0), curve(0.0))
    r = make_strategy("tot", world=wm, proposer=prop, depth=4).update(_ctx(sc))
    assert [q.round_index for q in prop.requests] == [0, 1, 2, 3, 3, 3, 3]
    assert r.calls == 7


# --- TRACE's root call ------------------------------------------------------------------------------
def test_trace_root_call_asks_root_k_whole_horizon_answers():
    sc, wm = _scene(64, 5)
    from trace_forecast.propose.budget import max_k_under_cap

    for root_k, want in ((3, 3), (None, min(64, max_k_under_cap(sc.n_steps + 1)))):
        prop = Answers(curve(0.0))
        t = make_strategy(
            "trace-nocritic", world=wm, proposer=prop, explore=0, tree=0, retime=0, root_k=root_k
        )
        t.update(_ctx(sc))
        first, *rest = prop.requests
        assert (first.k, first.horizon_steps) == (want, sc.n_steps)
        k = t.plan(sc)[2]
        assert rest and all(q.k == k and q.horizon_steps == 10 for q in rest)
    prop = Answers(curve(0.0))
    make_strategy("trace-nocritic", world=wm, proposer=prop, **TREE, root_k=3).update(_ctx(sc))
    assert {(q.k, q.horizon_steps) for q in prop.requests} == {
        (make_strategy("tot", world=wm, proposer=prop).plan(sc)[2], 10)
    }


def test_trace_root_answers_are_kept_whole_counted_and_lead_the_output():
    # One call: the root's whole-horizon answers are the only candidates. Three of them agree
    # (within 1 cm); the output opens with that best-supported one (lead: 1 of N = 8).
    sc, wm = _scene(N_OUT, 1)
    makers = [curve(-0.05), curve(0.05), curve(0.0), curve(1e-6), curve(2e-6), speeding(0.0)]

    def only_the_root(lead_max):
        return make_strategy(
            "trace-nocritic", world=wm, proposer=Answers(*makers), explore=0, tree=0, retime=0,
            lead_max=lead_max,
        )  # fmt: skip

    r = only_the_root(0).update(_ctx(sc))
    assert r.calls == 1 and r.extra["root_full"] == 6
    assert (r.generated, r.rejected) == (12, 2)  # whole answers, then their first segments
    assert r.feasible.tolist() == [True] * 5  # the whole answers F accepts, nothing else
    lead = only_the_root(1 / N_OUT).update(_ctx(sc))
    assert lead.extra["lead"] == 1
    want = _path(_ctx(sc).estimate.state, np.zeros(sc.n_steps), sc)
    assert max_waypoint_distance(lead.hypotheses[:1], want[None])[0, 0] < 0.01
    assert max_waypoint_distance(r.hypotheses[:1], want[None])[0, 0] > 1.0  # not without it


# --- TRACE's critic slot ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("draws", "draws_inner", "temperature"), [(3, 2, 0.5), (2, 2, 1.0), (1, 1, 2.0)]
)
def test_trace_asks_the_critic_for_its_draws_and_temperature(draws, draws_inner, temperature):
    sc, wm = _scene(N_OUT, 5)
    critic = KwCritic(k=2)
    prop = Answers(speeding(0.0), curve(0.0), curve(0.05))
    t = make_strategy(
        "trace",
        world=wm,
        proposer=prop,
        critic=critic,
        draws=draws,
        draws_inner=draws_inner,
        temperature=temperature,
        **TREE,
    )
    r = t.update(_ctx(sc))
    lengths = [11, 21, 31]  # the levels' partial trajectories, then the whole horizon
    assert [c["T"] for c in critic.calls] == lengths
    assert [c["draws"] for c in critic.calls] == [draws_inner, draws_inner, draws]
    assert {c["temperature"] for c in critic.calls} == {temperature}
    assert r.extra["cf_generated"] == sum(c["n"] * c["draws"] * 2 for c in critic.calls)


def test_trace_asks_the_critic_as_trained_by_default():
    sc, wm = _scene(N_OUT, 5)
    critic = KwCritic(k=2)
    prop = Answers(speeding(0.0), curve(0.0), curve(0.05))
    make_strategy("trace", world=wm, proposer=prop, critic=critic, **TREE).update(_ctx(sc))
    assert len(critic.calls) == 3
    assert all(c["draws"] == 1 and c["temperature"] == 1.0 for c in critic.calls)


@pytest.mark.parametrize("companion", [False, True])
def test_trace_repeats_parents_for_a_critic_without_draws(companion):
    # A critic of the bare protocol gets each parent `draws` times in a row (its rows may be
    # seeded apart), and its answers are regrouped per parent beside the companion's.
    from trace_forecast.critic.randcf import RandomCounterfactuals

    sc, wm = _scene(N_OUT, 5)
    critic = ProtocolCritic(k=2)
    prop = Answers(speeding(0.0), curve(0.0), curve(0.05))
    extra = {"companion": RandomCounterfactuals(k=3)} if companion else {}
    t = make_strategy(
        "trace",
        world=wm,
        proposer=prop,
        critic=critic,
        draws=2,
        draws_inner=2,
        **dict(TREE, **extra),
    )
    ctx = _ctx(sc)
    r = t.update(ctx)
    assert [p.shape[1] for p, _, _ in critic.inputs] == [11, 21, 31]
    per_row = 2 + (3 if companion else 0)  # critic K, then the companion's K per draw
    n_parents = 0
    for p, t0_s, obs in critic.inputs:
        assert len(p) % 2 == 0
        np.testing.assert_array_equal(p[0::2], p[1::2])
        assert t0_s == ctx.t0_s and obs == tuple(ctx.observations)
        n_parents += len(p) // 2
    assert r.extra["cf_generated"] == n_parents * 2 * per_row


def test_trace_critic_with_no_counterfactuals():
    sc, wm = _scene(N_OUT, 5)
    critic = KwCritic(k=0)
    prop = Answers(speeding(0.0), curve(0.0), curve(0.05))
    r = make_strategy("trace", world=wm, proposer=prop, critic=critic, **TREE).update(_ctx(sc))
    assert len(critic.calls) == 3 and r.extra["cf_generated"] == r.extra["cf_accepted"] == 0
    assert r.generated == r.calls * 3  # only the children: three answers per call


def test_trace_critic_sees_a_level_of_one_child():
    sc, wm = _scene(N_OUT, 3)
    critic = KwCritic(k=2)
    prop = Answers(curve(0.0))
    r = make_strategy("trace", world=wm, proposer=prop, critic=critic, k=1, **TREE).update(_ctx(sc))
    assert r.calls == 3 and [c["n"] for c in critic.calls] == [1, 1, 1]


class RepairCritic:
    """One counterfactual per parent: the parent with its start speed held (so the speeding arc
    becomes the arc itself: feasible, on top of its infeasible parent)."""

    def __init__(self):
        self.seen = []

    def counterfactuals(self, scenario, parents, t0_s, observations):
        p = np.asarray(parents, float)
        fixed = p.copy()
        fixed[:, 1:, 3] = p[:, :1, 3]
        self.seen.append((p, fixed))
        return fixed[:, None]


def test_trace_edge_cases_are_judged_against_feasible_children_only():
    sc, wm = _scene(N_OUT, 5)
    critic = RepairCritic()
    prop = Answers(speeding(0.08), curve(0.0))
    ctx = _ctx(sc)
    r = make_strategy("trace", world=wm, proposer=prop, critic=critic, **TREE).update(ctx)
    eps = float(sc.spec.evaluation.epsilon_m)
    edges = near_bad = 0
    for parents, cf in critic.seen:
        pf = wm.check(parents, ctx.t0_s).feasible
        ok = cf[wm.check(cf, ctx.t0_s).feasible]
        if len(ok):
            far = max_waypoint_distance(ok, parents[pf]) > eps if pf.any() else None
            edges += int(far.all(axis=1).sum()) if far is not None else len(ok)
            near_bad += int((max_waypoint_distance(ok, parents[~pf]) < 1e-9).any(axis=1).sum())
    assert near_bad > 0  # repaired speeding arcs: on an infeasible child, far from feasible ones
    assert r.extra["edge_cases"] == edges > 0


@pytest.mark.parametrize("draws", [(0, 1), (1, 0)])
def test_trace_refuses_fewer_than_one_draw(draws):
    _sc, wm = _scene(N_OUT, 5)
    with pytest.raises(ValueError, match=r"^draws must be >= 1, got \d, \d$"):
        make_strategy(
            "trace",
            world=wm,
            proposer=object(),
            critic=KwCritic(),
            draws=draws[0],
            draws_inner=draws[1],
        )


@pytest.mark.parametrize("span", [0.0, -2.0, float("nan")])
def test_trace_refuses_a_tree_span_that_is_not_positive(span):
    _sc, wm = _scene(N_OUT, 5)
    with pytest.raises(ValueError, match=r"^tree_span must be > 0 \[σ\] or None"):
        make_strategy("trace-nocritic", world=wm, proposer=object(), tree_span=span)
    # The smallest positive span is taken (the refusal is not of every span)
    t = make_strategy("trace-nocritic", world=wm, proposer=object(), tree_span=1e-9)
    assert t.tree_span == 1e-9


# --- TRACE's seeds ----------------------------------------------------------------------------------
def _first_update(sc, wm, makers, t0_s):
    prop = Answers(*makers)
    t = make_strategy("trace-nocritic", world=wm, proposer=prop, **TREE)
    r1 = t.update(_ctx(sc, t0_s=t0_s))
    return t, prop, r1.hypotheses[r1.feasible]


@pytest.mark.parametrize(("t1_s", "t2_s"), [(1.0, 2.0), (1.0, 1.0)])
def test_seeds_fly_the_remaining_controls_then_hold_the_last(t1_s, t2_s):
    # Curvature changes every step, so which controls remain (from step (t2 - t1) / dt on) and
    # which one is held shows in the seeds' own controls. The new estimate sits 50 m from the
    # map's east edge: a seed longer than the horizon would leave it.
    sc, wm = _scene(N_OUT, 5)
    makers = (clothoid(-0.02, 0.02), clothoid(0.03, -0.01), clothoid(0.0, 0.02))
    t, prop, prev = _first_update(sc, wm, makers, t1_s)
    prop.makers = (speeding(0.0), speeding(0.05))  # from now on: the feasible outputs are seeds
    old = (Observation(t1_s, (100.0, 100.0), 0.5),)  # nothing new contradicts a branch
    r2 = t.update(_ctx(sc, xy=(150.0, 60.0), t0_s=t2_s, observations=old))
    seeds = r2.hypotheses[r2.feasible]
    assert len(prev) > 1 and len(seeds) == len(prev) == r2.extra["seeds"]
    np.testing.assert_allclose(
        seeds[:, 0], np.broadcast_to([150.0, 60.0, 0.0, 5.0], (len(seeds), 4))
    )
    j = round((t2_s - t1_s) / sc.dt_s)
    u = invert(prev, sc.dt_s)[:, j:]
    want = np.concatenate([u, np.repeat(u[:, -1:], j, axis=1)], axis=1)
    got = invert(seeds, sc.dt_s)
    gap = np.abs(got[:, None] - want[None]).max(axis=(2, 3))
    assert (gap.min(axis=1) < 1e-6).all() and (gap.min(axis=0) < 1e-6).all()


def test_a_single_survivor_is_a_seed():
    sc, wm = _scene(N_OUT, 3)  # one call per level: one feasible leaf
    t, _prop, prev = _first_update(sc, wm, (speeding(0.0), curve(0.0)), 0.0)
    assert len(prev) == 1
    old = (Observation(0.0, (100.0, 100.0), 0.5),)
    r2 = t.update(_ctx(sc, xy=(100.0, 60.0), t0_s=1.0, observations=old))
    assert (r2.extra["pruned"], r2.extra["seeds"]) == (0, 1)


def test_no_seed_at_all_once_the_horizon_has_passed():
    sc, wm = _scene(N_OUT, 5)
    t, _prop, prev = _first_update(sc, wm, (curve(0.0), curve(0.05)), 0.0)
    assert len(prev)
    ctx = _ctx(sc, xy=(100.0, 60.0), t0_s=sc.n_steps * sc.dt_s)
    r = t.update(ctx)
    assert r.extra["seeds"] == 0 and len(r.hypotheses)
    np.testing.assert_allclose(
        r.hypotheses[:, 0], np.broadcast_to(ctx.estimate.state, (len(r.hypotheses), 4))
    )


# --- TRACE's exploration ------------------------------------------------------------------------------
def _explore_one(explore, sigma=(0.03, 1.0), makers=None, seed=0):
    """TRACE around a single feasible candidate (one call, one straight answer), N large enough to
    output every candidate."""
    sc, wm = _scene(512, 1)
    prop = Answers(*(makers or (curve(0.0),)))
    t = make_strategy(
        "trace-nocritic",
        world=wm,
        proposer=prop,
        depth=1,
        k=1,
        root_full=False,
        explore=explore,
        explore_sigma=sigma,
        tree=0,
        retime=0,
    )
    ctx = _ctx(sc, seed=seed)
    return sc, wm, ctx, t.update(ctx)


def test_exploration_samples_span_from_a_nudge_to_far_and_are_counted():
    from trace_forecast.critic.randcf import displacement_m

    sc, wm, ctx, r = _explore_one(40, sigma=(0.001, 1.0))
    base = _path(ctx.estimate.state, np.zeros(sc.n_steps), sc)
    np.testing.assert_allclose(r.hypotheses[0], base, atol=1e-9)  # the one generator answer
    ex = r.hypotheses[1:]
    assert r.extra["explore_checked"] == 40 and r.extra["explored"] == len(ex) > 0
    assert (r.generated, r.rejected) == (41, 40 - len(ex))
    assert wm.check(ex, ctx.t0_s).feasible.all()
    np.testing.assert_allclose(ex[:, 0], np.broadcast_to(base[0], (len(ex), 4)))
    d = displacement_m(base[None], ex[None])[0]
    assert d.min() < 0.5 and d.max() > 5.0  # σ from 0.001 to 1: a nudge and far


def test_exploration_sigma_means_the_random_slots_sigma():
    # σ fixed at 0.05: the samples' mean displacement is the random slot's at σ = 0.05 (other
    # draws: within sampling error), half of what σ = 0.1 would give.
    from trace_forecast.critic.randcf import RandomCounterfactuals, displacement_m

    sc, _wm, _c, r = _explore_one(300, sigma=(0.05, 0.05))
    base = r.hypotheses[:1]
    mine = displacement_m(base, r.hypotheses[None, 1:]).mean()
    slot = RandomCounterfactuals(k=300, sigma=0.05).counterfactuals(sc, base, 3.0)
    ratio = mine / displacement_m(base, slot).mean()
    assert 0.75 < ratio < 1.4


def test_exploration_is_deterministic_given_the_seed():
    a, b = _explore_one(40, seed=3)[3], _explore_one(40, seed=3)[3]
    np.testing.assert_array_equal(a.hypotheses, b.hypotheses)
    assert not np.array_equal(a.hypotheses, _explore_one(40, seed=4)[3].hypotheses)


def test_exploration_of_one_sample_none_and_without_a_feasible_base():
    assert _explore_one(1)[3].extra["explore_checked"] == 1
    r0 = _explore_one(0)[3]
    assert len(r0.hypotheses) == 1 and r0.generated == 1 and "explored" not in r0.extra
    _sc, _wm, _ctx1, bad = _explore_one(16, makers=(speeding(0.0),))
    assert not bad.feasible.any() and bad.generated == 1 and bad.extra.get("explored", 0) == 0


def _tree_one(tree, fan=3, levels=3, seed=0, makers=None, frontier=16, **kw):
    sc, wm = _scene(4096, 1)
    t = make_strategy(
        "trace-nocritic", world=wm, proposer=Answers(*(makers or (curve(0.0),))), depth=1, k=1,
        root_full=False,
        retime=0, lead_fan=(1, 1), tree=tree, tree_levels=levels, tree_fan=fan,
        tree_frontier=frontier, **kw,
    )  # fmt: skip
    ctx = _ctx(sc, xy=(160.0, 100.0), seed=seed)  # 40 m from the map's edge: some leaves leave it
    return ctx, t.update(ctx)


def test_tree_exploration_grows_from_the_start_fan_and_is_counted():
    from trace_forecast.reasoning._model_based import start_fan

    ctx, r = _tree_one(300)
    _ctx0, r0 = _tree_one(0)
    assert "tree_checked" not in r0.extra and len(r0.hypotheses) == 1
    ex = r.extra
    assert ex["tree_checked"] == 300 and 0 < ex["tree_rejected"] < 300
    assert (r.generated, r.rejected) == (r0.generated + 300, r0.rejected + ex["tree_rejected"])
    assert len(r.hypotheses) == 1 + ex["tree_explored"] and ex["tree_explored"] > 0
    leaves = r.hypotheses[1:]
    assert r.feasible.all() and leaves.shape[1] == ctx.scenario.n_steps + 1
    # The fan spans the observation gate by default: every start the observations allow
    gate = float(ctx.scenario.spec.observation.gate_sigmas)
    assert gate != 2.0  # else the span below could not tell the gate from the 2 σ fan
    fan = start_fan(ctx, 3, 3, gate)
    starts = np.unique(leaves[:, 0], axis=0)
    assert len(starts) > 1 and all(np.isclose(fan, s).all(1).any() for s in starts)
    narrow = start_fan(ctx, 3, 3, 2.0)
    assert not all(np.isclose(narrow, s).all(1).any() for s in starts)
    _c, r2s = _tree_one(300, tree_span=2.0)
    starts2 = np.unique(r2s.hypotheses[1:, 0], axis=0)
    assert len(starts2) > 1 and all(np.isclose(narrow, s).all(1).any() for s in starts2)
    # Its own random stream: the same leaves whatever the other explorations draw
    _c, r2 = _tree_one(300)
    np.testing.assert_array_equal(r2.hypotheses, r.hypotheses)
    _c, r3 = _tree_one(300, seed=1)
    assert not np.array_equal(r3.hypotheses[1:], leaves)
    _c, r1 = _tree_one(300, fan=1)
    np.testing.assert_allclose(
        r1.hypotheses[:, 0], np.broadcast_to(fan[4], (len(r1.hypotheses), 4))
    )
    # One sample is a tree (one per level); the frontier option reaches the tree
    assert _tree_one(1)[1].extra["tree_checked"] == 3
    _c, one = _tree_one(300, frontier=1)
    cut = round(2 * ctx.scenario.n_steps / 3) + 1
    assert len(np.unique(one.hypotheses[1:, :cut], axis=0)) == 1 < len(one.hypotheses) - 1
    # Where nothing proposed is feasible, the tree still explores
    _c, bad = _tree_one(300, makers=(speeding(0.0),))
    assert (~bad.feasible).sum() == 1  # the answer; feasible outputs come first
    assert bad.extra["tree_explored"] == bad.feasible.sum() > 0


def test_feasible_is_the_world_models_fast_path_with_checks_verdicts():
    sc, wm = _scene(8, 1)
    t = make_strategy("tot", world=wm, proposer=Answers(curve(0.0)))
    rng = np.random.default_rng(0)
    x0 = np.column_stack([rng.uniform(0, 220, 300), rng.uniform(0, 220, 300)])
    x0 = np.column_stack([x0, rng.uniform(-3, 3, 300), rng.uniform(0, 15, 300)])
    u = np.stack([rng.uniform(-3, 3, (300, 12)), rng.uniform(-0.2, 0.2, (300, 12))], -1)
    batch = rollout(x0, u, sc.dt_s, sc.limits)
    want = wm.check(batch, 0.0).feasible
    assert 0 < want.sum() < 300
    calls = []
    real = wm.feasible_mask
    wm.feasible_mask = lambda *a, **k: calls.append(1) or real(*a, **k)
    np.testing.assert_array_equal(t.feasible(batch, 0.0), want)
    assert calls == [1]
    assert t.feasible(batch[:0], 0.0).shape == (0,)

    class CheckOnly:  # a world model without the fast path
        def check(self, b, t0_s, observations=None):
            return wm.check(b, t0_s, observations=observations)

    t2 = make_strategy("tot", world=CheckOnly(), proposer=Answers(curve(0.0)))
    np.testing.assert_array_equal(t2.feasible(batch, 0.0), want)


# --- the base: counts, times, types -----------------------------------------------------------------
def test_latency_and_times_add_up_over_calls():
    sc, wm = _scene(N_OUT, 5)
    before = time.perf_counter()
    r = make_strategy("giot", world=wm, proposer=Answers(curve(0.0), latency_s=0.25)).update(
        _ctx(sc)
    )
    elapsed = time.perf_counter() - before
    assert r.calls == 5 and r.generator_latency_s == pytest.approx(1.25)  # summed over calls
    assert 0.0 < r.wall_s <= elapsed
    free = make_strategy("giot", world=wm, proposer=Answers(curve(0.0))).update(_ctx(sc))
    assert free.generator_latency_s == 0.0 and free.own_s == free.wall_s > 0.0


def test_flags_and_requests_are_typed_whatever_the_caller_passed():
    from trace_forecast.reasoning.base import Strategy
    from trace_forecast.reasoning.selection import select_n

    sc, wm = _scene(N_OUT, 5)
    straight = _path(_ctx(sc).estimate.state, np.zeros(sc.n_steps), sc)
    north = np.array([0.0, 1.0, 0.0, 0.0])
    cands = np.stack([straight, straight + 5 * north, straight + 9 * north])

    class Given(Strategy):
        name = "given"

        def _forecast(self, ctx):
            return cands, np.array([0, 1, 0])  # 0/1 flags, not bools

    r = Given(wm).update(_ctx(sc))
    assert r.feasible.dtype == bool and r.feasible.tolist() == [True, False, False]
    assert select_n(cands, [0, 1, 1], 2).tolist() == [1, 2]  # the flagged ones, not all
    prop = Answers(curve(0.0))
    ctx = _ctx(sc)
    ctx = UpdateContext(ctx.scenario, ctx.estimate, [0, 0, 0, 0], ctx.observations, 1)
    make_strategy("cot", world=wm, proposer=prop).update(ctx)
    assert prop.requests[0].observer_state.dtype == float


def test_extend_gives_float_trajectories_and_takes_an_empty_answer():
    prefix = np.arange(12).reshape(3, 4)  # integers
    kids = np.stack([np.vstack([prefix[-1], prefix[-1] + 1, prefix[-1] + 2])])
    out = extend(prefix, kids, 2)
    assert out.dtype == float and out.shape == (1, 5, 4)
    assert extend(prefix, [], 2).shape == (0, 5, 4)


# --- the registry -------------------------------------------------------------------------------------
def test_registry_messages_name_where_and_every_method():
    import re

    from trace_forecast.errors import InputError
    from trace_forecast.reasoning import registry

    names = re.escape(", ".join(registry.all_methods()))
    with pytest.raises(
        InputError, match=rf"^method: unknown method 'nope'; choose one of {names}$"
    ):
        make_strategy("nope", world=None)
    for check in (registry.check_method, registry.strategy_spec):
        with pytest.raises(InputError, match=r"^--method: unknown method 'nope'"):
            check("nope")
    with pytest.raises(
        ValueError, match=r"critic\(\)\); use 'trace-nocritic' to run the ablation explicitly$"
    ):
        make_strategy("trace", world=None, proposer=object())


def test_registry_fills_the_slots_by_the_spec():
    _sc, wm = _scene(N_OUT, 5)

    class Sized:
        k = 3

        def counterfactuals(self, scenario, parents, t0_s, observations):
            raise AssertionError("not called here")

    t = make_strategy("trace-nocritic", world=wm, proposer=object(), critic=Sized())
    assert t.critic is None and t.name == "trace-nocritic"  # the ablation drops a critic given
    assert make_strategy("trace", world=wm, proposer=object(), critic=Sized()).companion.k == 3
    assert make_strategy("trace-randcf", world=wm, proposer=object()).critic.k == 8


# --- selection ----------------------------------------------------------------------------------------
def _lines(offsets_m, T=5):
    """Parallel straight lines ``(M, T, 4)`` at the given lateral offsets [m]."""
    x = np.arange(T, dtype=float)
    return np.stack([np.stack([x, 0 * x + o, 0 * x, 0 * x + 1], axis=1) for o in offsets_m])


def test_farthest_point_of_everything_is_the_input_order():
    from trace_forecast.reasoning.selection import farthest_point

    traj = _lines([0.0, 1.0, 10.0, 3.0])
    assert farthest_point(traj, 4).tolist() == [0, 1, 2, 3]  # greedy would give 0, 2, 3, 1
    assert farthest_point(traj, 0, start=np.array([2, 1])).tolist() == []


def test_select_n_lead_may_be_the_first_feasible_candidate():
    from trace_forecast.reasoning.selection import select_n

    traj = _lines([0.0, 1.0, 10.0, 3.0, 6.0])
    feas = np.array([True, True, True, True, False])
    # The lead [3, 0] opens the output in its order, though 0 is not the farthest from 3.
    assert select_n(traj, feas, 3, lead=np.array([3, 0])).tolist()[:2] == [3, 0]


def test_supported_cover_edges():
    from trace_forecast.reasoning.selection import supported_cover

    traj = _lines([0.0, 1.0, 5.0])
    for n_max in (0, -1):
        none = supported_cover(traj, 1.0, n_max)
        assert len(none) == 0 and traj[none].shape == (0, 5, 4)  # indices, usable as such
    assert supported_cover(traj[:1], 1.0, 3).tolist() == [0]
    assert supported_cover(traj[:0], 1.0, 3).tolist() == []
    assert supported_cover(traj, 1.0, 1).tolist() == [0]
    # Exactly 1 m apart is within a radius of 1 m: 0 and 1 support each other, then 5 is left.
    assert supported_cover(traj, 1.0, 5).tolist() == [0, 2]
    assert supported_cover(traj, 0.999, 5).tolist() == [0, 1, 2]


def test_supported_cover_remembers_every_taken_members_cover():
    from trace_forecast.reasoning.selection import supported_cover

    # 0 covers ±0.4 (support 3, taken first); 10..10.2 next (support 3); then ±0.4 (support 2)
    # are still covered by 0 and must not be taken.
    traj = _lines([0.0, 10.0, 10.1, 10.2, -0.4, 0.4])
    assert supported_cover(traj, 0.5, 6).tolist() == [0, 1]


# --- the model-based baselines' sampling ---------------------------------------------------------------
def test_uniform_controls_fill_the_limits_and_start_speeds_spread_by_sigma(monkeypatch):
    from trace_forecast.reasoning import uniform

    sc, wm = _scene(64, 5)
    lim = sc.limits
    seen = {}
    real = uniform.rollout

    def spy(initial, controls, dt_s, limits):
        seen["s"], seen["u"] = np.array(initial), np.array(controls)
        return real(initial, controls, dt_s, limits)

    monkeypatch.setattr(uniform, "rollout", spy)
    make_strategy("uniform", world=wm, oversample=16).update(_ctx(sc, speed=7.0))
    a, k = seen["u"][..., 0].ravel(), seen["u"][..., 1].ravel()  # 1024 x 30 controls
    m = len(seen["s"])
    assert m == 64 * 16
    span_a = lim.max_accel_mps2 + lim.max_decel_mps2
    assert a.min() >= -lim.max_decel_mps2 and a.max() <= lim.max_accel_mps2
    assert (
        a.min() < -lim.max_decel_mps2 + 0.02 * span_a
        and a.max() > lim.max_accel_mps2 - 0.02 * span_a
    )
    assert abs(np.mean(a > 0.5 * (lim.max_accel_mps2 - lim.max_decel_mps2)) - 0.5) < 0.05
    assert abs(np.corrcoef(a, seen["u"][..., 1].ravel())[0, 1]) < 0.1  # drawn independently
    kmax = lim.max_curvature_1pm
    assert np.abs(k).max() <= kmax and np.abs(k).max() > 0.98 * kmax
    assert abs(np.mean(k > 0) - 0.5) < 0.05 and abs(np.mean(np.abs(k) < 0.5 * kmax) - 0.5) < 0.05
    v = seen["s"][:, 3] - 7.0  # start speeds: N(estimate, σ²), far from the limits here
    assert abs(v.mean()) < 5 * SIGMA_V_MPS / math.sqrt(m)
    assert abs(v.std() / SIGMA_V_MPS - 1) < 0.15
    for speed, inside in (
        (0.2, lambda s: s.min() >= lim.min_speed_mps),
        (14.8, lambda s: s.max() <= lim.max_speed_mps),
    ):
        make_strategy("uniform", world=wm).update(_ctx(sc, speed=speed))
        assert inside(seen["s"][:, 3])  # clipped to the limits at both ends


def test_ctrv_turn_rates_hold_at_low_speed():
    sc, wm = _scene(N_OUT, 5)
    t = make_strategy("ctrv", world=wm, fan_fraction=0.1)
    ctx = UpdateContext(
        sc,
        StateEstimate(0.0, np.array([100.0, 100.0, 0.0, 0.5]), 0.5, 0.05, 0.05),
        np.asarray(sc.observer.states(0.0), float),
        (Observation(0.0, (100.0, 100.0), 0.5),),
        1,
    )
    h = t.update(ctx).hypotheses
    turn = np.diff(np.unwrap(h[..., 2], axis=1), axis=1) / sc.dt_s  # yaw rate [rad/s]
    rate = 0.1 * sc.limits.max_yaw_rate_radps  # 0.4–0.6 m/s: the curvature w / v stays in limits
    np.testing.assert_allclose(np.abs(turn), rate, rtol=1e-6)


def test_trace_on_a_two_step_horizon_cuts_the_roots_answers_to_one_step():
    # One step per level: the root's whole-horizon answers are exactly one waypoint longer than
    # the first level; they are cut there like any longer answer.
    spec = base_spec("road")
    spec["horizon_s"] = 0.5
    spec["evaluation"] = {"epsilon_m": 2.0, "n_hypotheses": N_OUT, "max_calls": 3}
    sc = make(spec)
    wm = WorldModel(sc)
    prop = Answers(curve(0.0), curve(0.05))
    r = make_strategy(
        "trace-nocritic", world=wm, proposer=prop, explore=0, tree=0, retime=0, depth=2
    ).update(_ctx(sc))
    assert sc.n_steps == 2 and r.calls == 3 and r.extra["root_full"] == 2
    assert r.hypotheses.shape[1:] == (3, 4) and r.feasible.all()
    assert [(q.round_index, q.horizon_steps) for q in prop.requests] == [(0, 2), (1, 1), (1, 1)]


def test_uniform_takes_an_integer_estimate_state():
    sc, wm = _scene(N_OUT, 5)
    ctx = _ctx(sc, xy=(100.0, 100.0), speed=5.0, seed=2)
    whole = UpdateContext(
        sc,
        StateEstimate(0.0, np.array([100, 100, 0, 5]), 0.5, SIGMA_H_RAD, SIGMA_V_MPS),
        ctx.observer_state,
        ctx.observations,
        1,
        seed=2,
    )
    a = make_strategy("uniform", world=wm).update(ctx).hypotheses
    np.testing.assert_array_equal(make_strategy("uniform", world=wm).update(whole).hypotheses, a)


# --- GIoT per the paper: iterations, then the final set over the last calls ----------------------
class CappedAnswers(Answers):
    """Answers with an output-token cap (like a VLM backend) and calls that may fail (answer
    nothing); per call ``k`` arcs of distinct curvature, so each answer is told apart."""

    def __init__(self, max_output_tokens, fail=()):
        super().__init__()
        self.max_output_tokens, self.fail = max_output_tokens, set(fail)

    def propose(self, req):
        self.requests.append(req)
        sc, start = req.scenario, np.asarray(req.node, float)[-1]
        n = len(self.requests)
        if n - 1 in self.fail:
            return Proposal(np.empty((0, req.horizon_steps + 1, 4)), "", Usage(1, 1, 1, 0), "c")
        kap = 0.001 * n + 1e-4 * np.arange(req.k)
        out = np.stack([_path(start, np.full(req.horizon_steps, c), sc) for c in kap])
        return Proposal(out, "r", Usage(1, 1, 1, 0.0), "capped")


def _cap_for(k_cap, sc):
    from trace_forecast.propose.budget import max_k_under_cap

    return next(c for c in range(50, 20_000, 10) if max_k_under_cap(sc.n_steps + 1, c) == k_cap)


def test_giot_plan_divides_by_at_least_one_per_answer():
    assert giot_plan(5, 10, 1) == (5, 5)
    assert giot_plan(7, 5, 3) == (2, 3)
    assert giot_plan(7, 2, 3) == (0, 2)  # cut to what every call can hold


def test_giot_iterates_then_delivers_the_final_set_in_parts():
    # N = 7, C = 5, k_cap = 3: two iterations, then the final set as 3 + 3 + 1.
    sc, wm = _scene(7, 5)
    prop = CappedAnswers(_cap_for(3, sc), fail={1})  # the second iteration answers nothing
    r = make_strategy("giot", world=wm, proposer=prop).update(_ctx(sc))
    ex = r.extra
    assert (ex["giot_iterations"], ex["giot_final_calls"], ex["giot_k_cap"]) == (2, 3, 3)
    q = prop.requests
    assert [(x.round_index, x.k, x.final_n, x.final_given) for x in q] == [
        (0, 3, 0, 0), (1, 3, 0, 0), (2, 3, 7, 0), (3, 3, 7, 3), (4, 1, 7, 6),
    ]  # fmt: skip
    assert q[0].previous is None
    # call 1 failed: the first final call concludes from call 0's answer (3 arcs)
    assert q[1].previous.shape == (3, sc.n_steps + 1, 4) and q[1].previous.dtype == float
    np.testing.assert_array_equal(q[2].previous, q[1].previous)
    # each later final call sees the final set given so far, and the output is that set
    assert q[3].previous.shape[0] == 3 and q[4].previous.shape[0] == 6
    np.testing.assert_array_equal(q[4].previous[:3], q[3].previous)
    assert not np.allclose(q[3].previous, q[2].previous)
    assert len(r.hypotheses) == 7 and r.feasible.all()
    np.testing.assert_allclose(r.hypotheses[:6], q[4].previous)


def test_giot_with_no_answer_at_all():
    sc, wm = _scene(7, 5)
    prop = CappedAnswers(_cap_for(3, sc), fail=range(5))
    r = make_strategy("giot", world=wm, proposer=prop).update(_ctx(sc))
    assert r.hypotheses.shape == (0, sc.n_steps + 1, 4) and r.calls == 5
    assert all(x.previous is None for x in prop.requests)


def test_other_strategies_ask_without_previous_or_final_set():
    sc, wm = _scene(N_OUT, 5)
    for name in ("tot", "cot", "trace-nocritic"):
        prop = Answers(curve(0.0), curve(0.02))
        make_strategy(name, world=wm, proposer=prop).update(_ctx(sc))
        assert prop.requests
        assert all(
            q.previous is None and q.final_n == 0 and q.final_given == 0 for q in prop.requests
        )


# --- TRACE's lead fan ----------------------------------------------------------------------------
def _fanned(sc, wm, **kw):
    prop = Answers(curve(0.0), curve(0.004), curve(-0.004))
    t = make_strategy("trace-nocritic", world=wm, proposer=prop, explore=0, tree=0, retime=0, **kw)
    return t, t.update(_ctx(sc))


def test_trace_fan_edges():
    sc, wm = _scene(N_OUT, 5)
    t, r = _fanned(sc, wm, lead_fan=(1, 1))
    assert "lead_fan_checked" not in r.extra  # (1, 1): no fan, nothing checked
    assert "lead_fan_checked" not in _fanned(sc, wm, lead_fan_top=0)[1].extra
    assert _fanned(sc, wm, lead_fan=(1, 2), lead_fan_top=1)[1].extra["lead_fan_checked"] == 2
    assert _fanned(sc, wm, lead_fan=(2, 1), lead_fan_top=1)[1].extra["lead_fan_checked"] == 2
    assert _fanned(sc, wm, lead_fan=(3, 1), lead_fan_top=1)[1].extra["lead_fan_checked"] == 2
    top = r.hypotheses[:1]
    fan, owner = t._fan(_ctx(sc), top)  # (1, 1): nothing, with an empty index into top
    assert fan.shape == (0, sc.n_steps + 1, 4) and owner.shape == (0,) and owner.dtype.kind == "i"
    t.lead_fan = (3, 3)
    fan, owner = t._fan(_ctx(sc), np.concatenate([top, top]))
    assert len(fan) == len(owner) == 16 and owner.tolist() == [0] * 8 + [1] * 8


def test_thin_keeps_members_farther_than_the_radius():
    from trace_forecast.reasoning.selection import thin

    lines = _lines([0.0, 1.0, 1.5, 2.0, 3.0])
    k = thin(lines, 1.0, 10)
    assert k.tolist() == [0, 2, 4] and k.dtype.kind == "i"  # 1.0 away is not farther
    assert thin(lines, 1.0, 2).tolist() == [0, 2]  # at most n_max, in order
    assert thin(lines[::-1], 1.0, 10).tolist() == [0, 2, 4]  # the given order decides
    assert thin(lines, 1.0, 0).tolist() == [] and thin(lines[:0], 1.0, 3).tolist() == []
    assert thin(lines, 1.0, 0).dtype.kind == thin(lines[:0], 1.0, 3).dtype.kind == "i"
    assert thin(lines[:1], 1.0, 3).tolist() == [0]  # a single member is kept


def test_every_fan_member_is_counted_in_generated_and_rejected():
    sc, wm = _scene(N_OUT, 5)
    r = _fanned(sc, wm, lead_fan=(3, 3), lead_fan_top=1)[1]
    base = _fanned(sc, wm, lead_fan=(1, 1), lead_fan_top=1)[1]
    n = r.extra["lead_fan_checked"]
    assert n == 8  # 3 x 3 less the centre
    assert r.generated == base.generated + n
    assert base.rejected <= r.rejected <= base.rejected + n


def test_the_fused_farthest_point_loop_reads_x_and_y():
    # m * n >= 20 000 takes the fused loop: points on a line along x only, then along y only;
    # from member 0 the next pick is the far end of the line whichever axis it lies on.
    from trace_forecast.reasoning.selection import farthest_point

    m = 2500
    for axis in (0, 1):
        tr = np.zeros((m, 2, 4))
        tr[:, :, axis] = np.arange(m, dtype=float)[:, None]
        picks = farthest_point(tr, 10)
        assert picks[:2].tolist() == [0, m - 1] and picks.dtype.kind == "i"


def test_trace_lead_opens_with_the_fanned_forecast_then_its_fan_then_the_rest():
    # Whole-horizon answers: straight (the best supported: the tree's straight leaves agree),
    # two slight arcs and a sharp one. The fan of the straight one over ± 2 σ of the speed
    # (4 and 6 m/s) follows the lead's first member; the rest of the lead (towards the sharp arc) after.
    sc, wm = _scene(N_OUT, 5)
    prop = Answers(curve(0.0), curve(0.004), curve(-0.004), curve(0.03))
    kw = {"explore": 0, "tree": 0, "retime": 0, "lead_fan": (1, 3), "lead_fan_top": 1}
    r = make_strategy("trace-nocritic", world=wm, proposer=prop, **kw).update(_ctx(sc))
    assert r.extra["lead"] == 4 and r.extra["lead_fan_checked"] == 2
    h = r.hypotheses
    np.testing.assert_allclose(h[:3, 0, 3], [5.0, 4.0, 6.0])
    want = _path(_ctx(sc).estimate.state, np.zeros(sc.n_steps), sc)
    assert max_waypoint_distance(h[:1], want[None])[0, 0] < 0.01
    assert h[3, 0, 3] == 5.0 and h[3, -1, 1] > 110.0  # a leaf on the sharp arc's side

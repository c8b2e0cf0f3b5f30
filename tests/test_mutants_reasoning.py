"""The strategies' plans and the model-based baselines, pinned by value on the real world model.

Each test states a rule of docs/strategies.md in closed form (the tree's segment and call plan,
the cv / ctrv fans over ± 2 σ of the estimate, the uniform sampler's control ranges, the
generator requests of cot and giot) so that a changed constant or comparison fails here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trace_forecast.core import Observation, Proposal, StateEstimate, Usage
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.reasoning.base import extend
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

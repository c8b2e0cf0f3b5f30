"""ToT and TRACE against the real world model on a small synthetic scene.

The generator and the critic are scripted stubs whose answers are known: per call, three
continuations the world model must reject for three different reasons (one of them is always the
generator's *first* answer, the one farthest-point sampling starts from), and three feasible
ones (straight, gentle left, gentle right). What is feasible is decided by the real
:class:`~trace_forecast.world.WorldModel`, never by the test: the assertions compare what the
strategy did with what that world model says.

The scene: the road synthetic map (200 m square, no obstacles), the target at (100, 100) heading
east at 5 m/s, dt 0.25 s, a 7.5 s horizon in three 10-step segments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from trace_forecast.core import Observation, Proposal, StateEstimate, Usage
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.world import WorldModel
from trace_forecast.world.synthetic import base_spec, make

SPEED_MPS = 5.0
GENTLE_1PM = 0.05  # gentle turn: radius 20 m, yaw rate 0.25 rad/s (limits: 5 m, 0.6 rad/s)
SHARP_1PM = 0.1  # the critic's alternative: radius 10 m, yaw rate 0.5 rad/s (still feasible)


@pytest.fixture(scope="module")
def scene():
    spec = base_spec("road")
    spec["evaluation"] = {"epsilon_m": 2.0, "n_hypotheses": 8, "max_calls": 7}
    sc = make(spec)
    return sc, WorldModel(sc)


def arc(start: np.ndarray, kappa_1pm: float, steps: int, dt_s: float) -> np.ndarray:
    """Exact constant-speed arc from ``start`` (4,): ``(steps + 1, 4)``."""
    x, y, h, v = (float(c) for c in start)
    out = [(x, y, h, v)]
    s = v * dt_s
    for _ in range(steps):
        if abs(kappa_1pm) < 1e-12:
            x, y = x + s * math.cos(h), y + s * math.sin(h)
        else:
            h1 = h + kappa_1pm * s
            x += (math.sin(h1) - math.sin(h)) / kappa_1pm
            y += (math.cos(h) - math.cos(h1)) / kappa_1pm
            h = h1
        out.append((x, y, h, v))
    return np.array(out)


class ScriptedProposer:
    """Seven continuations of ``node[-1]``: four infeasible first (two of them for the same
    reason), then three feasible arcs."""

    name = "scripted"

    def __init__(self, max_speed_mps: float) -> None:
        self.max_speed_mps = max_speed_mps
        self.calls: list[tuple] = []  # (request, trajectories)

    def answers(self, start: np.ndarray, steps: int, dt_s: float) -> np.ndarray:
        straight = arc(start, 0.0, steps, dt_s)
        speeding = straight.copy()
        speeding[1:, 3] = 1.5 * self.max_speed_mps  # speed column above the limit
        backwards = straight.copy()
        backwards[1:, 2] += math.pi  # heading against the direction of motion
        off_map = straight.copy()
        off_map[1:, 0] += 300.0  # jumps out of the 200 m map
        again = speeding.copy()
        again[1:, 3] += 1.0  # the same failure once more: one example per distinct failure
        return np.stack(
            [
                speeding,
                again,
                backwards,
                off_map,
                straight,
                arc(start, GENTLE_1PM, steps, dt_s),
                arc(start, -GENTLE_1PM, steps, dt_s),
            ]
        )

    def propose(self, req):
        out = self.answers(np.asarray(req.node, float)[-1], req.horizon_steps, req.scenario.dt_s)
        out = out[: req.k]
        self.calls.append((req, out))
        return Proposal(out, "scripted", Usage(1, 10, 10, 0.0), self.name)


class ScriptedCritic:
    """K = 3 per parent: the parent itself, a sharper left arc from the parent's start (feasible,
    more than ε from every generator child) and the parent with its speed above the limit."""

    def __init__(self, max_speed_mps: float) -> None:
        self.max_speed_mps = max_speed_mps
        self.outputs: list[np.ndarray] = []
        self.inputs: list[tuple] = []

    def counterfactuals(self, scenario, parents, t0_s, observations):
        self.inputs.append((np.asarray(parents, float).copy(), t0_s, observations))
        p = np.asarray(parents, float)
        out = []
        for par in p:
            sharp = arc(par[0], SHARP_1PM, len(par) - 1, scenario.dt_s)
            fast = par.copy()
            fast[1:, 3] = 1.5 * self.max_speed_mps
            out.append([par.copy(), sharp, fast])
        cf = np.asarray(out)
        self.outputs.append(cf)
        return cf


def context(
    sc,
    xy=(100.0, 100.0),
    t0_s=0.0,
    observations=None,
    index=1,
    *,
    heading=0.0,
    speed=SPEED_MPS,
    sigma_h=0.05,
    sigma_v=0.2,
    seed=0,
) -> UpdateContext:
    state = np.array([xy[0], xy[1], heading, speed])
    est = StateEstimate(t0_s, state, 0.5, sigma_h, sigma_v)
    obs = observations if observations is not None else (Observation(t0_s, tuple(xy), 0.5),)
    return UpdateContext(
        scenario=sc,
        estimate=est,
        observer_state=np.asarray(sc.observer.states(t0_s), float),
        observations=tuple(obs),
        update_index=index,
        seed=seed,
    )


# The tree's mechanics alone: issue 12's additions (a whole-horizon root call, the random slot
# beside the critic, exploration and re-timing around the candidates) are switched off here, so every world-model
# check is one of the scripted answers; tests/test_trace_*.py test those additions.
TREE_ONLY = {"explore": 0, "tree": 0, "retime": 0, "root_full": False}


def build(name, sc, wm):
    prop = ScriptedProposer(sc.limits.max_speed_mps)
    critic = ScriptedCritic(sc.limits.max_speed_mps) if name == "trace" else None
    kw = dict(TREE_ONLY, companion=None) if name == "trace" else {}
    if name.startswith("trace"):
        kw.update(TREE_ONLY)
    strat = make_strategy(name, world=wm, proposer=prop, critic=critic, k=7, **kw)
    return strat, prop, critic


def max_gap_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(A, B)`` max over waypoints of the position distance [m]."""
    d = a[:, None, :, :2] - b[None, :, :, :2]
    return np.sqrt((d**2).sum(-1)).max(-1)


def extended(node: np.ndarray, kids: np.ndarray) -> np.ndarray:
    head = np.broadcast_to(node[None], (len(kids), *node.shape))
    return np.concatenate([head, kids[:, 1:]], axis=1)


def level0(prop, wm, t0_s=0.0):
    """The generator's first answer (on the root) and the world model's verdict on it."""
    req, kids = prop.calls[0]
    assert req.round_index == 0
    return kids, wm.check(kids, t0_s)


# --- the scripted answers mean what the tests assume ------------------------------------------
def test_script_is_judged_as_intended(scene):
    sc, wm = scene
    kids = ScriptedProposer(sc.limits.max_speed_mps).answers(
        np.array([100.0, 100.0, 0.0, SPEED_MPS]), 10, sc.dt_s
    )
    v = wm.check(kids, 0.0)
    assert v.feasible.tolist() == [False, False, False, False, True, True, True]
    assert len({tuple(r) for r in v.reasons[:4]}) == 3  # three distinct failures
    assert v.reasons[0] == v.reasons[1]


# --- ToT: only feasible partial trajectories are expanded ------------------------------------
@pytest.mark.parametrize("name", ["tot", "trace-nocritic", "trace"])
def test_only_feasible_nodes_are_expanded(scene, name):
    sc, wm = scene
    strat, prop, _ = build(name, sc, wm)
    ctx = context(sc)
    r = strat.update(ctx)
    _kids, v = level0(prop, wm)
    assert not v.feasible[0]  # farthest-point sampling starts from an infeasible answer
    deeper = [req for req, _ in prop.calls if req.round_index > 0]
    assert deeper
    for req in deeper:
        assert len(req.node) > 1 and wm.check(req.node[None], ctx.t0_s).feasible[0]
    # The output's feasibility flags are the world model's verdict, feasible ones first.
    np.testing.assert_array_equal(wm.check(r.hypotheses, ctx.t0_s).feasible, r.feasible)
    assert r.feasible.any() and np.all(np.diff(r.feasible.astype(int)) <= 0)


def test_generated_and_rejected_count_children_and_counterfactuals(scene):
    sc, wm = scene
    strat, prop, critic = build("trace", sc, wm)
    ctx = context(sc)
    r = strat.update(ctx)
    gen = rej = 0
    for req, kids in prop.calls:
        full = extended(np.asarray(req.node, float), kids)
        gen += len(full)
        rej += int((~wm.check(full, ctx.t0_s).feasible).sum())
    assert critic.outputs
    for cf in critic.outputs:
        flat = cf.reshape(-1, *cf.shape[2:])
        gen += len(flat)
        rej += int((~wm.check(flat, ctx.t0_s).feasible).sum())
    assert (r.generated, r.rejected) == (gen, rej)
    assert r.extra["cf_generated"] == sum(cf.shape[0] * cf.shape[1] for cf in critic.outputs)
    # Accepted counterfactuals and edge cases are summed over the levels.
    eps = float(sc.spec.evaluation.epsilon_m)
    accepted = edges = 0
    for (parents, t0, obs), cf in zip(critic.inputs, critic.outputs, strict=True):
        assert t0 == ctx.t0_s and tuple(obs) == tuple(ctx.observations)
        flat = cf.reshape(-1, *cf.shape[2:])
        ok = flat[wm.check(flat, t0).feasible]
        good = parents[wm.check(parents, t0).feasible]
        accepted += len(ok)
        if len(ok):
            edges += int((max_gap_m(ok, good) > eps).all(axis=1).sum()) if len(good) else len(ok)
    assert r.extra["cf_accepted"] == accepted and r.extra["edge_cases"] == edges
    assert len(critic.inputs) == 3 and edges > 0


# --- TRACE's feedback memory -----------------------------------------------------------------
def test_memory_per_level_is_capped_and_edge_cases_are_uncovered(scene):
    sc, wm = scene
    strat, prop, _ = build("trace", sc, wm)
    ctx = context(sc)
    strat.update(ctx)
    kids, v = level0(prop, wm)
    eps = float(sc.spec.evaluation.epsilon_m)
    assert (~v.feasible).sum() >= 3 and v.feasible.sum() >= 3  # more of each than the cap
    mem = next(req.memory for req, _ in prop.calls if req.round_index == 1)
    # What level 0 taught: two of each kind (the per-level cap), not every answer.
    rejected = mem.of_kind("rejected")
    assert len(rejected) == 2
    assert len({e.reasons for e in rejected}) == 2  # one example per distinct failure
    bad_reasons = {tuple(r) for r, f in zip(v.reasons, v.feasible, strict=True) if not f}
    assert {e.reasons for e in rejected} <= bad_reasons
    feasible = mem.of_kind("feasible")
    assert len(feasible) == 2
    assert wm.check(np.stack([e.trajectory for e in feasible]), 0.0).feasible.all()
    # Edge cases: accepted counterfactuals the generator missed, i.e. farther than ε from every
    # feasible child of that level (the critic's copies of feasible parents are not edge cases).
    edge = mem.of_kind("edge_case")
    assert 1 <= len(edge) <= 2
    et = np.stack([e.trajectory for e in edge])
    assert wm.check(et, 0.0).feasible.all()
    assert (max_gap_m(et, kids[v.feasible]) > eps).all()
    assert all("level 0" in e.note for e in edge)
    for e in rejected:  # the rejected answer itself, as the world model judged it
        assert any(np.array_equal(e.trajectory, k) for k in kids[~v.feasible])


def test_memory_snapshot_is_not_the_live_memory(scene):
    sc, wm = scene
    strat, prop, _ = build("trace", sc, wm)
    strat.update(context(sc))
    first = prop.calls[0][0].memory
    assert first is not None and first.examples == []  # nothing learned before the first call
    assert len(strat.memory.examples) > 0


# --- TRACE across updates: pruning and re-rooted seeds ----------------------------------------
def _two_updates(scene, xy2, obs2=None):
    sc, wm = scene
    strat, _, _ = build("trace-nocritic", sc, wm)
    c1 = context(sc)
    r1 = strat.update(c1)
    prev = r1.hypotheses[r1.feasible]
    assert len(prev) > 0
    c2 = context(sc, xy=xy2, t0_s=1.0, observations=obs2 if obs2 is not None else c1.observations)
    r2 = strat.update(c2)
    return sc, wm, prev, c2, r2


def test_seeds_are_rechecked_where_they_are_rerooted(scene):
    # The new estimate sits 10 m from the map's east edge, heading east: every survivor's
    # manoeuvre re-rooted there leaves the map, so none may join the tree as a seed.
    _sc, wm, _prev, c2, r2 = _two_updates(scene, (190.0, 100.0))
    assert r2.extra["pruned"] == 0  # nothing contradicts the old observations
    assert r2.extra["seeds"] == 0
    np.testing.assert_array_equal(wm.check(r2.hypotheses, c2.t0_s).feasible, r2.feasible)
    assert not r2.feasible.any()


def test_feasible_seeds_join_the_tree(scene):
    _sc, wm, prev, c2, r2 = _two_updates(scene, (100.0, 60.0))
    assert r2.extra["pruned"] == 0
    assert r2.extra["seeds"] == len(prev)  # every survivor re-rooted in open space is feasible
    np.testing.assert_array_equal(wm.check(r2.hypotheses, c2.t0_s).feasible, r2.feasible)


def test_branches_a_new_observation_contradicts_are_pruned(scene):
    far = Observation(1.0, (100.0, 160.0), 0.5)  # 60 m north of every branch at t = 1 s
    _sc, _wm, prev, _c2, r2 = _two_updates(
        scene, (100.0, 60.0), obs2=(Observation(0.0, (100.0, 100.0), 0.5), far)
    )
    assert r2.extra["pruned"] == len(prev) and r2.extra["seeds"] == 0


def test_reset_forgets_the_previous_update(scene):
    sc, wm = scene
    strat, _, _ = build("trace-nocritic", sc, wm)
    strat.update(context(sc))
    strat.reset()
    r = strat.update(context(sc, xy=(100.0, 60.0), t0_s=1.0))
    assert r.extra["seeds"] == 0 and r.extra["pruned"] == 0


def test_defaults_and_depth_reach_the_tree(scene):
    sc, wm = scene
    prop = ScriptedProposer(sc.limits.max_speed_mps)
    assert make_strategy("trace-nocritic", world=wm, proposer=prop).memory.max_per_kind == 8
    t = make_strategy("trace-nocritic", world=wm, proposer=prop, depth=2)
    assert t.plan(sc)[0] == [15, 15]


class OnlyInfeasible(ScriptedProposer):
    """From the second update on, only the infeasible answers: the feasible outputs are seeds."""

    def propose(self, req):
        p = super().propose(req)
        if req.t0_s > 0:
            return Proposal(p.trajectories[:4], p.rationale, p.usage, p.proposer)
        return p


def _reroot(prev: np.ndarray, start: np.ndarray, j: int, dt_s: float) -> np.ndarray:
    """Each of ``prev``'s per-step curvatures from step ``j`` on (the last held to fill the
    horizon), flown from ``start``: the survivors re-rooted with the same manoeuvre."""
    T = prev.shape[1] - 1
    dh = np.diff(prev[..., 2], axis=1)
    kappa = dh / (prev[:, :-1, 3] * dt_s)
    out = []
    for k in kappa:
        k = np.concatenate([k[j:], np.repeat(k[-1:], j)])
        x = [np.asarray(start, float)]
        for step in range(T):
            x.append(arc(x[-1], float(k[step]), 1, dt_s)[-1])
        out.append(np.array(x))
    return np.array(out)


def test_seeds_continue_each_manoeuvre_from_the_new_estimate(scene):
    sc, wm = scene
    prop = OnlyInfeasible(sc.limits.max_speed_mps)
    strat = make_strategy("trace-nocritic", world=wm, proposer=prop, k=7, **TREE_ONLY)
    c1 = context(sc)
    r1 = strat.update(c1)
    prev = r1.hypotheses[r1.feasible]
    c2 = context(sc, xy=(100.0, 60.0), t0_s=1.0, observations=c1.observations)
    r2 = strat.update(c2)
    seeds = r2.hypotheses[r2.feasible]
    want = _reroot(prev, c2.estimate.state, 4, sc.dt_s)  # 1 s later: 4 steps of 0.25 s
    assert len(seeds) == len(prev) == r2.extra["seeds"]
    d = max_gap_m(seeds, want)
    assert (d.min(axis=1) < 1e-6).all() and (d.min(axis=0) < 1e-6).all()


def test_no_seeds_once_the_old_horizon_has_passed(scene):
    sc, wm = scene
    strat, _, _ = build("trace-nocritic", sc, wm)
    c1 = context(sc)
    strat.update(c1)
    horizon = sc.n_steps * sc.dt_s
    r = strat.update(context(sc, xy=(100.0, 60.0), t0_s=horizon, observations=c1.observations))
    assert r.extra["seeds"] == 0


def test_tot_spends_its_budget_where_nodes_are_few(scene):
    # With one feasible answer per call, level 1 has a single node: its spare calls move on to
    # the last level, which re-expands the nodes it has until the budget is spent.
    sc, wm = scene
    prop = ScriptedProposer(sc.limits.max_speed_mps)
    r = make_strategy("tot", world=wm, proposer=prop, k=5).update(context(sc))
    assert [req.round_index for req, _ in prop.calls] == [0, 1, 2, 2, 2, 2, 2]
    assert r.calls == sc.spec.evaluation.max_calls == 7
    last = [
        extended(np.asarray(q.node, float), kids) for q, kids in prop.calls if q.round_index == 2
    ]
    valid = sum(int(wm.check(x, 0.0).feasible.sum()) for x in last)
    assert r.generator_valid == valid == 5

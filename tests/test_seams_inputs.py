"""The seams between the bench's stages: one EpisodeInputs per (task, run), one update-index type,
one strategy registry (issue 9)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

import test_reasoning_fakes as fakes
from trace_forecast.bench import episode as episode_mod
from trace_forecast.bench.episode import (
    episode_inputs,
    run_method,
    run_method_episode,
    score,
)
from trace_forecast.bench.runner import group_job
from trace_forecast.errors import InputError
from trace_forecast.reasoning import registry
from trace_forecast.reasoning.base import UpdateResult
from trace_forecast.sim.episode import UpdateIndex, make_episode

TIMING = {"seconds", "own_seconds", "gt_seconds"}


def _counting_toolkit(counts: Counter):
    """The fake toolkit with every factory counted."""
    tk = fakes.fake_toolkit()

    def counted(name, fn):
        def wrapper(*a, **k):
            counts[name] += 1
            return fn(*a, **k)

        return wrapper

    return replace(
        tk,
        make_scenario=counted("make_scenario", tk.make_scenario),
        make_episode=counted("make_episode", tk.make_episode),
        world_model=counted("world_model", tk.world_model),
        ground_truth=counted("ground_truth", tk.ground_truth),
    )


def _untimed(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


# --- EpisodeInputs -----------------------------------------------------------------------------
def test_a_bench_job_builds_scenario_episode_world_and_truth_once(monkeypatch):
    counts: Counter = Counter()
    tk = _counting_toolkit(counts)
    monkeypatch.setattr("trace_forecast.bench.runner.resolve_toolkit", lambda _name: tk)
    methods = [(m, "p", "v", {}) for m in ("cv", "cot", "tot")]
    cfg = {"toolkit": "x", "vlm": "offline", "base_url": None, "updates": 2}
    out = group_job("T1", "T1-head-on-v1", 0, methods, cfg, None)
    assert [m for m, _ in out] == ["cv", "cot", "tot"]
    assert all(len(rows) == 2 for _, rows in out)
    # Three methods, two updates: one scenario, one episode, one world model, Γ* once per update.
    assert counts == Counter(make_scenario=1, make_episode=1, world_model=1, ground_truth=2)


def test_shared_inputs_score_like_a_fresh_run():
    tk = fakes.fake_toolkit()
    inputs = episode_inputs("T1", 3, toolkit=tk, n_updates=2)
    for m in ("cot", "uniform"):
        shared = run_method(inputs, m).rows
        fresh = run_method_episode("T1", m, 3, toolkit=tk, n_updates=2).rows
        assert _untimed(shared) == _untimed(fresh)


def test_inputs_carry_one_world_for_the_starts_and_the_methods(monkeypatch):
    tk = fakes.fake_toolkit()
    inputs = episode_inputs("T1", 0, toolkit=tk, n_updates=2)
    seen = []
    real = registry.make_strategy

    def spy(name, *, world, **kw):
        seen.append(world)
        return real(name, world=world, **kw)

    monkeypatch.setattr(episode_mod, "make_strategy", spy)
    run_method(inputs, "cv")
    run_method(inputs, "uniform")
    assert seen == [inputs.world, inputs.world]
    assert len(inputs.starts) == len(inputs.ground_truths) == 2


def test_contexts_depend_on_the_method_only_through_the_seed():
    inputs = episode_inputs("T1", 0, toolkit=fakes.fake_toolkit(), n_updates=2)
    a, b = inputs.contexts("cv"), inputs.contexts("cot")
    assert [c.update_index for c in a] == [1, 2]
    assert [c.seed for c in a] != [c.seed for c in b]
    assert [c.t0_s for c in a] == [c.t0_s for c in b]


# --- UpdateIndex -------------------------------------------------------------------------------
def test_update_index_names_both_counts():
    u = UpdateIndex.from_number(3)
    assert (u.zero_based, u.number, u.label) == (2, 3, "M3")
    assert UpdateIndex(0).number == 1 and [10, 20, 30][UpdateIndex(1)] == 20
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InputError):
            UpdateIndex.from_number(bad)
    with pytest.raises(InputError):
        UpdateIndex(-1)


def test_episode_methods_take_an_update_index():
    from trace_forecast import make_scenario

    ep = make_episode(make_scenario("T1"), 0)
    assert [u.number for u in ep.updates()] == list(range(1, ep.n_updates + 1))
    for u in ep.updates():
        np.testing.assert_array_equal(ep.true_future(u), ep.true_future(u.zero_based))
        assert ep.update_step(u) == ep.update_step(u.zero_based)


def test_score_judges_each_update_against_its_own_true_future():
    """A forecast that is exactly the truth of M2 scores a hit with ADE 0 at M2 (the 0-based
    episode index of update number 2 is 1)."""
    tk = fakes.fake_toolkit()
    inputs = episode_inputs("T1", 0, toolkit=tk, n_updates=2)
    ctxs = inputs.contexts("cv")
    m2 = inputs.updates[1]
    truth = np.asarray(inputs.episode.true_future(m2.zero_based), float)
    res = UpdateResult(truth[None], np.ones(1, bool))
    sc, gt = inputs.scenario, inputs.ground_truths[m2]
    row = score(tk, sc, inputs.episode, ctxs[1], res, gt, 128, update=m2)
    assert row["update"] == 2 and row["hit"] == 1 and row["min_ade_m"] == 0.0
    # The default reads the update from the context: the same row.
    assert score(tk, sc, inputs.episode, ctxs[1], res, gt, 128) == row


def test_rows_count_updates_from_one():
    rows = run_method_episode("T1", "cv", 0, toolkit=fakes.fake_toolkit(), n_updates=3).rows
    assert [r["update"] for r in rows] == [1, 2, 3]


# --- the strategy registry ---------------------------------------------------------------------
@pytest.fixture
def extra_strategies():
    specs = [
        registry.StrategySpec(
            "cv-twin", "trace_forecast.reasoning.cv:ConstantVelocity", needs_proposer=False
        ),
        registry.StrategySpec("cot-twin", "trace_forecast.reasoning.cot:CoT", needs_proposer=True),
    ]
    for spec in specs:
        registry.register_strategy(spec)
    yield specs
    for spec in specs:
        registry._REGISTRY.pop(spec.name, None)


def test_a_registered_strategy_is_known_everywhere(extra_strategies):
    from trace_forecast.bench.plan import TaskRef, identity, proposer_key
    from trace_forecast.bench.runner import BenchConfig

    for name in ("cv-twin", "cot-twin"):
        assert registry.check_method(name) == name
        assert name in registry.all_methods() and name in registry.bench_methods()
    cfg = BenchConfig(methods=("cv-twin", "cot-twin"), base_url="http://h/v1")
    assert cfg.methods == ("cv-twin", "cot-twin")
    # The plan reads what each needs from the registry: the generator one gets a proposer.
    assert proposer_key("offline", "cv-twin") == "none"
    assert proposer_key("offline", "cot-twin") == "offline"
    ref = TaskRef("T1", "T1", "sha")
    assert "base_url_sha256" in identity(cfg, "cot-twin", ref, None)
    assert "base_url_sha256" not in identity(cfg, "cv-twin", ref, None)
    tk = fakes.fake_toolkit()
    for name, proposer in (("cv-twin", "none"), ("cot-twin", "offline")):
        rows = run_method_episode("T1", name, 0, toolkit=tk, n_updates=1).rows
        assert rows[0]["proposer"] == proposer and not math.isnan(rows[0]["coverage"])
    assert rows[0]["calls"] >= 1  # the generator twin was given the proposer and called it


def test_registering_another_class_under_a_taken_name_fails():
    registry.register_strategy(registry._REGISTRY["cv"])  # the same again: harmless
    with pytest.raises(ValueError, match="already registered"):
        registry.register_strategy(
            registry.StrategySpec("cv", "trace_forecast.reasoning.ctrv:CTRV", needs_proposer=False)
        )


def test_requirements_come_from_the_registry():
    gen = {n for n in registry.all_methods() if registry.needs_proposer(n)}
    assert (
        gen
        == {"cot", "giot", "tot", "trace", "trace-nocritic", "trace-randcf"}
        == set(registry.GENERATOR_METHODS)
    )
    assert [n for n in registry.all_methods() if registry.needs_critic(n)] == ["trace"]
    assert registry.METHODS == ("cot", "giot", "tot", "trace", "cv", "ctrv", "uniform")
    world = fakes.FakeWorld(fakes.make_scenario("T1"))
    with pytest.raises(ValueError, match="needs a proposer"):
        registry.make_strategy("tot", world=world)
    with pytest.raises(ValueError, match="needs the critic"):
        registry.make_strategy("trace", world=world, proposer=fakes.FakeProposer())
    nocritic = registry.make_strategy("trace-nocritic", world=world, proposer=fakes.FakeProposer())
    assert nocritic.critic is None


def test_the_cli_help_lists_the_registry():
    from trace_forecast.cli.run_cmds import METHOD_NAMES_HELP

    assert METHOD_NAMES_HELP.split("|") == list(registry.all_methods())


def test_unknown_method_error_names_every_registered_one():
    with pytest.raises(InputError) as e:
        registry.check_method("tott", "--method")
    for name in registry.all_methods():
        assert name in str(e.value)

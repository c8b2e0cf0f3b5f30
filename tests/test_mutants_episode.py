"""bench.episode by value: seeds, the curve sizes, the shared Γ*, and the rows of a short run.

The stages are the fakes of test_reasoning_fakes (a real world-model contract, a lattice Γ*),
the metrics are the real ones; the numbers each row must hold are recomputed here from them.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

import test_reasoning_fakes as fakes
from test_reasoning_fakes import fake_toolkit
from trace_forecast.bench import episode as episode_mod
from trace_forecast.bench.context import RecordRequest, RunContext
from trace_forecast.bench.episode import (
    COLUMNS,
    CURVE_NS,
    FAILED_NAN,
    episode_contexts,
    episode_inputs,
    ground_truths,
    run_method,
    run_method_episode,
    stable_seed,
)
from trace_forecast.bench.episode import curve_sizes as sizes
from trace_forecast.core import Observation
from trace_forecast.errors import GeneratorFailed
from trace_forecast.evaluate import metrics
from trace_forecast.propose.failures import WatchedProposer
from trace_forecast.reasoning import registry
from trace_forecast.scenario.registry import make_scenario


def test_stable_seed_is_fixed_across_processes_and_versions():
    # The bench's reproducibility (results.csv to the digit) rests on these exact values.
    assert stable_seed("T1", 0) == 1708248600
    assert stable_seed("T1-head-on-v1", "trace", 3) == 225347164
    assert stable_seed() == 0
    assert stable_seed("a", 1) != stable_seed("a", 2) != stable_seed("a|1")
    assert all(0 <= stable_seed("x", i) < 2**31 for i in range(50))


def test_curve_sizes_are_capped_at_the_budget():
    assert CURVE_NS == (1, 2, 4, 8, 16, 32, 64, 128)
    assert sizes(64) == [1, 2, 4, 8, 16, 32, 64, 64]
    assert sizes(5) == [1, 2, 4, 5, 5, 5, 5, 5]
    assert sizes(500) == list(CURVE_NS)


@pytest.fixture(scope="module")
def tk():
    return fake_toolkit()


@pytest.fixture(scope="module")
def episode_of(tk):
    sc = tk.make_scenario("T1")
    return sc, tk.make_episode(sc, 0)


def test_ground_truths_share_the_oracle_of_each_update(tk, episode_of):
    sc, ep = episode_of
    n = int(sc.spec.evaluation.n_hypotheses)
    gts = ground_truths(sc, ep, tk, n_updates=2)
    assert len(gts) == 2
    assert len(ground_truths(sc, ep, tk)) == len(ep.update_times_s)  # default: every update
    for j, gt in enumerate(gts):
        want = tk.ground_truth(sc, ep.estimate(j)).trajectories
        np.testing.assert_array_equal(gt.trajectories, want)
        assert gt.epsilon_m == float(sc.spec.evaluation.epsilon_m)
        assert gt.seconds >= 0.0 and not math.isnan(gt.seconds)
        assert gt.oracle_coverage == metrics.oracle_coverage(want, n, gt.epsilon_m)
        assert len(gt.oracle_curve) == len(CURVE_NS)
        for k, v in zip(sizes(n), gt.oracle_curve, strict=True):
            assert v == metrics.oracle_coverage(want, k, gt.epsilon_m)


def test_an_empty_ground_truth_has_an_oracle_of_zero(tk, episode_of):
    sc, ep = episode_of

    def empty(sc, est, cache_dir=None):
        return type(
            "GT", (), {"trajectories": np.empty((0, sc.n_steps + 1, 4)), "epsilon_m": 2.0}
        )()

    gts = ground_truths(sc, ep, dataclasses.replace(tk, ground_truth=empty), n_updates=1)
    assert gts[0].oracle_coverage == 0.0 and gts[0].oracle_curve == (0.0,) * len(CURVE_NS)
    assert math.isnan(gts[0].seconds)  # the GT object has no timing


@pytest.mark.parametrize("method", ["cv", "tot"])
def test_rows_of_a_short_run(tk, episode_of, method):
    sc, ep = episode_of
    run = run_method_episode("T1", method, 0, toolkit=tk, n_updates=2, keep=True)
    assert [r["update"] for r in run.rows] == [1, 2]
    n = int(sc.spec.evaluation.n_hypotheses)
    for row, rec in zip(run.rows, run.records, strict=True):
        assert list(row) == list(COLUMNS)
        assert (row["task"], row["method"], row["run"]) == ("T1", method, 0)
        assert row["proposer"] == ("offline" if method == "tot" else "none")
        assert row["target_id"] is None
        r = rec.result
        assert row["n_out"] == len(r.hypotheses) and row["n_feasible_out"] == int(r.feasible.sum())
        assert (row["calls"], row["generated"], row["rejected"]) == (
            r.calls,
            r.generated,
            r.rejected,
        )
        g = ground_truths(sc, ep, tk, n_updates=2)[row["update"] - 1]
        cov = metrics.coverage(g.trajectories, r.hypotheses, g.epsilon_m, r.feasible)
        assert row["coverage"] == pytest.approx(cov)
        assert row["oracle_coverage"] == g.oracle_coverage
        assert row["gt_size"] == len(g.trajectories) and row["epsilon_m"] == g.epsilon_m
        if g.oracle_coverage > 0:
            assert row["coverage_over_oracle"] == pytest.approx(cov / g.oracle_coverage)
        truth = ep.true_future(row["update"] - 1)
        good = r.hypotheses[r.feasible]
        assert row["hit"] == int(bool(len(good)) and metrics.hit(truth, good, g.epsilon_m))
        if len(good):
            assert (row["min_ade_m"], row["min_fde_m"]) == pytest.approx(
                metrics.min_ade_fde(truth, good)
            )
        assert row["t0_s"] == rec.context.t0_s
        assert row[f"coverage_at_{n}"] == pytest.approx(cov)  # the curve ends at coverage
        assert row["coverage_at_1"] <= row["coverage_at_2"] <= row["coverage"] + 1e-12
        for k, v in zip(CURVE_NS, g.oracle_curve, strict=True):
            assert row[f"oracle_at_{k}"] == v


def test_contexts_see_only_the_observations_so_far(tk, episode_of):
    run = run_method_episode("T1", "cv", 0, toolkit=tk, n_updates=2, keep=True)
    for rec in run.records:
        ctx = rec.context
        assert ctx.observations and all(o.t_s <= ctx.t0_s + 1e-9 for o in ctx.observations)
        later = [o for o in episode_of[1].observations if o.t_s > ctx.t0_s + 1e-9]
        assert len(ctx.observations) + len(later) == len(episode_of[1].observations)
    seeds = {rec.context.seed for rec in run.records}
    assert seeds == {stable_seed("T1", "cv", 0)}


# --- run_method's wiring: the proposer, the critic, the context, the recording -------------------
# Every stage below is a fake of test_reasoning_fakes wrapped to record what the runner handed it;
# each test asserts what the runner must hand over (a seed, an option, an object) or report.


def _recording_toolkit(log: dict):
    """The fake toolkit with make_proposer, ground_truth and load_critic recording their calls."""
    tk = fake_toolkit()

    def make_proposer(spec, base_url=None, seed=0, **kw):
        log.setdefault("proposer", []).append((spec, base_url, seed, kw))
        log.setdefault("made", []).append(fakes.FakeProposer(seed))
        return log["made"][-1]

    def ground_truth(sc, est, cache_dir=None):
        log.setdefault("cache_dir", []).append(cache_dir)
        return fakes.fake_ground_truth(sc, est, cache_dir)

    def load_critic():
        critic = fakes.FakeCritic()
        log.setdefault("critic", []).append(critic)
        return critic

    return dataclasses.replace(
        tk, make_proposer=make_proposer, ground_truth=ground_truth, load_critic=load_critic
    )


@pytest.fixture
def strategies(monkeypatch):
    """What the runner hands make_strategy, one dict per call."""
    seen = []
    real = registry.make_strategy

    def spy(name, **kw):
        seen.append(kw)
        return real(name, **kw)

    monkeypatch.setattr(episode_mod, "make_strategy", spy)
    return seen


@pytest.fixture
def fresh_critics(monkeypatch):
    # The critic cache is process-wide and keyed by id(toolkit): start each test from an empty one.
    monkeypatch.setattr(episode_mod, "_CRITIC", {})


def test_the_proposer_is_made_from_the_spec_endpoint_and_a_per_task_run_seed():
    log: dict = {}
    tk = _recording_toolkit(log)
    rows = run_method_episode(
        "T1", "cot", 3, vlm="fake-spec", base_url="http://h/v1", toolkit=tk, n_updates=1
    ).rows
    assert log["proposer"] == [("fake-spec", "http://h/v1", stable_seed("T1", 3, "proposer"), {})]
    assert rows[0]["proposer"] == "fake-spec" and rows[0]["calls"] >= 1


def test_a_context_with_proposer_options_reaches_the_proposer_factory():
    log: dict = {}
    tk = _recording_toolkit(log)
    with_opts = RunContext(timeout_s=5.0)
    for ctx in (with_opts, RunContext(), None):
        run_method_episode("T1", "cot", 0, toolkit=tk, n_updates=1, context=ctx)
    # Only a context that sets an option is passed (a factory need not take one).
    assert [kw for *_, kw in log["proposer"]] == [{"context": with_opts}, {}, {}]


def test_model_based_methods_get_neither_a_proposer_nor_the_critic(strategies, fresh_critics):
    log: dict = {}
    tk = _recording_toolkit(log)
    run_method_episode("T1", "cv", 0, toolkit=tk, n_updates=1)
    assert strategies[-1]["proposer"] is None and strategies[-1]["critic"] is None
    assert "proposer" not in log and "critic" not in log
    run_method_episode("T1", "cot", 0, toolkit=tk, n_updates=1)
    # A generator method's proposer is the made one, watched for failed calls.
    assert isinstance(strategies[-1]["proposer"], WatchedProposer)
    assert strategies[-1]["critic"] is None and "critic" not in log


def test_trace_gets_the_critic_loaded_once_per_toolkit(strategies, fresh_critics):
    log_a: dict = {}
    log_b: dict = {}
    tk_a, tk_b = _recording_toolkit(log_a), _recording_toolkit(log_b)
    inputs = episode_inputs("T1", 0, toolkit=tk_a, n_updates=1)
    for _ in range(2):
        rows = run_method(inputs, "trace").rows
        assert not math.isnan(rows[0]["coverage"])
    assert len(log_a["critic"]) == 1  # loaded by the first run, reused by the second
    assert [kw["critic"] for kw in strategies] == [log_a["critic"][0]] * 2
    run_method(dataclasses.replace(inputs, toolkit=tk_b), "trace")
    assert len(log_b["critic"]) == 1 and strategies[-1]["critic"] is log_b["critic"][0]


def test_strategy_options_reach_the_strategy():
    log: dict = {}
    tk = _recording_toolkit(log)
    inputs = episode_inputs("T1", 0, toolkit=tk, n_updates=1)
    run_method(inputs, "tot", strategy_kw={"k": 3})
    run_method_episode("T1", "tot", 0, toolkit=tk, n_updates=1, strategy_kw={"k": 5})
    run_method(inputs, "tot")
    # k: the continuations asked per expansion (default ceil(N / last-level calls), here 22).
    asked = [{r.k for r in p.requests} for p in log["made"]]
    assert asked[:2] == [{3}, {5}] and asked[2] not in ({3}, {5})


def test_keep_records_rows_contexts_and_the_tree_and_default_keeps_nothing(fresh_critics):
    tk = fake_toolkit()
    inputs = episode_inputs("T1", 0, toolkit=tk, n_updates=2)
    run = run_method(inputs, "trace", keep=True)
    assert run.episode is inputs.episode and len(run.records) == 2
    ctxs = inputs.contexts("trace")
    for row, rec, ctx in zip(run.rows, run.records, ctxs, strict=True):
        assert rec.row is row and rec.context.t0_s == ctx.t0_s
        kinds = {e.kind for e in rec.events}
        # The tap saw the generator's children and the critic's counterfactuals of this update.
        assert {"proposal", "counterfactual"} <= kinds
        assert sum(len(e.feasible) for e in rec.events) >= rec.result.generated > 0
    plain = run_method_episode("T1", "trace", 0, toolkit=tk, n_updates=2)
    assert plain.records == [] and plain.episode is None
    assert _untimed(plain.rows) == _untimed(run.rows)  # keeping changes no number


def _untimed(rows):
    return [
        {k: v for k, v in r.items() if k not in ("seconds", "own_seconds", "gt_seconds")}
        for r in rows
    ]


class _DownProposer(fakes.FakeProposer):
    """A generator that is down: every call raises GeneratorFailed."""

    def propose(self, req):
        self.requests.append(req)
        raise GeneratorFailed("fake backend: connection refused")


def test_a_down_generator_fails_its_update_and_the_later_ones_are_not_tried():
    made = []

    def make_proposer(spec, base_url=None, seed=0, **kw):
        made.append(_DownProposer(seed))
        return made[-1]

    tk = dataclasses.replace(fake_toolkit(), make_proposer=make_proposer)
    sc = tk.make_scenario("T1")
    run = run_method_episode("T1", "cot", 0, toolkit=tk, n_updates=3, keep=True)
    assert len(made[0].requests) == 1  # M1 tried once; M2 and M3 not at all
    first, *later = run.rows
    assert first["generator_failed"] == 1 and first["failed_calls"] == 1
    assert "connection refused" in first["generator_error"]
    for row in later:
        assert row["generator_failed"] == 1 and row["failed_calls"] == 0
        assert row["generator_error"].startswith("not tried, the generator is down: ")
        assert "connection refused" in row["generator_error"]
    for row, rec in zip(run.rows, run.records, strict=True):
        # A failed update is no measurement of the method: no score, Γ* and calls kept.
        for c in FAILED_NAN:
            assert isinstance(row[c], float) and math.isnan(row[c]), c
        assert row["oracle_coverage"] == rec.row["oracle_coverage"] >= 0.0
        assert row["n_out"] == 0 and row["n_feasible_out"] == 0
        r = rec.result
        assert r.hypotheses.shape == (0, sc.n_steps + 1, 4) and r.hypotheses.dtype == float
        assert r.feasible.shape == (0,) and r.feasible.dtype == bool


def test_a_recording_is_written_for_the_requested_episode_only(monkeypatch):
    written = []
    monkeypatch.setattr(
        "trace_forecast.viz.recording.write_requested", lambda *a: written.append(a)
    )
    tk = fake_toolkit()
    inputs = episode_inputs("T1", 2, toolkit=tk, n_updates=2)
    sc = inputs.scenario
    rec = RecordRequest(sc.id, "cv", 2, mcap="/x/r.mcap")
    other = RunContext(record=RecordRequest(sc.id, "cv", 1, mcap="/x/r.mcap"))
    assert run_method(inputs, "cv", context=other).records == [] and written == []
    run = run_method(inputs, "cv", context=RunContext(record=rec))  # keep not asked: implied
    assert len(written) == 1
    req, got_sc, got_run, got_gts = written[0]
    assert req == rec.as_dict() and got_sc is sc and got_run is run
    assert got_gts is inputs.ground_truths
    assert run.episode is inputs.episode and len(run.records) == 2


def test_the_target_id_column_names_a_recorded_target_only():
    tk = fake_toolkit()
    sc = tk.make_scenario("T1")
    ep = tk.make_episode(sc, 0)
    for scen, want in (
        (dataclasses.replace(sc, recording=object(), target_id=7), 7),
        (dataclasses.replace(sc, target_id=7), None),  # no recording: not a recorded target
    ):
        inputs = episode_inputs("T1", 0, toolkit=tk, scenario=scen, episode=ep, n_updates=1)
        assert run_method(inputs, "cv").rows[0]["target_id"] == want


# --- EpisodeInputs: what is given is used, what is not is built once ---------------------------
def test_episode_inputs_use_the_scenario_episode_and_truth_they_are_given():
    log: dict = {}
    tk = _recording_toolkit(log)
    made = []
    tk = dataclasses.replace(tk, make_scenario=lambda t: made.append(t) or make_scenario(t))
    sc = dataclasses.replace(make_scenario("T1"))  # not the registry's cached object
    ep = fakes.FakeEpisode(sc, 5)
    gts = ground_truths(sc, ep, tk, n_updates=2)
    log.clear()
    inputs = episode_inputs("T1", 0, toolkit=tk, scenario=sc, episode=ep, gts=gts)
    assert inputs.scenario is sc and inputs.episode is ep and made == [] and log == {}
    assert inputs.ground_truths == tuple(gts) and all(
        a is b for a, b in zip(inputs.ground_truths, gts, strict=True)
    )
    # run_method_episode hands its Γ* down the same way: nothing recomputed.
    run_method_episode("T1", "cv", 0, toolkit=tk, gts=gts, n_updates=2)
    assert "cache_dir" not in log


def test_the_cache_dir_reaches_every_ground_truth(tmp_path):
    log: dict = {}
    tk = _recording_toolkit(log)
    run_method_episode("T1", "cv", 0, toolkit=tk, cache_dir=tmp_path, n_updates=2)
    assert log["cache_dir"] == [tmp_path, tmp_path]


def test_a_recorded_task_picks_its_target_through_scenario_for_run(monkeypatch):
    asked = []

    def spy(scenario, run, target_id=None):
        asked.append((scenario, run, target_id))
        return scenario

    monkeypatch.setattr("trace_forecast.sim.recorded.scenario_for_run", spy)
    tk = fake_toolkit()
    run_method_episode("T1", "cv", 4, toolkit=tk, n_updates=1, target_id=9)
    episode_inputs("T1", 2, toolkit=tk, n_updates=1)
    assert asked == [(make_scenario("T1"), 4, 9), (make_scenario("T1"), 2, None)]


class _ForbidRaw(fakes.FakeWorld):
    """F that also forbids the raw estimates' own positions (within 0.05 m): a start judged by it
    has to move; the scenario's own world model would leave it where it is."""

    def __init__(self, sc, forbidden):
        super().__init__(sc)
        self.forbidden = np.asarray(forbidden, float)

    def check(self, batch, t0_s, observations=None):
        v = super().check(batch, t0_s, observations)
        b = np.asarray(batch, float)
        d = np.hypot(*(b[:, None, 0, :2] - self.forbidden[None]).transpose(2, 0, 1))
        bad = (d < 0.05).any(axis=1)
        feasible = np.asarray(v.feasible) & ~bad
        first = np.where(bad, 0, np.asarray(v.first_violation_step))
        return type(v)(feasible, first, v.reasons)


def test_the_legal_starts_are_judged_by_the_inputs_world():
    tk = fake_toolkit()
    sc = tk.make_scenario("T1")
    ep = tk.make_episode(sc, 0)
    raw = [ep.estimate(j) for j in range(2)]
    world = _ForbidRaw(sc, [e.state[:2] for e in raw])
    tk = dataclasses.replace(tk, world_model=lambda _sc: world)
    inputs = episode_inputs("T1", 0, toolkit=tk, scenario=sc, episode=ep, n_updates=2)
    ctxs = episode_contexts(sc, ep, 0, n_updates=2, world=world)
    for e, start, ctx in zip(raw, inputs.starts, ctxs, strict=True):
        moved = float(np.hypot(*(np.asarray(start.state[:2]) - e.state[:2])))
        gate = sc.spec.observation.gate_sigmas * e.position_sigma_m
        assert 0.05 <= moved <= gate + 1e-9  # moved off the forbidden point, inside the gate
        np.testing.assert_array_equal(start.state[2:], e.state[2:])  # heading, speed kept
        np.testing.assert_array_equal(ctx.estimate.state, start.state)


def test_episode_contexts_are_what_every_method_is_given():
    tk = fake_toolkit()
    inputs = episode_inputs("T1", 0, toolkit=tk, n_updates=2)
    sc, ep = inputs.scenario, inputs.episode
    ctxs = episode_contexts(sc, ep, 11, n_updates=2, world=inputs.world)
    want = inputs.contexts("cv")
    assert [c.update_index for c in ctxs] == [1, 2] and {c.seed for c in ctxs} == {11}
    for got, w in zip(ctxs, want, strict=True):
        assert got.scenario is sc and got.t0_s == w.t0_s
        np.testing.assert_array_equal(got.estimate.state, w.estimate.state)
        assert got.observations == w.observations
    everything = episode_contexts(sc, ep, 11, world=inputs.world)  # default: every update
    assert len(everything) == len(ep.update_times_s) == 5


class _IntObserver:
    """An observer whose states are plain ints (a list): contexts must hold float arrays."""

    def states(self, t_s):
        return [round(t_s), 2, 0, 1]


def test_contexts_cut_observations_at_the_update_time_and_carry_the_observer():
    tk = fake_toolkit()
    sc = dataclasses.replace(tk.make_scenario("T1"), observer_path=_IntObserver())
    ep = fakes.FakeEpisode(sc, 0)
    t0 = ep.estimate(0).t_s
    # One observation at the tolerance's edge (seen), one half a second later (not yet seen).
    edge = Observation(t0 + 1e-9, (0.0, 0.0), 1.0)
    later = Observation(t0 + 0.5, (0.0, 0.0), 1.0)
    ep.observations = (*ep.observations, edge, later)
    (ctx,) = episode_contexts(sc, ep, 0, n_updates=1, world=fakes.FakeWorld(sc))
    assert edge in ctx.observations and later not in ctx.observations
    assert ctx.observations[:2] == ep.observations[:2] and len(ctx.observations) == 3
    assert ctx.observer_state.dtype == np.float64
    np.testing.assert_array_equal(ctx.observer_state, [round(t0), 2.0, 0.0, 1.0])


# --- Γ* per update -----------------------------------------------------------------------------
def test_ground_truths_keep_the_stage_answer_as_float_arrays(tk, episode_of):
    sc, ep = episode_of
    answers = []

    def int_lattice(sc, est, cache_dir=None):
        gt = fakes.fake_ground_truth(sc, est)
        gt.trajectories = np.rint(gt.trajectories).astype(int).tolist()  # ints, as a list
        answers.append(gt)
        return gt

    gts = ground_truths(sc, ep, dataclasses.replace(tk, ground_truth=int_lattice), n_updates=1)
    assert gts[0].gt is answers[0]
    assert gts[0].trajectories.dtype == np.float64
    np.testing.assert_array_equal(gts[0].trajectories, answers[0].trajectories)


class _Metrics:
    """The real metrics, but oracle_curve refuses an empty Γ* and can answer one size too many."""

    def __init__(self, extra=False):
        self.extra = extra

    def __getattr__(self, name):
        return getattr(metrics, name)

    def oracle_curve(self, g, ns, eps):
        assert len(g), "oracle of an empty Γ* asked"
        out = metrics.oracle_curve(g, ns, eps)
        return np.append(out, 1.0) if self.extra else out


def test_an_empty_ground_truth_never_reaches_the_oracle(tk, episode_of):
    sc, ep = episode_of

    def empty(sc, est, cache_dir=None):
        return SimpleNamespace(trajectories=np.empty((0, sc.n_steps + 1, 4)), epsilon_m=2.0)

    kit = dataclasses.replace(tk, ground_truth=empty, metrics=_Metrics())
    assert ground_truths(sc, ep, kit, n_updates=1)[0].oracle_coverage == 0.0
    full = ground_truths(sc, ep, dataclasses.replace(tk, metrics=_Metrics()), n_updates=1)
    assert full[0].oracle_coverage > 0.0


def test_inconsistent_counts_fail_instead_of_being_cut(tk, episode_of):
    sc, ep = episode_of
    # A metrics answering one more oracle value than sizes asked.
    with pytest.raises(ValueError):
        ground_truths(sc, ep, dataclasses.replace(tk, metrics=_Metrics(extra=True)), n_updates=1)
    gts = ground_truths(sc, ep, tk)
    # More Γ* than the episode has updates: refused, not scored on the first five silently.
    inputs = episode_inputs("T1", 0, toolkit=tk, scenario=sc, episode=ep, gts=[*gts, gts[-1]])
    with pytest.raises(ValueError):
        run_method(inputs, "cv")
    # More legal starts than updates: refused too.
    longer = dataclasses.replace(inputs, starts=(*inputs.starts, inputs.starts[-1]))
    with pytest.raises(ValueError):
        longer.contexts("cv")


class _PlainScenario:
    """A scenario object of another kind: the scenario's attributes, minus ``recording`` and
    ``target_id`` (the runner reads them with defaults: such an object is a built-in task)."""

    def __init__(self, sc, **extra):
        self._sc = sc
        self.__dict__.update(extra)

    def __getattr__(self, name):
        if name in ("recording", "target_id"):
            raise AttributeError(name)
        return getattr(self._sc, name)


def test_a_scenario_without_recording_attributes_has_no_target_id():
    tk = fake_toolkit()
    sc = tk.make_scenario("T1")
    ep = tk.make_episode(sc, 0)
    for scen in (_PlainScenario(sc), _PlainScenario(sc, recording=object())):
        inputs = episode_inputs("T1", 0, toolkit=tk, scenario=scen, episode=ep, n_updates=1)
        row = run_method(inputs, "cv").rows[0]
        assert row["target_id"] is None and not math.isnan(row["coverage"])


def test_a_cached_critic_belongs_to_its_own_toolkit(fresh_critics):
    # A toolkit collected and replaced by a new one at the same address must not inherit the
    # old critic: the cache entry is checked against the toolkit itself, not only its id().
    class Tk:
        def __init__(self, name):
            self.name, self.loads = name, 0

        def load_critic(self):
            self.loads += 1
            return f"critic of {self.name}"

    old, new = Tk("old"), Tk("new")
    episode_mod._CRITIC[id(new)] = (old, "critic of old")  # as if `new` reused old's address
    assert episode_mod._critic(new) == "critic of new"
    assert episode_mod._critic(new) == "critic of new" and new.loads == 1  # then cached


def test_each_toolkit_keeps_its_own_cached_critic(fresh_critics):
    # Two toolkits used in turn (a bench with two configurations) load their critics once each.
    class Tk:
        loads = 0

        def load_critic(self):
            self.loads += 1
            return self

    a, b = Tk(), Tk()
    for tk in (a, b, a, b, a):
        assert episode_mod._critic(tk) is tk
    assert (a.loads, b.loads) == (1, 1)

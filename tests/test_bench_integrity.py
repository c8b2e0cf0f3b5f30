"""Issue 11 (items 1, 3, 7, 10): a table is built only from the rows its bench asked for; errors
cross process boundaries intact; bad names fail before any work; files are strict JSON."""

from __future__ import annotations

import csv
import inspect
import json
import math
import pickle
import sqlite3

import numpy as np
import pytest

import trace_forecast.errors as errors
from test_reasoning_fakes import FAKE_TOOLKIT
from trace_forecast.bench.plan import identity, make_plan, resolve_tasks, variant
from trace_forecast.bench.report import provenance
from trace_forecast.bench.runner import (
    MAX_RUNS,
    MAX_WORKERS,
    BenchConfig,
    _executor,
    group_job,
    pending,
    run_bench,
)
from trace_forecast.bench.single import dumps_json, json_safe, run_episode
from trace_forecast.bench.store import LEGACY_VARIANT, ResultStore
from trace_forecast.errors import InputError, ScenarioError, TraceError


def cfg(tmp_path, **kw):
    base = dict(
        tasks=("T1",),
        methods=("cot", "cv"),
        runs=1,
        out=str(tmp_path),
        workers=1,
        toolkit=FAKE_TOOLKIT,
        figures=False,
        updates=2,
    )
    base.update(kw)
    return BenchConfig(**base)


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


# --- item 3: every error pickles ------------------------------------------------------------------
def _all_subclasses(cls):
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_all_subclasses(sub)]
    return out


def _example(cls):
    """An instance of ``cls`` with a distinct value for every constructor argument."""
    params = [
        p
        for p in list(inspect.signature(cls.__init__).parameters.values())[1:]
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
    ]
    if not params:
        return cls(f"{cls.__name__} went wrong: see [x, y]")
    return cls(*(f"{cls.__name__}-{p.name}" for p in params))


@pytest.mark.parametrize(
    "cls", [TraceError, *_all_subclasses(TraceError)], ids=lambda c: c.__name__
)
def test_every_trace_error_pickles_with_its_fields(cls):
    e = _example(cls)
    e.note_from_worker = 42  # an attribute set after construction survives too
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is cls
    assert str(back) == str(e) and back.args == e.args
    assert back.__dict__ == e.__dict__
    assert back.exit_code == e.exit_code and e.exit_code in errors.EXIT_CODES


def test_scenario_error_keeps_path_field_reason():
    back = pickle.loads(pickle.dumps(ScenarioError("a.yaml", "map.x", "fix it")))
    assert (back.path, back.field, back.reason) == ("a.yaml", "map.x", "fix it")
    assert str(back) == "a.yaml: field 'map.x': fix it"


def test_an_error_raised_in_a_pool_worker_arrives_as_itself(tmp_path):
    """A worker's ScenarioError reaches the driver as a ScenarioError, not BrokenProcessPool."""
    c = cfg(tmp_path, workers=2)
    ex = _executor(c, 2)
    try:
        jobs = {
            ("T9", 0): ("T9", "T9", 0, [("cv", "none", "v", {})], {"toolkit": FAKE_TOOLKIT}, None)
        }
        with pytest.raises(ScenarioError, match="T1-head-on-v1") as info:
            list(ex.results(group_job, jobs))
        assert info.value.field == "id"
    finally:
        ex.shutdown(cancel=True)


def test_a_pool_never_starts_more_workers_than_there_are_jobs(tmp_path):
    ex = _executor(cfg(tmp_path, workers=MAX_WORKERS), 3)
    try:
        assert ex._max_workers == 3
    finally:
        ex.shutdown(cancel=True)
    assert cfg(tmp_path, runs=MAX_RUNS, workers=MAX_WORKERS).runs == MAX_RUNS  # the limits hold


# --- items 3 and 7: bad names fail in the driver, before any work ----------------------------------
def _no_computation(monkeypatch):
    """Make any start of real work (a worker pool, Γ*, an episode) fail the test."""
    import trace_forecast.bench.episode as episode_mod
    import trace_forecast.bench.runner as runner_mod
    import trace_forecast.bench.single as single_mod

    def boom(*a, **k):
        raise AssertionError("computation started before the options were checked")

    monkeypatch.setattr(episode_mod, "ground_truths", boom)
    monkeypatch.setattr(single_mod, "ground_truths", boom)
    monkeypatch.setattr(runner_mod, "_executor", boom)


def test_unknown_task_fails_before_any_worker_or_file(tmp_path, monkeypatch):
    out = tmp_path / "b"
    _no_computation(monkeypatch)
    with pytest.raises(ScenarioError, match="choose one of T1-head-on-v1"):
        run_bench(cfg(out, tasks=("T1", "T9"), workers=2), progress=False)
    assert not out.exists()  # nothing written, no store, no worker


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        (
            dict(methods=("bogus",)),
            "--methods: unknown method 'bogus'; choose one of cot, giot, tot",
        ),
        (dict(methods=("tott",)), "trace-nocritic"),
        (dict(methods=()), "--methods: no method"),
        (dict(vlm="bogus"), "--vlm: unknown proposer 'bogus'; use one of: anthropic:MODEL"),
        (dict(vlm="openai:"), "needs a model"),
        (dict(vlm="replay:/no/such/file.jsonl"), "is not a file"),
        (dict(runs=0), "--runs must be a whole number of at least 1, got 0"),
        (dict(workers=0), "--workers must be"),
        (dict(runs=True), "--runs must be"),
        # A typo's size: the plan holds every key, and a fork pool starts every worker at once.
        (dict(runs=MAX_RUNS + 1), f"--runs {MAX_RUNS + 1} is above the limit of {MAX_RUNS}"),
        (dict(workers=MAX_WORKERS + 1), f"--workers {MAX_WORKERS + 1} is above the limit"),
    ],
)
def test_bad_bench_options_are_input_errors_naming_the_option(tmp_path, kw, match):
    with pytest.raises(InputError, match=match) as info:
        cfg(tmp_path, **kw)
    assert info.value.exit_code == 3


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        (dict(method="bogus"), "--method: unknown method 'bogus'"),
        (dict(method="tott"), "choose one of cot, giot, tot"),
        (dict(method="cot", vlm="nope:x"), "--vlm: unknown proposer"),
        (dict(method="cv", seed=-1), "--seed must be a whole number ≥ 0"),
    ],
)
def test_run_checks_its_options_before_any_computation(tmp_path, kw, match, monkeypatch):
    _no_computation(monkeypatch)
    with pytest.raises(InputError, match=match):
        run_episode("T1", out=tmp_path / "o", figures=False, **kw)  # the real stages
    assert not (tmp_path / "o").exists()


# --- item 1: a table can be wrong ---------------------------------------------------------------
def test_aliases_of_one_task_are_one_key(tmp_path):
    run_bench(cfg(tmp_path, tasks=("T1",)), progress=False)
    store = ResultStore(tmp_path / "results.sqlite")
    assert store.count() == 2
    c = cfg(tmp_path, tasks=("T1-head-on-v1", "T1"))
    assert c.tasks == ("T1-head-on-v1", "T1") and [t.key for t in make_plan(c).tasks] == [
        "T1-head-on-v1"
    ]
    assert pending(c, store) == []
    run_bench(c, progress=False)
    assert store.count() == 2
    assert {r["task"] for r in read_csv(tmp_path / "results.csv")} == {"T1-head-on-v1"}


def test_table_of_another_proposer_does_not_average_in_stored_rows(tmp_path):
    """An offline bench, then a 'VLM' bench into the same folder, then offline again: each table
    holds only its own proposer's rows and says so from the rows."""
    run_bench(cfg(tmp_path, runs=3), progress=False)
    offline = read_csv(tmp_path / "results.csv")
    run_bench(cfg(tmp_path, runs=1, vlm="openai:X"), progress=False)
    vlm = read_csv(tmp_path / "results.csv")
    t1 = (tmp_path / "table1_coverage.md").read_text()
    # cot under openai:X (1 run × 2 updates) + cv (proposer none: stored rows, run 0 only).
    assert {(r["method"], r["proposer"]) for r in vlm} == {("cot", "openai:X"), ("cv", "none")}
    assert {r["run"] for r in vlm} == {"0"} and len(vlm) == 2 * 2
    assert t1.startswith("Proposer: `openai:X` · seeded runs per task × method: 1\n")
    assert "offline" not in t1
    # The mean in table 1 is the mean of exactly these rows.
    cov = [float(r["coverage"]) for r in vlm if r["method"] == "cot"]
    assert f"{100 * np.mean(cov):.1f} ± {100 * np.std(cov, ddof=1):.1f}" in t1
    run_bench(cfg(tmp_path, runs=3), progress=False)
    again = read_csv(tmp_path / "results.csv")
    assert again == offline  # the stored VLM rows changed nothing
    assert len(again) == 2 * 3 * 2 and {r["proposer"] for r in again} == {"offline", "none"}
    assert (
        (tmp_path / "table1_coverage.md")
        .read_text()
        .startswith("Proposer: `offline` · seeded runs per task × method: 3\n")
    )
    assert ResultStore(tmp_path / "results.sqlite").count() == 3 * 2 + 1  # cot openai:X run 0


def test_fewer_runs_report_only_those_runs(tmp_path):
    run_bench(cfg(tmp_path, runs=3), progress=False)
    run_bench(cfg(tmp_path, runs=1), progress=False)
    rows = read_csv(tmp_path / "results.csv")
    assert {r["run"] for r in rows} == {"0"} and len(rows) == 2 * 2
    assert "seeded runs per task × method: 1" in (tmp_path / "table1_coverage.md").read_text()


def test_another_configuration_is_another_variant(tmp_path):
    """updates=2 and updates=3 are two sets of runs: never resumed into or mixed with each other."""
    run_bench(cfg(tmp_path, updates=2), progress=False)
    c3 = cfg(tmp_path, updates=3)
    assert len(pending(c3, ResultStore(tmp_path / "results.sqlite"))) == 2
    run_bench(c3, progress=False)
    rows = read_csv(tmp_path / "results.csv")
    assert sorted({int(r["update"]) for r in rows}) == [1, 2, 3] and len(rows) == 2 * 3
    assert len({r["variant"] for r in rows if r["method"] == "cv"}) == 1


def test_the_critic_and_the_endpoint_are_part_of_a_runs_identity(tmp_path):
    c = cfg(tmp_path, methods=("trace", "cot", "cv"))
    (task,) = resolve_tasks(c.tasks, c.toolkit)
    a, b = identity(c, "trace", task, "a" * 64), identity(c, "trace", task, "b" * 64)
    assert variant(a) != variant(b)
    assert variant(identity(c, "cv", task, "a" * 64)) == variant(identity(c, "cv", task, "b" * 64))
    other = cfg(tmp_path, methods=("cot",), base_url="http://127.0.0.1:9/v1")
    assert variant(identity(c, "cot", task, None)) != variant(identity(other, "cot", task, None))
    assert "127.0.0.1" not in json.dumps(identity(other, "cot", task, None))  # only its hash


def test_a_store_from_before_the_variant_is_migrated_and_rerun(tmp_path):
    db = tmp_path / "results.sqlite"
    con = sqlite3.connect(db)
    con.executescript(
        "CREATE TABLE runs (task TEXT NOT NULL, method TEXT NOT NULL, proposer TEXT NOT NULL, "
        "run INTEGER NOT NULL, rows_json TEXT NOT NULL, finished_at TEXT, "
        "PRIMARY KEY (task, method, proposer, run));"
    )
    con.execute(
        "INSERT INTO runs VALUES ('T1-head-on-v1', 'cv', 'none', 0, ?, 'x')",
        (
            json.dumps(
                [
                    {
                        "task": "T1-head-on-v1",
                        "method": "cv",
                        "proposer": "none",
                        "run": 0,
                        "update": 1,
                    }
                ]
            ),
        ),
    )
    con.commit()
    con.close()
    store = ResultStore(db)
    assert store.done() == {("T1-head-on-v1", "cv", "none", LEGACY_VARIANT, 0)}
    c = cfg(tmp_path, methods=("cv",))
    assert len(pending(c, store)) == 1  # unknown provenance: rerun, not trusted
    run_bench(c, progress=False)
    assert store.count() == 2 and len(read_csv(tmp_path / "results.csv")) == 2


def test_provenance_names_every_proposer_in_the_rows():
    rows = [
        dict(task="T1", method="cot", proposer="openai:X", run=0),
        dict(task="T1", method="cot", proposer="offline", run=1),
        dict(task="T1", method="cv", proposer="none", run=0),
    ]
    assert (
        provenance(rows) == "Proposer: `offline`, `openai:X` · seeded runs per task × method: 1/2"
    )
    assert provenance(rows[2:]).startswith("Proposer: none (model-based methods only)")


# --- item 10: strict JSON -------------------------------------------------------------------------
def _strict(text):
    def no(c):
        raise ValueError(f"not JSON: {c}")

    return json.loads(text, parse_constant=no)


def test_json_safe_turns_every_non_finite_number_into_null():
    doc = {
        "a": math.nan,
        "b": [1.0, math.inf, -math.inf],
        "c": np.float32("nan"),
        "d": np.array([[0.5, np.nan]]),
        "e": (np.int64(3), np.bool_(True), None, "s"),
    }
    assert json_safe(doc) == {
        "a": None,
        "b": [1.0, None, None],
        "c": None,
        "d": [[0.5, None]],
        "e": [3, True, None, "s"],
    }
    assert _strict(dumps_json(doc))["d"] == [[0.5, None]]


class _NoADE:
    """The real metrics, except that minADE / minFDE are not numbers (as with no feasible output)."""

    def __getattr__(self, name):
        from trace_forecast.evaluate import metrics

        return getattr(metrics, name)

    def min_ade_fde(self, *_):
        return math.nan, math.nan


def test_run_json_is_strict_json_with_null_for_nan(tmp_path):
    from dataclasses import replace

    from test_reasoning_fakes import fake_toolkit

    tk = replace(fake_toolkit(), metrics=_NoADE())
    summary = run_episode("T1", method="cv", toolkit=tk, out=tmp_path, figures=False)
    assert any(math.isnan(r["min_ade_m"]) for r in summary["updates"])
    doc = _strict((tmp_path / "run.json").read_text())
    assert doc["method"] == "cv" and len(doc["updates"]) == len(summary["updates"])
    assert [r["min_ade_m"] for r in doc["updates"]] == [
        None if math.isnan(r["min_ade_m"]) else r["min_ade_m"] for r in summary["updates"]
    ]

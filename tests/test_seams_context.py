"""RunContext: a command's settings passed explicitly (never through os.environ), through the
bench's worker processes; options validated before any computation (issue 9)."""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

import test_reasoning_fakes as fakes
from trace_forecast.bench.context import RecordRequest, RunContext
from trace_forecast.cli.main import app
from trace_forecast.errors import InputError
from trace_forecast.propose.registry import make_proposer

ENV_NAMES = (
    "TRACE_FORECAST_VLM_TRANSCRIPT",
    "TRACE_FORECAST_VLM_CACHE",
    "TRACE_FORECAST_VLM_TIMEOUT_S",
    "TRACE_FORECAST_VLM_RETRIES",
    "TRACE_FORECAST_RECORD",
)


@pytest.fixture
def clean_env(monkeypatch):
    for name in ENV_NAMES:
        monkeypatch.delenv(name, raising=False)


def test_context_validates_and_resolves_its_options(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ctx = RunContext.from_options(
        transcript=Path("t/calls.jsonl"), vlm_cache=Path("c"), timeout_s=7, retries=1
    )
    assert ctx.transcript == str(tmp_path / "t" / "calls.jsonl") and (tmp_path / "t").is_dir()
    assert ctx.vlm_cache == str(tmp_path / "c") and (tmp_path / "c").is_dir()
    assert ctx.proposer_kwargs() == {
        "transcript": ctx.transcript,
        "cache_dir": ctx.vlm_cache,
        "timeout_s": 7.0,
        "max_retries": 1,
    }
    assert RunContext().proposer_kwargs() == {}
    with pytest.raises(InputError, match="--timeout-s"):
        RunContext.from_options(timeout_s=0)
    with pytest.raises(InputError, match="--retries"):
        RunContext.from_options(retries=11)


def test_context_pickles_with_its_record_request():
    rec = RecordRequest("T2-channel-overtaking-v1", "trace", 0, mcap="/x/b.mcap")
    ctx = RunContext(transcript="/x/t.jsonl", timeout_s=3.0, retries=0, record=rec)
    back = pickle.loads(pickle.dumps(ctx))
    assert back == ctx and back.record_for("T2-channel-overtaking-v1", "trace", 0) == rec
    assert back.record_for("T2-channel-overtaking-v1", "trace", 1) is None
    assert back.record_for("T2-channel-overtaking-v1", "cv", 0) is None


def test_make_proposer_takes_the_context_before_the_environment(clean_env, monkeypatch):
    ctx = RunContext(timeout_s=7.0, retries=1)
    p = make_proposer("openai:m", base_url="http://127.0.0.1:9/v1", context=ctx)
    assert (p.timeout_s, p.retry.max_retries) == (7.0, 1)
    # The environment (what a user sets) fills only what the context leaves unset ...
    monkeypatch.setenv("TRACE_FORECAST_VLM_TIMEOUT_S", "2.5")
    monkeypatch.setenv("TRACE_FORECAST_VLM_RETRIES", "0")
    p = make_proposer("openai:m", base_url="http://127.0.0.1:9/v1", context=RunContext(retries=2))
    assert (p.timeout_s, p.retry.max_retries) == (2.5, 2)
    # ... and explicit arguments beat both.
    p = make_proposer("openai:m", base_url="http://127.0.0.1:9/v1", timeout_s=9, context=ctx)
    assert p.timeout_s == 9


def test_make_proposer_records_to_the_contexts_transcript(clean_env, tmp_path):
    ctx = RunContext(transcript=str(tmp_path / "t.jsonl"), vlm_cache=str(tmp_path / "c"))
    p = make_proposer("openai:m", base_url="http://127.0.0.1:9/v1", context=ctx)
    assert p.transcript is not None and Path(p.transcript.path) == tmp_path / "t.jsonl"
    assert p.cache is not None and Path(p.cache.root) == tmp_path / "c"


# --- the CLI passes it down and leaves the environment alone --------------------------------
def test_run_passes_its_options_in_a_context(clean_env, tmp_path, monkeypatch):
    seen = {}

    def fake_run_episode(task, **kw):
        seen.update(kw)
        return {"updates": [], "task": task}

    monkeypatch.setattr("trace_forecast.bench.single.run_episode", fake_run_episode)
    args = ["run", "T1", "--method", "cv", "--out", str(tmp_path / "o"), "--json"]
    args += ["--transcript", str(tmp_path / "t.jsonl"), "--timeout-s", "7", "--retries", "1"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    ctx = seen["context"]
    assert isinstance(ctx, RunContext)
    assert (ctx.transcript, ctx.timeout_s, ctx.retries) == (str(tmp_path / "t.jsonl"), 7.0, 1)
    assert not any(name in os.environ for name in ENV_NAMES)


def test_bench_passes_options_and_record_in_a_context(clean_env, tmp_path, monkeypatch):
    seen = {}

    def fake_run_bench(cfg, **kw):
        seen.update(kw, cfg=cfg)
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table1_coverage.md").write_text("table\n")
        (tmp_path / "b.mcap").write_text("")  # what the worker would have written
        return out

    monkeypatch.setattr("trace_forecast.bench.runner.run_bench", fake_run_bench)
    args = ["bench", "--tasks", "T1", "--methods", "cv", "--runs", "1", "--out", str(tmp_path)]
    args += ["--retries", "2", "--record", "T1:cv:0", "--mcap", str(tmp_path / "b.mcap")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    ctx = seen["context"]
    assert ctx.retries == 2 and ctx.timeout_s is None
    assert ctx.record == RecordRequest("T1-head-on-v1", "cv", 0, mcap=str(tmp_path / "b.mcap"))
    assert not any(name in os.environ for name in ENV_NAMES)


# --- the bench's worker processes receive it -----------------------------------------------------
def ctx_toolkit():
    """The fake toolkit whose make_proposer notes (in the context's transcript) which context
    reached it, from whichever process it runs in."""

    def make_proposer(spec, base_url=None, seed=0, context=None):
        if context is not None:
            with open(context.transcript, "a") as f:
                f.write(json.dumps({"pid": os.getpid(), "retries": context.retries}) + "\n")
        return fakes.FakeProposer(seed)

    return replace(fakes.fake_toolkit(), make_proposer=make_proposer)


@pytest.mark.parametrize("workers", [1, 2])
def test_bench_workers_get_the_context(tmp_path, workers):
    from trace_forecast.bench.runner import BenchConfig, run_bench

    tr = tmp_path / "seen.jsonl"
    cfg = BenchConfig(
        tasks=("T1",),
        methods=("cot", "cv"),
        runs=2,
        workers=workers,
        updates=1,
        out=str(tmp_path / "bench"),
        toolkit="test_seams_context:ctx_toolkit",
        figures=False,
    )
    run_bench(cfg, progress=False, report=False, context=RunContext(transcript=str(tr), retries=3))
    lines = [json.loads(x) for x in tr.read_text().splitlines()]
    # One generator method × two runs: one proposer each, every one made with the context.
    assert [x["retries"] for x in lines] == [3, 3]
    if workers == 2:
        assert os.getpid() not in {x["pid"] for x in lines}


# --- names are checked before any computation ----------------------------------------------------
@pytest.mark.parametrize(
    ("args", "where"),
    [
        (["run", "T4", "--method", "tott"], "--method"),
        (["run", "T4", "--method", "tot", "--vlm", "gemini:x"], "--vlm"),
        (["bench", "--methods", "cv,tott"], "--methods"),
        (["bench", "--vlm", "opena:x"], "--vlm"),
        (["propose", "T4", "--vlm", "nope"], "--vlm"),
    ],
)
def test_a_bad_name_fails_before_anything_is_loaded(args, where, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("a scenario was loaded before the names were checked")

    monkeypatch.setattr("trace_forecast.scenario.registry.make_scenario", boom)
    monkeypatch.setattr("trace_forecast.bench.toolkit.default_toolkit", boom)
    monkeypatch.setattr("trace_forecast.bench.toolkit._RESOLVED", {})
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "o")])
    # main() turns an InputError into exit code 3 and one line (errors.EXIT_CODES).
    assert isinstance(r.exception, InputError), r.output
    assert str(r.exception).startswith(where) and "unknown" in str(r.exception)

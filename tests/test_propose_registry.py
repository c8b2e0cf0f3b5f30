"""make_proposer: specs, lazy imports, registration, clear errors; retry and budget arithmetic."""

from __future__ import annotations

import random
import subprocess
import sys

import pytest

from trace_forecast.core import Proposer, Usage
from trace_forecast.errors import BackendError, BudgetExceeded, MissingExtra
from trace_forecast.propose import RunBudget, make_proposer, register, registered
from trace_forecast.propose.budget import cost_usd
from trace_forecast.propose.retry import (
    RetryDecision,
    RetryPolicy,
    call_with_retries,
    parse_retry_after,
)


def test_specs_build_the_right_backends(tmp_path):
    o = make_proposer("openai:gpt-4o", base_url="http://127.0.0.1:1/v1")
    a = make_proposer("anthropic:claude-sonnet-4-5")
    assert (o.name, a.name) == ("openai:gpt-4o", "anthropic:claude-sonnet-4-5")
    assert isinstance(o, Proposer) and isinstance(a, Proposer)
    (tmp_path / "t.jsonl").write_text("")
    r = make_proposer(f"replay:{tmp_path / 't.jsonl'}")
    assert r.name.startswith("replay:") and isinstance(r, Proposer)


def test_offline_is_built_with_the_seed():
    p = make_proposer("offline", seed=3)
    assert p.name.startswith("offline") and isinstance(p, Proposer)


def test_unknown_and_incomplete_specs():
    with pytest.raises(BackendError, match="unknown proposer 'gemini:x'"):
        make_proposer("gemini:x")
    with pytest.raises(BackendError, match="needs a model name"):
        make_proposer("openai")


def test_register_twice_is_harmless_and_conflicts_are_errors():
    ep = "trace_forecast.propose.backends.openai_compat:OpenAICompatProposer"
    register("openai", ep)
    register("openai", ep)
    assert "openai" in registered()
    with pytest.raises(BackendError, match="already registered"):
        register("openai", "somewhere:Else")


def test_importing_the_package_loads_no_sdk():
    code = (
        "import sys, trace_forecast, trace_forecast.propose as p; p.make_proposer('openai:m', "
        "base_url='http://x/v1'); bad = [m for m in ('openai', 'anthropic', 'matplotlib', 'torch') "
        "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_missing_sdk_is_a_missing_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "openai", None)  # makes `import openai` fail
    p = make_proposer("openai:m", base_url="http://127.0.0.1:1/v1")
    with pytest.raises(MissingExtra, match=r"pip install 'trace-forecast\[vlm\]'"):
        p._create_client()
    from vlm_servers import make_request

    with pytest.raises(MissingExtra):  # through propose too, not wrapped in a BackendError
        p.propose(make_request())


def test_retry_after_parsing():
    assert parse_retry_after({"Retry-After": "3"}) == 3.0
    assert parse_retry_after({"retry-after-ms": "250"}) == 0.25
    assert parse_retry_after({"Retry-After": "Wed, 21 Oct 2015 07:28:00 GMT"}) == 0.0  # past
    assert parse_retry_after({"x": "1"}) is None and parse_retry_after(None) is None


def test_backoff_is_exponential_jittered_capped_and_bounded():
    policy = RetryPolicy(max_retries=3, base_delay_s=1.0, max_delay_s=4.0)
    sleeps: list[float] = []
    calls = []

    def fail():
        calls.append(1)
        raise TimeoutError

    with pytest.raises(TimeoutError):
        call_with_retries(
            fail,
            lambda e: RetryDecision(True, None, "connection"),
            policy,
            rng=random.Random(0),
            sleep=sleeps.append,
        )
    assert len(calls) == 4 and len(sleeps) == 3
    for i, s in enumerate(sleeps):
        assert 0.0 <= s <= min(4.0, 2.0**i)
    # Retry-After wins over a shorter backoff; a non-retryable error is not retried.
    d = RetryDecision(True, 2.5, "status.429")
    assert policy.delay_s(0, d, random.Random(0)) == 2.5
    calls.clear()
    with pytest.raises(TimeoutError):
        call_with_retries(fail, lambda e: RetryDecision(False), policy, sleep=sleeps.append)
    assert len(calls) == 1


def test_costs_from_the_price_table():
    assert cost_usd("gpt-4o", 1_000_000, 0) == pytest.approx(2.50)
    assert cost_usd("gpt-4o-mini-2024-07-18", 1_000_000, 1_000_000) == pytest.approx(0.75)
    assert cost_usd("claude-sonnet-4-5", 1000, 1000) == pytest.approx(0.018)
    assert cost_usd("gpt-4o", 10**6, 10**6, base_url="http://localhost:8000/v1") == 0.0
    assert cost_usd("llava:13b", 10**6, 10**6) == 0.0


def test_budget_reserve_commit_release():
    b = RunBudget(max_calls=2, max_tokens=1000)
    b.reserve(600)
    with pytest.raises(BudgetExceeded, match="max_tokens=1000"):
        b.reserve(500)  # 600 reserved + 500 > 1000
    b.commit(600, Usage(calls=1, input_tokens=100, output_tokens=50))
    b.reserve(800)  # 150 used + 800 <= 1000
    b.release(800)
    b.reserve(10)
    b.commit(10, Usage(calls=1))
    with pytest.raises(BudgetExceeded, match="max_calls=2"):
        b.reserve(1)
    assert b.used.calls == 2 and b.used.tokens == 150
    assert RunBudget.coerce({"max_calls": 3}).max_calls == 3


def test_cache_and_transcript_default_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("TRACE_FORECAST_VLM_CACHE", str(tmp_path / "c"))
    monkeypatch.setenv("TRACE_FORECAST_VLM_TRANSCRIPT", str(tmp_path / "t.jsonl"))
    p = make_proposer("openai:m", base_url="http://127.0.0.1:1/v1")
    assert p.cache.root == tmp_path / "c" and p.transcript.path == tmp_path / "t.jsonl"
    q = make_proposer("openai:m", base_url="http://127.0.0.1:1/v1", cache_dir=tmp_path / "x")
    assert q.cache.root == tmp_path / "x"


def test_output_cap_grows_with_the_answer_size():
    from trace_forecast.propose.vlm import output_cap

    assert output_cap(1, 31) == 2048  # floor
    assert output_cap(16, 31) == int(1.25 * (16 * 340 + 400))  # 7300
    assert output_cap(64, 31) == 16384  # ceiling

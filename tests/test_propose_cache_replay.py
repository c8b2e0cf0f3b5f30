"""Response cache, transcripts, replay, budgets, and that no written file holds the API key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import vlm_servers
from trace_forecast.errors import BackendError, BudgetExceeded
from trace_forecast.propose import RunBudget, make_proposer
from trace_forecast.propose.budget import estimate_tokens
from trace_forecast.propose.transcript import read_transcript, render_messages
from vlm_servers import (
    FAKE_KEY,
    Reply,
    anthropic_body,
    good_answer,
    make_request,
    memory_with_examples,
    openai_body,
)

# Fixtures shared through tests/vlm_servers.py (conftest.py belongs to everyone).
vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


def answering(server):
    """Every request gets a distinct good answer (its k trajectories fan by the request count)."""

    def reply(rec):
        a = good_answer(k=3)
        a["rationale"] = f"answer {len(server.requests)}"
        return Reply(200, openai_body(json.dumps(a)))

    server.default = reply


def oa(server, **kw):
    kw.setdefault("retry_base_delay_s", 0.01)
    return make_proposer("openai:fake-model", base_url=server.base_url, **kw)


def test_cache_hit_sends_no_second_request(vlm_server, fake_key, tmp_path):
    answering(vlm_server)
    req = make_request(memory=memory_with_examples())
    a = oa(vlm_server, cache_dir=tmp_path / "cache").propose(req)
    b = oa(vlm_server, cache_dir=tmp_path / "cache").propose(req)  # a fresh proposer, same dir
    assert len(vlm_server.requests) == 1
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    assert a.rationale == b.rationale
    assert (a.usage.cache_hits, b.usage.cache_hits) == (0, 1)
    assert b.usage.tokens == a.usage.tokens and b.usage.cost_usd == 0.0


@pytest.mark.parametrize(
    "change",
    [{"temperature": 0.1}, {"seed": 5}, {"max_output_tokens": 100}, {"image": False}],
    ids=["temperature", "seed", "max_tokens", "no-image"],
)
def test_what_changes_the_answer_changes_the_key(vlm_server, fake_key, tmp_path, change):
    answering(vlm_server)
    oa(vlm_server, cache_dir=tmp_path).propose(make_request())
    oa(vlm_server, cache_dir=tmp_path, **change).propose(make_request())
    assert len(vlm_server.requests) == 2


def test_key_follows_what_is_sent(vlm_server, fake_key, tmp_path):
    answering(vlm_server)
    p = oa(vlm_server, cache_dir=tmp_path)
    p.propose(make_request(round_index=0))
    p.propose(make_request(round_index=1))  # the tot prompt does not show the round: same text
    assert len(vlm_server.requests) == 1
    p.propose(make_request(strategy="trace", round_index=1))  # the trace prompt does
    p.propose(make_request(strategy="trace", round_index=2))
    p.propose(make_request(k=2))
    p.propose(make_request(seed=1))
    assert len(vlm_server.requests) == 5


def test_transcript_replays_exactly(vlm_server, fake_key, tmp_path):
    answering(vlm_server)
    path = tmp_path / "run.jsonl"
    live = oa(vlm_server, transcript=path)
    mem = memory_with_examples()
    reqs = [make_request(strategy="trace", round_index=i, memory=mem) for i in range(3)]
    reqs.append(reqs[0])  # the same request twice: answers come back in recorded order
    recorded = [live.propose(r) for r in reqs]
    assert len(vlm_server.requests) == 4
    rep = make_proposer("replay:" + str(path))
    # Replay in a different order: lookup is by request, not by position.
    order = [2, 0, 1, 3]
    replayed = {i: rep.propose(reqs[i]) for i in order}
    for i, r in enumerate(recorded):
        np.testing.assert_array_equal(replayed[i].trajectories, r.trajectories)
        assert replayed[i].rationale == r.rationale
        assert replayed[i].usage.tokens == r.usage.tokens
    assert replayed[0].rationale.startswith("answer 1") and replayed[3].rationale.startswith(
        "answer 4"
    )
    assert len(vlm_server.requests) == 4  # replay never calls the server
    with pytest.raises(BackendError, match=r"no \(more\) recorded answers.*round 7"):
        rep.propose(make_request(round_index=7))
    lines = read_transcript(path)
    assert all(line["prompt"] == {"name": "trace", "version": "1"} for line in lines)
    assert {"time", "proposer", "model", "messages", "image_sha256", "usage", "latency_s"} <= set(
        lines[0]
    )


def test_replay_kwarg_and_missing_file(tmp_path):
    with pytest.raises(BackendError, match="cannot read transcript"):
        make_proposer("openai:x", replay=tmp_path / "nope.jsonl")


def test_budget_max_calls_stops_before_the_call(vlm_server, fake_key):
    answering(vlm_server)
    budget = RunBudget(max_calls=2)
    p = oa(vlm_server, budget=budget)
    p.propose(make_request(seed=1))
    p.propose(make_request(seed=2))
    with pytest.raises(BudgetExceeded, match="max_calls=2"):
        p.propose(make_request(seed=3))
    assert len(vlm_server.requests) == 2
    assert budget.used.calls == 2 and budget.used.tokens == 2 * 180


def test_budget_max_tokens_counts_the_worst_case_of_the_next_call(vlm_server, fake_key):
    answering(vlm_server)
    req = make_request()
    _, _, system, user = render_messages(req)
    worst = estimate_tokens(system + user, n_images=1) + 512  # what one call may use at most
    # Room for exactly one worst case plus 179 tokens: after a call that used 180, the next
    # worst case no longer fits and is refused before it is sent.
    budget = RunBudget(max_tokens=worst + 179)
    p = oa(vlm_server, budget=budget, max_output_tokens=512)
    p.propose(req)  # the server reports 180 tokens
    assert budget.used.tokens == 180
    with pytest.raises(BudgetExceeded, match=f"max_tokens={worst + 179}"):
        p.propose(make_request(seed=1))
    assert len(vlm_server.requests) == 1
    # A budget one token short of a single worst case refuses the very first call.
    with pytest.raises(BudgetExceeded):
        oa(vlm_server, budget=RunBudget(max_tokens=worst - 1), max_output_tokens=512).propose(req)
    assert len(vlm_server.requests) == 1


def test_budget_is_shared_and_counts_cache_hits(vlm_server, fake_key, tmp_path):
    answering(vlm_server)
    budget = RunBudget(max_calls=2)
    oa(vlm_server, budget=budget, cache_dir=tmp_path).propose(make_request())
    oa(vlm_server, budget=budget, cache_dir=tmp_path).propose(make_request())
    assert budget.used.calls == 2 and budget.used.cache_hits == 1
    with pytest.raises(BudgetExceeded):
        oa(vlm_server, budget=budget, cache_dir=tmp_path).propose(make_request())


def test_no_written_file_contains_the_api_key(vlm_server, fake_key, tmp_path):
    answering(vlm_server)
    anth = make_proposer(
        "anthropic:fake-claude",
        base_url=vlm_server.anthropic_base_url,
        transcript=tmp_path / "a.jsonl",
        cache_dir=tmp_path / "cache",
        api_key_env="MY_VLM_KEY",
    )
    oa(vlm_server, transcript=tmp_path / "t.jsonl", cache_dir=tmp_path / "cache").propose(
        make_request()
    )
    vlm_server.default = None
    vlm_server.script = [
        Reply(401, {"error": {"message": "bad key"}}),
        Reply(200, anthropic_body(tool_input=good_answer())),
        Reply(200, openai_body("garbage")),
    ]
    with pytest.raises(BackendError) as e:
        oa(vlm_server, transcript=tmp_path / "t.jsonl").propose(make_request(seed=9))
    assert FAKE_KEY not in str(e.value)
    anth.propose(make_request())
    oa(vlm_server, transcript=tmp_path / "t.jsonl").propose(make_request(seed=10))
    # The URL may carry credentials too: they are stripped before recording.
    url = vlm_server.base_url.replace("http://", f"http://user:{FAKE_KEY}@")
    vlm_server.script = [Reply(200, openai_body(json.dumps(good_answer())))]
    make_proposer("openai:fake-model", base_url=url, transcript=tmp_path / "u.jsonl").propose(
        make_request(seed=11)
    )
    files = [p for p in Path(tmp_path).rglob("*") if p.is_file()]
    assert len(files) >= 5  # three transcripts and cache entries
    for f in files:
        assert FAKE_KEY.encode() not in f.read_bytes(), f
    assert all(r.headers.get("authorization") for r in vlm_server.requests)  # the key was sent

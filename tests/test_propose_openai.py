"""openai:MODEL against a real local HTTP server: what is sent, retries, timeouts, fallbacks."""

from __future__ import annotations

import base64
import json
import threading
import time

import numpy as np
import pytest

import vlm_servers
from trace_forecast.errors import BackendError
from trace_forecast.propose import make_proposer
from trace_forecast.propose.parse import ANSWER_SCHEMA
from trace_forecast.propose.transcript import read_transcript
from vlm_servers import FAKE_KEY, Reply, good_answer, make_request, openai_body

# Fixtures shared through tests/vlm_servers.py (conftest.py belongs to everyone).
vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


def proposer(server, tmp_path=None, **kw):
    kw.setdefault("retry_base_delay_s", 0.01)
    kw.setdefault("timeout_s", 10)
    if tmp_path is not None:
        kw.setdefault("transcript", tmp_path / "transcript.jsonl")
    return make_proposer("openai:fake-model", base_url=server.base_url, **kw)


def ok(text=None):
    return Reply(200, openai_body(text if text is not None else json.dumps(good_answer())))


def test_well_formed_answer_and_what_the_request_carries(vlm_server, fake_key, tmp_path):
    vlm_server.script = [ok()]
    p = proposer(vlm_server, tmp_path)
    prop = p.propose(make_request(k=3))
    assert prop.proposer == "openai:fake-model"
    assert prop.trajectories.shape == (3, 31, 4)
    assert prop.dropped == {}
    assert prop.usage.calls == 1 and prop.usage.tokens == 180 and prop.usage.cost_usd == 0.0
    (req,) = vlm_server.requests
    assert req.path == "/v1/chat/completions"
    assert req.headers["authorization"] == f"Bearer {FAKE_KEY}"
    body = req.body
    assert body["model"] == "fake-model" and body["max_tokens"] == 2048  # output_cap(3, 31)
    user = body["messages"][1]["content"]
    image = next(c for c in user if c["type"] == "image_url")["image_url"]["url"]
    assert image.startswith("data:image/png;base64,")
    assert base64.b64decode(image.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Map bounds: x in [0.0, 300.0] m" in user[0]["text"]
    rf = body["response_format"]
    assert rf["type"] == "json_schema" and rf["json_schema"]["schema"] == ANSWER_SCHEMA
    (line,) = read_transcript(tmp_path / "transcript.jsonl")
    assert line["prompt"] == {"name": "tot", "version": "1"}
    assert line["response_text"] == json.dumps(good_answer())
    assert line["cache_hit"] is False and line["image_sha256"]


@pytest.mark.parametrize(
    ("text", "shape", "dropped"),
    [
        (f"Here:\n```json\n{json.dumps(good_answer())}\n```\nhope it helps", 3, {}),
        ("I cannot do that {sorry}", 0, {"parse.malformed": 1}),
        (json.dumps(good_answer())[:-300], 2, {"parse.truncated": 1}),
    ],
    ids=["fence", "malformed", "truncated"],
)
def test_bad_answers_never_raise(vlm_server, fake_key, text, shape, dropped):
    vlm_server.script = [ok(text)]
    prop = proposer(vlm_server).propose(make_request(k=3))
    assert len(prop.trajectories) == shape
    assert prop.dropped == dropped


def test_offmap_and_nan_waypoints_are_dropped(vlm_server, fake_key):
    a = good_answer(k=3)
    a["trajectories"][0]["waypoints"][4] = [float("nan"), 1.0]  # json.dumps writes NaN
    a["trajectories"][1]["waypoints"][-1] = [350.0, 155.0]
    vlm_server.script = [ok(json.dumps(a))]
    prop = proposer(vlm_server).propose(make_request(k=3))
    assert len(prop.trajectories) == 1
    assert prop.dropped == {"parse.nonfinite": 1, "parse.offmap": 1}


def test_429_then_200_honours_retry_after(vlm_server, fake_key):
    vlm_server.script = [
        Reply(429, {"error": {"message": "slow down"}}, {"retry-after": "1"}),
        ok(),
    ]
    t = time.perf_counter()
    prop = proposer(vlm_server).propose(make_request())
    assert time.perf_counter() - t >= 1.0  # waited as told, not the 10 ms backoff
    assert len(vlm_server.requests) == 2
    assert prop.trajectories.shape == (3, 31, 4)


def test_5xx_retries_are_bounded(vlm_server, fake_key):
    vlm_server.default = lambda rec: Reply(503, {"error": {"message": "down"}})
    p = proposer(vlm_server, max_retries=2, max_consecutive_failures=2)
    prop = p.propose(make_request(k=4))
    assert len(vlm_server.requests) == 3  # first attempt + 2 retries
    assert prop.trajectories.shape == (0, 31, 4)
    assert prop.dropped == {"backend.status": 4}
    with pytest.raises(BackendError, match="2 calls in a row failed"):
        p.propose(make_request(k=4))


def test_slow_answer_past_the_timeout(vlm_server, fake_key, tmp_path):
    vlm_server.default = lambda rec: Reply(200, openai_body("{}"), delay_s=1.5)
    p = proposer(vlm_server, tmp_path, timeout_s=0.3, max_retries=1)
    t = time.perf_counter()
    prop = p.propose(make_request(k=2))
    assert time.perf_counter() - t < 1.4  # gave up on each attempt at the timeout
    assert len(vlm_server.requests) == 2
    assert prop.dropped == {"backend.timeout": 2} and len(prop.trajectories) == 0
    (line,) = read_transcript(tmp_path / "transcript.jsonl")
    assert line["response_text"] is None and line["error"].startswith("timeout")


def test_auth_error_raises_at_once_with_a_hint(vlm_server, fake_key):
    vlm_server.script = [Reply(401, {"error": {"message": "invalid api key"}})]
    with pytest.raises(BackendError, match=r"invalid api key.*OPENAI_API_KEY"):
        proposer(vlm_server).propose(make_request())
    assert len(vlm_server.requests) == 1


def test_schema_rejected_with_400_falls_back_and_remembers(vlm_server, fake_key):
    def answer(rec):
        if "response_format" in rec.body:
            return Reply(400, {"error": {"message": "response_format not supported"}})
        return ok()

    vlm_server.default = answer
    p = proposer(vlm_server)
    assert len(p.propose(make_request(seed=1)).trajectories) == 3
    assert len(p.propose(make_request(seed=2)).trajectories) == 3
    sent = ["response_format" in r.body for r in vlm_server.requests]
    assert sent == [True, False, False]  # asked once, then plain text from then on


def test_concurrency_limit(vlm_server, fake_key):
    vlm_server.default = lambda rec: Reply(200, openai_body(json.dumps(good_answer())), delay_s=0.2)
    p = proposer(vlm_server, max_concurrency=2)
    results = []
    threads = [
        threading.Thread(target=lambda s=s: results.append(p.propose(make_request(seed=s))))
        for s in range(6)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 6 and all(len(r.trajectories) == 3 for r in results)
    assert vlm_server.max_in_flight == 2


def test_custom_key_variable_and_local_dummy_key(vlm_server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.setenv("MY_VLM_KEY", "sk-custom-var")
    vlm_server.script = [ok(), ok()]
    proposer(vlm_server, api_key_env="MY_VLM_KEY").propose(make_request())
    proposer(vlm_server).propose(make_request())  # local server, no key set: a dummy
    auth = [r.headers["authorization"] for r in vlm_server.requests]
    assert auth[0] == "Bearer sk-custom-var" and auth[1].startswith("Bearer sk-no-key")


def test_hosted_api_without_key_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    p = make_proposer("openai:gpt-4o")
    with pytest.raises(BackendError, match="set the environment variable OPENAI_API_KEY"):
        p.propose(make_request())


def test_proposals_are_finite_and_start_at_the_node(vlm_server, fake_key):
    vlm_server.script = [ok()]
    req = make_request()
    prop = proposer(vlm_server).propose(req)
    assert np.isfinite(prop.trajectories).all()
    np.testing.assert_array_equal(prop.trajectories[:, 0], np.repeat(req.node[-1:], 3, axis=0))

"""anthropic:MODEL against a real local HTTP server (POST /v1/messages)."""

from __future__ import annotations

import base64
import json

import pytest

import vlm_servers
from trace_forecast.errors import BackendError
from trace_forecast.propose import make_proposer
from trace_forecast.propose.parse import ANSWER_SCHEMA
from vlm_servers import FAKE_KEY, Reply, anthropic_body, good_answer, make_request

# Fixtures shared through tests/vlm_servers.py (conftest.py belongs to everyone).
vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


def proposer(server, **kw):
    kw.setdefault("retry_base_delay_s", 0.01)
    kw.setdefault("timeout_s", 10)
    return make_proposer("anthropic:fake-claude", base_url=server.anthropic_base_url, **kw)


def test_tool_answer_and_what_the_request_carries(vlm_server, fake_key):
    vlm_server.script = [Reply(200, anthropic_body(tool_input=good_answer()))]
    prop = proposer(vlm_server).propose(make_request(k=3, strategy="trace"))
    assert prop.proposer == "anthropic:fake-claude"
    assert prop.trajectories.shape == (3, 31, 4) and prop.dropped == {}
    assert prop.usage.input_tokens == 120 and prop.usage.output_tokens == 60
    (req,) = vlm_server.requests
    assert req.path == "/v1/messages"
    # This SDK version sends the key as a bearer token; older ones as x-api-key.
    sent = req.headers.get("x-api-key") or req.headers["authorization"].removeprefix("Bearer ")
    assert sent == FAKE_KEY
    body = req.body
    assert (
        body["model"] == "fake-claude"
        and "Scenario T3" in body["messages"][0]["content"][1]["text"]
    )
    assert "tree of thought" in body["system"]
    img = body["messages"][0]["content"][0]
    assert img["type"] == "image" and img["source"]["media_type"] == "image/png"
    assert base64.b64decode(img["source"]["data"])[:4] == b"\x89PNG"
    (tool,) = body["tools"]
    assert tool["input_schema"] == ANSWER_SCHEMA
    assert body["tool_choice"] == {"type": "tool", "name": tool["name"]}


def test_text_answer_in_a_fence(vlm_server, fake_key):
    text = "Reasoning first.\n```json\n" + json.dumps(good_answer(k=2)) + "\n```"
    vlm_server.script = [Reply(200, anthropic_body(text=text))]
    prop = proposer(vlm_server).propose(make_request(k=2))
    assert prop.trajectories.shape == (2, 31, 4)


def test_overloaded_529_then_200(vlm_server, fake_key):
    vlm_server.script = [
        Reply(529, {"type": "error", "error": {"type": "overloaded_error", "message": "busy"}}),
        Reply(200, anthropic_body(tool_input=good_answer())),
    ]
    prop = proposer(vlm_server).propose(make_request())
    assert len(vlm_server.requests) == 2 and len(prop.trajectories) == 3


def test_tools_rejected_with_400_fall_back_to_text(vlm_server, fake_key):
    def answer(rec):
        if "tools" in rec.body:
            return Reply(
                400,
                {
                    "type": "error",
                    "error": {"type": "invalid_request_error", "message": "no tools"},
                },
            )
        return Reply(200, anthropic_body(text=json.dumps(good_answer())))

    vlm_server.default = answer
    p = proposer(vlm_server)
    assert len(p.propose(make_request(seed=1)).trajectories) == 3
    assert len(p.propose(make_request(seed=2)).trajectories) == 3
    assert ["tools" in r.body for r in vlm_server.requests] == [True, False, False]


def test_timeout_gives_an_empty_proposal(vlm_server, fake_key):
    vlm_server.default = lambda rec: Reply(200, anthropic_body(text="{}"), delay_s=1.0)
    prop = proposer(vlm_server, timeout_s=0.2, max_retries=0).propose(make_request(k=3))
    assert prop.dropped == {"backend.timeout": 3}


def test_permission_error_raises(vlm_server, fake_key):
    vlm_server.script = [
        Reply(403, {"type": "error", "error": {"type": "permission_error", "message": "forbidden"}})
    ]
    with pytest.raises(BackendError, match="forbidden"):
        proposer(vlm_server).propose(make_request())

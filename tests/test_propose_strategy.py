"""No answer crashes a run: a tree-of-thought update over a VLM that answers badly half the time."""

from __future__ import annotations

import itertools
import json

import numpy as np

import vlm_servers
from trace_forecast.propose import make_proposer
from vlm_servers import Reply, make_request, openai_body, straight

# Fixtures shared through tests/vlm_servers.py (conftest.py belongs to everyone).
vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key


def _answers():
    """Cycle: good, malformed, truncated, NaN, off-map, 503 (retried), fenced good."""

    def good(n, k):
        return {
            "rationale": "west",
            "trajectories": [
                {"label": "on", "waypoints": straight((262.0, 155.0), np.pi + d, 0.8, n, 2.0)}
                for d in np.linspace(-0.05, 0.05, k)
            ],
        }

    def make(kind, body):
        n = body.get("_n", 31)
        if kind == "good":
            return Reply(200, openai_body(json.dumps(good(n, 3))))
        if kind == "malformed":
            return Reply(200, openai_body("I'd rather not {say}."))
        if kind == "truncated":
            return Reply(200, openai_body(json.dumps(good(n, 3))[:-100]))
        if kind == "nan":
            a = good(n, 2)
            a["trajectories"][0]["waypoints"][2] = [float("nan"), 0.0]
            return Reply(200, openai_body(json.dumps(a)))
        if kind == "offmap":
            return Reply(200, openai_body(json.dumps(good(n, 1)).replace("262.0", "-50.0", 1)))
        if kind == "503":
            return Reply(503, {"error": {"message": "busy"}})
        return Reply(200, openai_body("```json\n" + json.dumps(good(n, 2)) + "\n```"))

    return itertools.cycle(
        ["good", "malformed", "truncated", "nan", "offmap", "503", "fenced"]
    ), make


def test_tot_update_survives_every_kind_of_bad_answer(vlm_server, fake_key, tmp_path):
    import trace_forecast.world as world_mod
    from trace_forecast.reasoning import registry as reasoning
    from trace_forecast.reasoning.base import UpdateContext

    kinds, make = _answers()

    def reply(rec):
        text = rec.body["messages"][1]["content"][0]["text"]
        n = int(text.split(" waypoints including the start")[0].split("(")[-1])
        return make(next(kinds), {"_n": n})

    vlm_server.default = reply
    req = make_request()
    prop = make_proposer(
        "openai:fake-model",
        base_url=vlm_server.base_url,
        retry_base_delay_s=0.01,
        transcript=tmp_path / "t.jsonl",
        image=False,  # rendering every node's scene would dominate; images are tested elsewhere
    )
    world = world_mod.WorldModel(req.scenario)
    strategy = reasoning.make_strategy("tot", world=world, proposer=prop)
    ctx = UpdateContext(
        scenario=req.scenario,
        estimate=req.estimate,
        observer_state=req.observer_state,
        observations=req.observations,
        update_index=1,
        seed=0,
    )
    result = strategy.update(ctx)
    assert result.calls >= 3
    assert len(vlm_server.requests) > result.calls  # the 503s were retried
    assert result.hypotheses.ndim == 3 and result.hypotheses.shape[1:] == (31, 4)
    assert np.isfinite(result.hypotheses).all()

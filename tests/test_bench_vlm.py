"""One strategy end to end through the OpenAI-compatible backend against a local test server."""

from __future__ import annotations

import json
import math

import numpy as np

from test_reasoning_fakes import FakeEpisode, fake_toolkit
from trace_forecast.bench.episode import run_method_episode
from trace_forecast.bench.toolkit import _make_proposer
from trace_forecast.scenario.registry import make_scenario
from vlm_servers import Reply, fake_key, openai_body, straight, vlm_server  # noqa: F401


def test_cot_through_the_openai_backend(vlm_server, fake_key):  # noqa: F811
    sc = make_scenario("T1")
    ep = FakeEpisode(sc, 0)
    starts = [ep.estimate(j).state for j in range(len(ep.update_times_s))]
    answered = []

    def answer(rec):
        # One straight trajectory from the update's estimate, along its heading (in call order).
        s = starts[len(answered)]
        answered.append(rec)
        wp = straight(s[:2], float(s[2]), float(s[3]), sc.n_steps + 1, sc.dt_s)
        text = json.dumps(
            {
                "rationale": "keeps its course",
                "trajectories": [{"label": "straight", "waypoints": wp}],
            }
        )
        return Reply(200, openai_body(text, prompt_tokens=100, completion_tokens=50))

    vlm_server.default = answer
    tk = fake_toolkit()
    from dataclasses import replace

    tk = replace(tk, make_proposer=_make_proposer)  # the real registry → openai_compat backend
    run = run_method_episode(
        "T1", "cot", 0, vlm="openai:fake-model", base_url=vlm_server.base_url, toolkit=tk, keep=True
    )
    assert len(vlm_server.requests) == len(starts) == len(run.rows)
    assert all(r.path == "/v1/chat/completions" for r in vlm_server.requests)
    for row, rec, s in zip(run.rows, run.records, starts, strict=True):
        assert row["proposer"] == "openai:fake-model"
        assert row["calls"] == 1 and row["tokens"] == 150
        h = rec.result.hypotheses
        assert h.shape == (1, sc.n_steps + 1, 4)
        # What came back over HTTP is what the strategy returned: a straight line from ŝ.
        end = s[:2] + sc.n_steps * sc.dt_s * float(s[3]) * np.array(
            [math.cos(s[2]), math.sin(s[2])]
        )
        np.testing.assert_allclose(h[0, -1, :2], end, atol=0.01)
        assert row["generator_valid"] == int(rec.result.feasible.sum())

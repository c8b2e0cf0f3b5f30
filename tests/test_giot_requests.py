"""GIoT and CoT requests against a local OpenAI-compatible server (issue 12): every request fits
the output-token cap, every GIoT iteration sees its previous answer, the final set is N, and a
request without a previous answer keeps the cache keys it had before the field existed.

The server is real HTTP on 127.0.0.1 (tests/vlm_servers.py: the openai 3.x SDK cannot be mocked
at the transport); it answers as many trajectories as each request asks, different ones per call.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

import vlm_servers
from trace_forecast.propose import make_proposer
from trace_forecast.propose.budget import OUTPUT_TOKEN_CAP, max_k_under_cap
from trace_forecast.propose.context import downsample
from trace_forecast.propose.parse import ANSWER_SCHEMA
from trace_forecast.propose.transcript import fingerprint
from trace_forecast.reasoning import UpdateContext, make_strategy
from trace_forecast.reasoning.giot import giot_plan
from trace_forecast.world import WorldModel
from vlm_servers import Recorded, Reply, make_request, openai_body, straight

vlm_server = vlm_servers.vlm_server
fake_key = vlm_servers.fake_key

N_WAYPOINTS = 31  # T3: 30 steps of 2 s
_WANTED = re.compile(r"(\d+) continuation\(s\) wanted")


def asked_k(rec: Recorded) -> int:
    """The k a recorded request asked (the scene text states it)."""
    return int(_WANTED.search(user_text(rec)).group(1))


def user_text(rec: Recorded) -> str:
    return next(c["text"] for c in rec.body["messages"][1]["content"] if c["type"] == "text")


def answering_k(server) -> None:
    """Each call is answered with exactly the k it asked: a fan of headings, a speed per call (so
    that consecutive answers differ and a prompt showing the wrong one is caught)."""

    def reply(rec: Recorded) -> Reply:
        k, call = asked_k(rec), len(server.requests)
        speed = 0.5 + 0.02 * call
        trajs = [
            {
                "label": f"h{h:+.3f}",
                "waypoints": straight((262.0, 155.0), math.pi + h, speed, 31, 2.0),
            }
            for h in np.linspace(-0.25, 0.25, k)
        ]
        return Reply(
            200, openai_body(json.dumps({"rationale": f"call {call}", "trajectories": trajs}))
        )

    server.default = reply


class Recording:
    """Wraps the proposer: keeps every request and proposal; attributes fall through."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def propose(self, request):
        prop = self.inner.propose(request)
        self.calls.append((request, prop))
        return prop


def run(server, method: str, **proposer_kw):
    req = make_request()  # T3, target at (262, 155) heading west
    sc = req.scenario
    ctx = UpdateContext(sc, req.estimate, req.observer_state, req.observations, 1, seed=0)
    inner = make_proposer(
        "openai:fake-model",
        base_url=server.base_url,
        retry_base_delay_s=0.01,
        timeout_s=10,
        **proposer_kw,
    )
    prop = Recording(inner)
    result = make_strategy(method, world=WorldModel(sc), proposer=prop).update(ctx)
    return sc, result, prop.calls


def shown(trajectories: np.ndarray) -> list[str]:
    """The waypoint text of each trajectory as a prompt lists it (downsampled, 0.1 m)."""
    return [
        "[" + ", ".join(f"({x:.1f}, {y:.1f})" for x, y in downsample(t[:, :2])) + "]"
        for t in trajectories
    ]


CAPS = [None, 6000]  # the backend's default (16384), and a model with a smaller output cap


@pytest.mark.parametrize("cap", CAPS, ids=["default-cap", "cap-6000"])
@pytest.mark.parametrize("method", ["giot", "cot"])
def test_every_request_fits_the_output_cap(vlm_server, fake_key, method, cap):
    answering_k(vlm_server)
    sc, _, calls = run(vlm_server, method, max_output_tokens=cap)
    limit = cap or OUTPUT_TOKEN_CAP
    k_cap = max_k_under_cap(N_WAYPOINTS, limit)
    assert len(vlm_server.requests) == (sc.spec.evaluation.max_calls if method == "giot" else 1)
    for rec in vlm_server.requests:
        k, sent = asked_k(rec), rec.body["max_tokens"]
        assert 1 <= k <= k_cap and sent <= limit
        # What an answer of k trajectories needs (the estimate output_cap reserves) fits in it.
        assert 1.25 * (k * (10 * N_WAYPOINTS + 30) + 400) <= sent
        assert rec.body["response_format"]["json_schema"]["schema"] == ANSWER_SCHEMA
    assert all(q.k == asked_k(rec) for (q, _), rec in zip(calls, vlm_server.requests, strict=True))


@pytest.mark.parametrize("cap", CAPS, ids=["default-cap", "cap-6000"])
def test_giot_iterations_see_their_previous_answer_and_deliver_n(vlm_server, fake_key, cap):
    answering_k(vlm_server)
    sc, r, calls = run(vlm_server, "giot", max_output_tokens=cap)
    ev = sc.spec.evaluation
    k_cap = max_k_under_cap(N_WAYPOINTS, cap or OUTPUT_TOKEN_CAP)
    n_iter, n_final = giot_plan(ev.n_hypotheses, ev.max_calls, k_cap)
    assert n_final == math.ceil(ev.n_hypotheses / k_cap) and n_iter + n_final == ev.max_calls
    assert n_iter >= 1  # both caps leave room to iterate before concluding
    texts = [user_text(rec) for rec in vlm_server.requests]
    assert [q.round_index for q, _ in calls] == list(range(ev.max_calls))
    # The guided iterations do not conclude; the last n_final calls give the final set.
    assert [q.final_n for q, _ in calls] == [0] * n_iter + [ev.n_hypotheses] * n_final
    assert all("do not conclude yet" in t and "final set" not in t for t in texts[:n_iter])
    assert all("final set" in t and "do not conclude" not in t for t in texts[n_iter:])
    assert calls[0][0].previous is None and "previous answer" not in texts[0]
    given: list[np.ndarray] = []
    for i in range(1, ev.max_calls):
        q, _ = calls[i]
        if i <= n_iter:  # an iteration, or the concluding call: it sees the previous answer
            expect, where = calls[i - 1][1].trajectories, "Your previous answer was"
        else:  # a later part of the final set: it sees every part given so far
            expect, where = np.concatenate(given), f"Trajectories 1 to {len(np.concatenate(given))}"
        np.testing.assert_array_equal(q.previous, expect)
        assert where in texts[i]
        for line in shown(expect):
            assert line in texts[i]
        if i >= n_iter:
            given.append(calls[i][1].trajectories)
    final = np.concatenate(given)
    assert sum(q.k for q, _ in calls[n_iter:]) == ev.n_hypotheses == len(final)
    # The output is exactly the final set: N trajectories, nothing from the iterations.
    assert r.generated == ev.n_hypotheses and len(r.hypotheses) == ev.n_hypotheses
    d = np.abs(r.hypotheses[:, None, :, :2] - final[None, :, :, :2]).max(axis=(2, 3))
    assert np.all(d.min(axis=1) < 1e-9) and np.all(d.min(axis=0) < 1e-9)


# Keys of requests without a previous answer as the code before the field computed them (HEAD
# f44f41d: `fingerprint(make_request(...), seed=0)` under PYTHONPATH of that tree). They are the
# response cache's and the replay's keys: a changed one would orphan every recorded answer.
OLD_KEYS = {
    "tot": "5bcbc36e59cbd0edf3eae5408fdb2112745fbad191fb4586cb1cdb935a510b0b",
    "cot": "4cbbcd51c12f1e01436b1bad501cf926ec2aab0cd87f17e57bed4c42bb4d19b0",
    "trace": "ad0fca91d4c54c444521237d881804fd56202990003bd125cc676dae910499e9",
}


@pytest.mark.parametrize("strategy", sorted(OLD_KEYS))
def test_requests_without_previous_keep_their_old_keys(strategy):
    req = make_request(k=3, strategy=strategy, memory=vlm_servers.memory_with_examples())
    assert req.previous is None and req.final_n == 0
    assert fingerprint(req, 0).request_key == OLD_KEYS[strategy]


def test_the_previous_answer_is_part_of_the_giot_key():
    req = make_request(k=3, strategy="giot", round_index=1)
    prev = calls_free_answer()
    moved = prev.copy()
    moved[:, 1:, 1] += 5.0  # the same count and speeds, 5 m further north
    keys = {
        fingerprint(req, 0).request_key,
        fingerprint(dataclasses.replace(req, previous=prev), 0).request_key,
        fingerprint(dataclasses.replace(req, previous=moved), 0).request_key,
        fingerprint(dataclasses.replace(req, previous=prev, final_n=64), 0).request_key,
    }
    assert len(keys) == 4


def calls_free_answer() -> np.ndarray:
    """Two westward trajectories ``(2, 31, 4)`` of different speeds."""
    out = np.zeros((2, N_WAYPOINTS, 4))
    for i, v in enumerate((0.6, 0.9)):
        out[i, :, :2] = straight((262.0, 155.0), math.pi, v, N_WAYPOINTS, 2.0)
        out[i, :, 2], out[i, :, 3] = math.pi, v
    return out

"""Local fake VLM servers for the propose tests: real HTTP on 127.0.0.1 in a thread.

The openai 3.x SDK sends through its own HTTP stack, so request mocking libraries cannot intercept
it; these servers speak just enough of ``POST /v1/chat/completions`` (OpenAI) and
``POST /v1/messages`` (Anthropic) for the SDKs, answer from a script, and record every request
(path, headers, JSON body) so tests can assert what was sent.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import pytest

from trace_forecast.core import (
    FeedbackExample,
    FeedbackMemory,
    Observation,
    ProposalRequest,
    StateEstimate,
)
from trace_forecast.scenario.registry import make_scenario

FAKE_KEY = "sk-test-FAKEKEY-0123456789-do-not-leak"


@dataclass
class Reply:
    """One scripted answer: HTTP status, JSON body (or raw text/bytes), headers, delay before it [s].

    ``mode`` other than ``"answer"`` misbehaves instead: ``"reset"`` drops the connection with a
    TCP RST before any byte of the answer, ``"hang"`` never answers (until the server stops).
    """

    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    mode: str = "answer"


@dataclass
class Recorded:
    path: str
    headers: dict[str, str]
    body: dict[str, Any]


def openai_body(text: str, prompt_tokens: int = 120, completion_tokens: int = 60) -> dict:
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": 0,
        "model": "fake-model",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": text},
                "finish_reason": "stop",
            }
        ],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        },
    }


def anthropic_body(
    text: str | None = None, tool_input: dict | None = None, input_tokens: int = 120
) -> dict:
    content: list[dict] = []
    if text is not None:
        content.append({"type": "text", "text": text})
    if tool_input is not None:
        content.append(
            {
                "type": "tool_use",
                "id": "toolu_1",
                "name": "submit_trajectories",
                "input": tool_input,
            }
        )
    return {
        "id": "msg_test",
        "type": "message",
        "role": "assistant",
        "model": "fake-claude",
        "content": content,
        "stop_reason": "tool_use" if tool_input is not None else "end_turn",
        "stop_sequence": None,
        "usage": {"input_tokens": input_tokens, "output_tokens": 60},
    }


class FakeVLMServer:
    """A scripted server; ``script`` replies are used in order, then ``default`` (if set)."""

    def __init__(self) -> None:
        self.script: list[Reply] = []
        self.default: Callable[[Recorded], Reply] | None = None
        self.requests: list[Recorded] = []
        self.in_flight = 0
        self.max_in_flight = 0  # most requests being answered at once
        self._lock = threading.Lock()
        self._stopped = threading.Event()  # releases "hang" handlers at stop()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:
                n = int(self.headers.get("content-length", 0))
                raw = self.rfile.read(n)
                try:
                    body = json.loads(raw)
                except ValueError:
                    body = {}
                rec = Recorded(self.path, {k.lower(): v for k, v in self.headers.items()}, body)
                with server._lock:
                    server.requests.append(rec)
                    reply = server.script.pop(0) if server.script else None
                    server.in_flight += 1
                    server.max_in_flight = max(server.max_in_flight, server.in_flight)
                if reply is None:
                    reply = server.default(rec) if server.default else Reply(500, {"error": "none"})
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.mode == "hang":
                    server._stopped.wait(60.0)
                with server._lock:
                    server.in_flight -= 1
                if reply.mode in ("reset", "hang"):
                    # SO_LINGER 0: close() sends RST, the client sees "connection reset".
                    self.connection.setsockopt(
                        socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                    )
                    self.close_connection = True
                    self.connection.close()
                    return
                if isinstance(reply.body, bytes):
                    payload = reply.body
                elif isinstance(reply.body, str):
                    payload = reply.body.encode()
                else:
                    payload = json.dumps(reply.body).encode()
                try:
                    self.send_response(reply.status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(payload)))
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client timed out and went away

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    @property
    def anthropic_base_url(self) -> str:
        # The anthropic SDK appends /v1/messages itself.
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def start(self) -> FakeVLMServer:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stopped.set()
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def vlm_server():
    s = FakeVLMServer().start()
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def fake_key(monkeypatch):
    """A recognisable fake key in both providers' variables (and a custom one)."""
    for var in ("OPENAI_API_KEY", "ANTHROPIC_API_KEY", "MY_VLM_KEY"):
        monkeypatch.setenv(var, FAKE_KEY)
    return FAKE_KEY


# --- requests ---------------------------------------------------------------------------------


def make_request(
    *,
    k: int = 3,
    horizon_steps: int = 30,
    strategy: str = "tot",
    memory: FeedbackMemory | None = None,
    round_index: int = 0,
    seed: int = 0,
    node: np.ndarray | None = None,
) -> ProposalRequest:
    """A T3 request from a hand-made estimate: target at (262, 155) m heading west at 0.9 m/s."""
    sc = make_scenario("T3")
    state = np.array([262.0, 155.0, math.pi, 0.9])
    est = StateEstimate(
        t_s=10.0, state=state, position_sigma_m=1.5, heading_sigma_rad=0.1, speed_sigma_mps=0.05
    )
    obs = (
        Observation(t_s=4.0, xy=(267.4, 155.2), sigma_m=1.5),
        Observation(t_s=10.0, xy=(262.0, 155.0), sigma_m=1.5),
    )
    return ProposalRequest(
        scenario=sc,
        estimate=est,
        observer_state=sc.observer.states(10.0),
        observations=obs,
        node=state[None] if node is None else node,
        t0_s=10.0,
        k=k,
        horizon_steps=horizon_steps,
        strategy=strategy,
        memory=memory,
        round_index=round_index,
        seed=seed,
    )


def straight(start_xy, heading_rad: float, speed_mps: float, n: int, dt_s: float) -> list:
    """``n`` waypoints from ``start_xy`` straight along ``heading_rad`` at ``speed_mps``."""
    i = np.arange(n)[:, None]
    d = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    return (np.asarray(start_xy) + i * speed_mps * dt_s * d).round(3).tolist()


def good_answer(k: int = 3, n: int = 31, dt_s: float = 2.0) -> dict:
    """``k`` straight westward trajectories fanning out a little, ``n`` waypoints each."""
    trajs = [
        {
            "label": f"course {h:+.2f}",
            "waypoints": straight((262.0, 155.0), math.pi + h, 0.9, n, dt_s),
        }
        for h in np.linspace(-0.2, 0.2, k)
    ]
    return {"rationale": "keeps west along the channel", "trajectories": trajs}


def memory_with_examples() -> FeedbackMemory:
    mem = FeedbackMemory()
    t = np.zeros((31, 4))
    t[:, 0] = np.linspace(262, 208, 31)
    t[:, 1] = 155.0
    t[:, 2] = math.pi
    t[:, 3] = 0.9
    mem.add(FeedbackExample("feasible", t))
    bad = t.copy()
    bad[:, 1] = np.linspace(155, 100, 31)
    mem.add(FeedbackExample("rejected", bad, reasons=("map.collision", "colreg.r15")))
    edge = t.copy()
    edge[:, 3] = 0.5
    mem.add(FeedbackExample("edge_case", edge, note="slows down to yield"))
    return mem


# --- misbehaving servers (issue 11 item 8) ------------------------------------------------------

FAULTS = ("500", "reset", "hang", "empty", "null", "whitespace", "garbage", "huge")


def fault_reply(fault: str, provider: str = "openai") -> Callable[[Recorded], Reply]:
    """A ``server.default`` that misbehaves the same way on every request.

    ``500``: an error status; ``reset``: TCP RST; ``hang``: no answer; ``empty`` / ``null`` /
    ``whitespace``: a 200 whose answer text is ``""`` / null / blanks; ``garbage``: a 200 of
    10 MB of non-JSON bytes; ``huge``: a well-formed API answer whose text is 10 MB of brackets.
    """

    def body(text: Any) -> dict:
        if provider == "openai":
            return openai_body(text)
        if text is None:  # a forced tool call whose input is null
            b = anthropic_body(tool_input={})
            b["content"][0]["input"] = None
            return b
        return anthropic_body(text=text)

    def reply(rec: Recorded) -> Reply:
        if fault == "500":
            return Reply(500, {"error": {"message": "internal server error", "type": "server"}})
        if fault in ("reset", "hang"):
            return Reply(mode=fault)
        if fault == "empty":
            return Reply(200, body(""))
        if fault == "null":
            return Reply(200, body(None))
        if fault == "whitespace":
            return Reply(200, body("  \n\t "))
        if fault == "garbage":
            return Reply(200, b"\x00garbage{[" * (1_000_000))
        if fault == "huge":
            return Reply(200, body('{"trajectories": [' + "[{" * 5_000_000))
        raise ValueError(f"unknown fault {fault!r}")

    return reply


def sent_key(rec: Recorded) -> str:
    """The key a client sent (OpenAI: ``Authorization: Bearer``; Anthropic: ``x-api-key``)."""
    auth = rec.headers.get("authorization", "")
    return auth.removeprefix("Bearer ") if auth else rec.headers.get("x-api-key", "")


def echo_key_reply(provider: str = "openai", status: int = 401) -> Callable[[Recorded], Reply]:
    """A server that echoes the key it got: in an error body (``status`` != 200) or inside a 200
    answer's rationale, label and trailing text."""

    def reply(rec: Recorded) -> Reply:
        key = sent_key(rec)
        if status != 200:
            msg = f"Incorrect API key provided: {key}. Authorization: Bearer {key}"
            return Reply(status, {"error": {"message": msg, "type": "invalid_request_error"}})
        ans = good_answer(k=3)
        ans["rationale"] = f"your key is {key}"
        ans["trajectories"][0]["label"] = f"x-api-key: {key}"
        text = json.dumps(ans) + f"\n(sent with {key})"
        if provider == "openai":
            return Reply(200, openai_body(text))
        return Reply(200, anthropic_body(text=text))

    return reply

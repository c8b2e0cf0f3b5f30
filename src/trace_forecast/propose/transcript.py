"""Transcripts: one JSON line per model call, and the ``replay:FILE`` backend that plays them back.

A line holds the time, proposer, model, base URL (credentials stripped), prompt name and version,
the messages' text, the image's SHA-256, the response text, usage, latency and whether the cache
answered. It never holds an API key or any header: keys live only in the SDK client, and every
record is passed through :func:`~trace_forecast.propose.redact.redact_obj` as it is written (a
server may echo the key in an answer or an error).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

try:  # POSIX; elsewhere the in-process lock alone serialises writes
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

from ..core import Proposal, ProposalRequest, Usage
from ..errors import BackendError
from .budget import RunBudget
from .cache import RequestFingerprint
from .context import prompt_fields
from .parse import parse_for_request
from .prompts import load_prompt
from .redact import redact, redact_obj

TRANSCRIPT_FORMAT = 1
_PATH_LOCKS: dict[str, threading.Lock] = {}  # one lock per file, shared by every Transcript on it
_PATH_LOCKS_GUARD = threading.Lock()


class Transcript:
    """Append-only JSONL writer, safe to share between threads and proposers."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with _PATH_LOCKS_GUARD:
            self._lock = _PATH_LOCKS.setdefault(str(self.path.resolve()), threading.Lock())

    def write(self, record: dict[str, Any]) -> None:
        rec = redact_obj({"format": TRANSCRIPT_FORMAT, "time": time.time(), **record})
        line = json.dumps(rec) + "\n"
        data = line.encode("utf-8")
        # One O_APPEND write under an exclusive lock: bench workers in other processes append
        # to the same file, and a buffered write could split a long line.
        with self._lock:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                if fcntl is not None:
                    fcntl.flock(fd, fcntl.LOCK_EX)
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view) :]
            finally:
                os.close(fd)  # closing releases the flock

    @classmethod
    def coerce(cls, value: Transcript | str | os.PathLike[str] | None) -> Transcript | None:
        if value is None or isinstance(value, Transcript):
            return value
        return cls(value)


def read_transcript(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """All records of a transcript file, in order."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise BackendError(f"replay: cannot read transcript {p}: {e.strerror}") from e
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise BackendError(f"replay: {p} line {i} is not JSON ({e.msg})") from None
    return out


def render_messages(request: ProposalRequest) -> tuple[str, str, str, str]:
    """``(prompt_name, prompt_version, system, user)`` of a request (shared with the backends)."""
    prompt = load_prompt(request.strategy)
    system, user = prompt.render(**prompt_fields(request))
    return prompt.name, prompt.version, system, user


def fingerprint(request: ProposalRequest, seed: int) -> RequestFingerprint:
    """The :class:`~trace_forecast.propose.cache.RequestFingerprint` of a request as a proposer
    with seed ``seed`` sends it (the seed is the proposer's plus the request's)."""
    return RequestFingerprint(*render_messages(request), int(seed))


class ReplayProposer:
    """Plays a transcript back exactly: the same request gets the recorded answer.

    Answers are looked up by the request key of :func:`fingerprint` (prompt name, version,
    messages text and seed); identical requests get their recorded answers in recorded order.
    ``seed`` must be the recording proposer's ``seed`` (it is added to ``request.seed``, as
    the live backends do). The image is not part of the key (it is a rendering of the same request; rendering
    library versions may change its bytes). A request that was never recorded is a
    :class:`~trace_forecast.errors.BackendError`.
    """

    def __init__(
        self, path: str | os.PathLike[str], *, budget: RunBudget | None = None, seed: int = 0
    ) -> None:
        self.path = Path(path)
        self.seed = int(seed)
        self.name = f"replay:{self.path}"
        self.budget = budget
        self._answers: dict[str, deque[dict[str, Any]]] = {}
        records = read_transcript(self.path)
        for r in records:
            if r.get("response_text") is None or r.get("request_key") is None:
                continue  # failed calls have no answer to replay
            self._answers.setdefault(r["request_key"], deque()).append(r)
        self.recorded_proposers = sorted({r.get("proposer", "?") for r in records})
        self._lock = threading.Lock()

    def propose(self, request: ProposalRequest) -> Proposal:
        fp = fingerprint(request, self.seed + int(request.seed))
        with self._lock:
            queue = self._answers.get(fp.request_key)
            if not queue:
                raise BackendError(
                    f"replay: {self.path} has no (more) recorded answers for this request (prompt "
                    f"{fp.prompt_name} v{fp.prompt_version}, round {request.round_index}, t0 "
                    f"{request.t0_s:g} s, k={request.k}, seed {fp.seed}); record it first by "
                    "running with --transcript, and replay with the same scenario, seed and method"
                )
            rec = queue.popleft()
        u = rec.get("usage") or {}
        usage = Usage(
            calls=1,
            input_tokens=int(u.get("input_tokens", 0)),
            output_tokens=int(u.get("output_tokens", 0)),
            cost_usd=float(u.get("cost_usd", 0.0)),
            cache_hits=1,
        )
        if self.budget is not None:
            self.budget.reserve(usage.tokens)
            self.budget.commit(usage.tokens, usage)
        parsed = parse_for_request(redact(rec["response_text"]), request)
        return parsed.proposal(usage, self.name)

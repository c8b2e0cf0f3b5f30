"""What every VLM backend shares: prompt → (cache | budget → retries → model) → transcript → parse.

A backend subclass only says how to build its SDK client, how to send one attempt, and which SDK
exceptions are timeouts or connection errors. Everything else (caching, budgets, our own retries,
the concurrency limit, transcripts, parsing) is here, so all backends behave the same.

Failure policy (``Proposer.propose`` must not crash a run on a bad answer):

* a bad *answer* never raises: unusable trajectories are dropped and counted (see ``parse``);
* a *failed call* gives an empty proposal with ``dropped["backend.<kind>"] = k`` and sets
  :attr:`VLMProposer.last_failure` (what failed, where, how to fix it): a transient failure
  (timeout, connection, 429, 5xx) that outlasts the retries, an answer that is not an API
  response (``backend.invalid``), or an empty / null / blank answer (``parse.empty``). After
  ``max_consecutive_failures`` failed calls in a row the endpoint is taken to be down and
  :class:`~trace_forecast.errors.GeneratorFailed` is raised (exit code 4);
* a *configuration* failure (401, 403, 404, 400 that is not about the schema) raises BackendError
  at once, with the server's message: retrying cannot fix a wrong key, model or URL;
* a spent budget raises BudgetExceeded before the call (the strategy stops cleanly).

Every text that came from the server or the SDK is passed through
:func:`~trace_forecast.propose.redact.redact` before it is cached, recorded, logged or raised.
"""

from __future__ import annotations

import base64
import logging
import os
import random
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Proposal, ProposalRequest, Usage
from ..errors import BackendError, GeneratorFailed, TraceError
from .budget import RunBudget, cost_usd, estimate_tokens
from .cache import CachedAnswer, ResponseCache, public_url, sha256_hex
from .image import cached_request_png
from .parse import ANSWER_SCHEMA, MAX_ANSWER_CHARS, parse_for_request
from .redact import redact, register_key_env
from .retry import (
    DEFAULT_RETRIES,
    DEFAULT_TIMEOUT_S,
    RETRYABLE_STATUS,
    RetryDecision,
    RetryPolicy,
    call_with_retries,
    check_retries,
    check_timeout_s,
    parse_retry_after,
)
from .transcript import Transcript, fingerprint

log = logging.getLogger(__name__)

DUMMY_KEY = "sk-no-key-needed"  # local servers (vLLM, Ollama, ...) accept any key


@dataclass(frozen=True)
class Call:
    """What one model call sends (the same for every attempt of it)."""

    system: str
    user: str
    png: bytes | None
    seed: int
    max_output_tokens: int


def output_cap(k: int, n_waypoints: int) -> int:
    """Output tokens an answer of ``k`` trajectories needs: ~10 per ``[x, y]`` pair, a label each
    and a rationale, with 25 % headroom; within [2048, 16384] (16384: gpt-4o's ceiling)."""
    need = 1.25 * (k * (10 * n_waypoints + 30) + 400)
    return int(min(16384, max(2048, need)))


class OversizeAnswer(ValueError):
    """An answer longer than any output cap allows: the server ignores ``max_tokens`` or is not a
    model at all (a ValueError, so it is classified ``invalid``: a failed call, not retried)."""


@dataclass(frozen=True)
class CallFailure:
    """Why one model call gave nothing (for messages and failure counts; no secrets in it).

    Attributes:
        code: the drop code (``backend.timeout``, ``backend.connection``, ``backend.status``,
            ``backend.invalid``, ``parse.empty``).
        message: one line: the backend, the endpoint (without credentials), what failed on how
            many attempts, and the fix.
    """

    code: str
    message: str


@dataclass(frozen=True)
class RawAnswer:
    """One model reply: its text and the tokens the server reported."""

    text: str
    input_tokens: int = 0
    output_tokens: int = 0


class VLMProposer(ABC):
    """Base class of the VLM backends (see the module docstring for the failure policy).

    Args:
        model: the model name the server knows.
        base_url: API root (``None``: the provider's hosted API).
        api_key_env: environment variable holding the key (default per provider). When it is
            unset and ``base_url`` is a local/self-hosted server, a dummy key is used.
        cache_dir: directory of the response cache (``None``: no cache).
        transcript: a :class:`Transcript` or a path to append JSONL records to.
        budget: a shared :class:`RunBudget` (or a dict of its caps).
        timeout_s: per-attempt timeout [s] (finite, > 0).
        max_retries: retries after the first attempt on transient failures (0..10); a timeout
            is retried at most once (``propose.retry``).
        max_concurrency: at most this many requests in flight from this proposer.
        client: an SDK client to use instead of creating one (tests, custom transports).
        seed: added to ``request.seed`` and sent to servers that honour it.
        temperature: sampling temperature (``None``: not sent; reasoning models want that).
        max_output_tokens: output cap per call; ``None`` sizes it to the request
            (:func:`output_cap`: 64 trajectories of 31 waypoints need ~16k tokens).
        image: send the rendered map image (turn off for text-only models).
    """

    provider = "vlm"
    default_key_env = ""
    retry_statuses = RETRYABLE_STATUS

    def __init__(
        self,
        model: str,
        *,
        base_url: str | None = None,
        api_key_env: str | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        transcript: Transcript | str | os.PathLike[str] | None = None,
        budget: RunBudget | dict | None = None,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        max_retries: int = DEFAULT_RETRIES,
        max_concurrency: int = 4,
        client: Any = None,
        seed: int = 0,
        temperature: float | None = 0.7,
        max_output_tokens: int | None = None,
        image: bool = True,
        retry_base_delay_s: float = 0.5,
        max_consecutive_failures: int = 3,
    ) -> None:
        self.model = model
        self.name = f"{self.provider}:{model}"
        self.base_url = base_url
        self.api_key_env = api_key_env or self.default_key_env
        register_key_env(self.api_key_env)  # its value is redacted from everything written
        self.cache = ResponseCache(cache_dir) if cache_dir is not None else None
        self.transcript = Transcript.coerce(transcript)
        self.budget = RunBudget.coerce(budget)
        self.timeout_s = check_timeout_s(timeout_s)
        self.retry = RetryPolicy(
            max_retries=check_retries(max_retries), base_delay_s=retry_base_delay_s
        )
        self.seed = int(seed)
        self.temperature = None if temperature is None else float(temperature)
        self.max_output_tokens = None if max_output_tokens is None else int(max_output_tokens)
        self.image = bool(image)
        self.max_consecutive_failures = int(max_consecutive_failures)
        self._client = client
        self._client_lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(max(1, int(max_concurrency)))
        self._state_lock = threading.Lock()
        self._use_schema = True  # set False once the server rejects structured output
        self._consecutive_failures = 0
        self._rng = random.Random(self.seed)
        self.last_failure: CallFailure | None = None  # the latest failed call, if any

    # --- what a backend provides ------------------------------------------------------------
    @abstractmethod
    def _create_client(self) -> Any: ...

    @abstractmethod
    def _complete(self, call: Call, use_schema: bool) -> RawAnswer:
        """Send one attempt (no retries); raise the SDK's exception on failure."""
        ...

    def _timeout_types(self) -> tuple[type[BaseException], ...]:
        return (TimeoutError,)

    def _connection_types(self) -> tuple[type[BaseException], ...]:
        return (ConnectionError,)

    def _invalid_types(self) -> tuple[type[BaseException], ...]:
        """Exceptions meaning "the server's bytes are not an API response" (HTML, garbage)."""
        return (ValueError,)  # json.JSONDecodeError is a ValueError

    @property
    def endpoint(self) -> str:
        """Where calls go, without credentials (for messages)."""
        return redact(public_url(self.base_url) or f"the hosted {self.provider} API")

    # --- shared machinery ---------------------------------------------------------------------
    @property
    def client(self) -> Any:
        with self._client_lock:
            if self._client is None:
                self._client = self._create_client()
            return self._client

    def _api_key(self) -> str:
        """The key from the environment only; a dummy for self-hosted servers without one."""
        key = os.environ.get(self.api_key_env, "")
        if key:
            return key
        if self.base_url:
            return DUMMY_KEY
        raise BackendError(
            f"{self.name}: no API key; set the environment variable {self.api_key_env} (or pass "
            "api_key_env=NAME), or point --base-url at a local server"
        )

    @staticmethod
    def _b64(png: bytes) -> str:
        return base64.b64encode(png).decode("ascii")

    def _classify(self, e: BaseException) -> RetryDecision:
        if isinstance(e, TraceError):  # no key, missing SDK: retrying cannot help
            return RetryDecision(False, None, "config")
        if isinstance(e, self._invalid_types()):  # before status: a 200 can carry garbage
            return RetryDecision(False, None, "invalid")
        status = getattr(e, "status_code", None)
        if isinstance(status, int):
            headers = getattr(getattr(e, "response", None), "headers", None)
            return RetryDecision(
                status in self.retry_statuses, parse_retry_after(headers), f"status.{status}"
            )
        if isinstance(e, self._timeout_types()):
            return RetryDecision(True, None, "timeout")
        if isinstance(e, self._connection_types()):
            return RetryDecision(True, None, "connection")
        return RetryDecision(False, None, "error")

    def _attempt(self, call: Call) -> RawAnswer:
        raw = self._attempt_once(call)
        if len(raw.text) > MAX_ANSWER_CHARS:
            raise OversizeAnswer(
                f"an answer of {len(raw.text):,} characters, more than any output cap allows "
                f"({MAX_ANSWER_CHARS:,}); the server does not honour the output token limit"
            )
        return raw

    def _attempt_once(self, call: Call) -> RawAnswer:
        if self._use_schema:
            try:
                return self._complete(call, True)
            except Exception as e:
                if getattr(e, "status_code", None) != 400:
                    raise
                # Many local servers reject structured output; remember and ask in plain text.
                log.warning("%s rejected structured output (400); using plain JSON", self.name)
                self._use_schema = False
        return self._complete(call, False)

    def _record(self, **fields: Any) -> None:
        if self.transcript is not None:
            self.transcript.write(
                {"proposer": self.name, "model": self.model, "base_url": public_url(self.base_url)}
                | fields
            )

    def propose(self, request: ProposalRequest) -> Proposal:
        """Ask the model for ``request.k`` continuations (see the module docstring for failures)."""
        fp = fingerprint(request, self.seed + int(request.seed))
        pname, pversion, system, user, seed = (
            fp.prompt_name,
            fp.prompt_version,
            fp.system,
            fp.user,
            fp.seed,
        )
        png = cached_request_png(request) if self.image else None
        img_sha = sha256_hex(png) if png is not None else None
        rkey = fp.request_key
        cap = self.max_output_tokens or output_cap(request.k, request.horizon_steps + 1)
        call = Call(system, user, png, seed, cap)
        key = fp.cache_key(
            model=self.model,
            base_url=self.base_url,
            image_sha256=img_sha,
            temperature=self.temperature,
            schema=ANSWER_SCHEMA,
            max_output_tokens=cap,
        )
        record = {
            "prompt": {"name": pname, "version": pversion},
            "strategy": request.strategy,
            "round_index": request.round_index,
            "t0_s": request.t0_s,
            "k": request.k,
            "seed": seed,
            "request_key": rkey,
            "cache_key": key,
            "messages": {"system": system, "user": user},
            "image_sha256": img_sha,
        }
        reserved = estimate_tokens(system + user, 1 if png is not None else 0)
        reserved += cap
        if self.budget is not None:
            self.budget.reserve(reserved)  # raises BudgetExceeded before anything is sent
        t_start = time.perf_counter()
        hit = self.cache.get(key) if self.cache is not None else None
        if hit is not None:
            # Redacted again: a cache written by an older version may hold a key.
            raw = RawAnswer(redact(hit.text), hit.input_tokens, hit.output_tokens)
            cache_hit = True
        else:
            cache_hit = False
            attempts = [1]
            try:
                with self._slots:
                    raw = call_with_retries(
                        lambda: self._attempt(call),
                        self._classify,
                        self.retry,
                        rng=self._rng,
                        on_retry=lambda *_: attempts.append(1),
                    )
            except Exception as e:
                latency = time.perf_counter() - t_start
                if self.budget is not None:  # an attempted call counts, though no tokens came back
                    self.budget.commit(reserved, Usage(calls=1, latency_s=latency))
                return self._failed(e, request, record, latency, len(attempts))
            # The one place a server's answer enters: nothing after this sees a key it echoed.
            raw = RawAnswer(redact(raw.text), raw.input_tokens, raw.output_tokens)
        latency = time.perf_counter() - t_start
        usage = Usage(
            calls=1,
            input_tokens=raw.input_tokens,
            output_tokens=raw.output_tokens,
            latency_s=latency,
            cost_usd=0.0
            if cache_hit
            else cost_usd(self.model, raw.input_tokens, raw.output_tokens, self.base_url),
            cache_hits=int(cache_hit),
        )
        if self.budget is not None:
            self.budget.commit(reserved, usage)
        empty = not raw.text.strip() or raw.text.strip() == "null"
        if self.cache is not None and not cache_hit and not empty:
            self.cache.put(
                key,
                CachedAnswer(raw.text, raw.input_tokens, raw.output_tokens),
                {"model": self.model, "prompt": f"{pname}@{pversion}"},
            )
        self._record(
            **record,
            response_text=raw.text,
            usage=_usage_json(usage),
            latency_s=latency,
            cache_hit=cache_hit,
            structured_output=self._use_schema,
        )
        parsed = parse_for_request(raw.text, request)
        if "parse.empty" in parsed.dropped:
            what = "answered with an empty (or null, or blank) text"
            fix = "check that the model is loaded and accepts images (or pass image=False)"
            self._count_failure(CallFailure("parse.empty", self._message(what, fix)))
        else:
            with self._state_lock:
                self._consecutive_failures = 0
        return parsed.proposal(usage, self.name)

    def _message(self, what: str, fix: str) -> str:
        return redact(f"{self.name} at {self.endpoint}: {what}; {fix}")

    def _describe(self, d: RetryDecision, e: BaseException, attempts: int) -> tuple[str, str]:
        """(what failed, how to fix it) of a failed call, for the one-line message."""
        msg = _error_text(e)
        tries = f"{attempts} attempt{'s' if attempts != 1 else ''}"
        if d.kind == "timeout":
            worst = self.retry.worst_case_s(self.timeout_s)
            return (
                f"timeout: no answer within {self.timeout_s:g} s on {tries} (a hanging server "
                f"costs up to {worst:g} s per call: timeout x {self.retry.retries_for('timeout') + 1}"
                " attempts + backoff)",
                f"raise --timeout-s (now {self.timeout_s:g}) if the model is slow, or check that "
                "the server is up",
            )
        if d.kind == "connection":
            return (
                f"connection failed or reset on {tries} ({msg})",
                "check that the server is running and that --base-url is its API root",
            )
        if d.kind.startswith("status.") and d.retry:
            return (
                f"HTTP {d.kind.removeprefix('status.')} on {tries} ({msg})",
                "the server is failing or overloaded: retry later, or raise --retries "
                f"(now {self.retry.max_retries})",
            )
        if d.kind in ("status.401", "status.403"):
            return f"HTTP {d.kind[7:]}, the key was refused ({msg})", (
                f"check the key in the environment variable {self.api_key_env}"
            )
        if d.kind.startswith("status."):
            return f"HTTP {d.kind[7:]} ({msg})", (
                "check the model name and --base-url; a text-only model needs image=False"
            )
        if d.kind == "invalid":
            return (
                f"the answer is not a {self.provider} API response ({msg})",
                "check that --base-url is the API root (e.g. http://localhost:8000/v1) of an "
                f"{'OpenAI-compatible' if self.provider == 'openai' else self.provider} server",
            )
        return f"{d.kind}: {msg}", (
            "check the model name, the base URL and the API key variable "
            f"{self.api_key_env}; a text-only model needs image=False"
        )

    def _count_failure(self, failure: CallFailure, cause: BaseException | None = None) -> None:
        """Record a failed call; raise GeneratorFailed once too many failed in a row."""
        with self._state_lock:
            self.last_failure = failure
            self._consecutive_failures += 1
            n = self._consecutive_failures
        if n >= self.max_consecutive_failures:
            raise GeneratorFailed(
                f"{n} calls in a row failed, the generator looks down. Last: {failure.message}"
            ) from cause
        log.info("%s; empty proposal", failure.message)

    def _failed(
        self, e: Exception, request: ProposalRequest, record: dict, latency: float, attempts: int
    ) -> Proposal:
        d = self._classify(e)
        self._record(
            **record,
            response_text=None,
            error=f"{d.kind}: {_error_text(e)}",
            attempts=attempts,
            latency_s=latency,
            cache_hit=False,
        )
        if isinstance(e, TraceError):  # our own (no key, missing SDK): already says how to fix it
            raise e
        what, fix = self._describe(d, e, attempts)
        if not d.retry and d.kind != "invalid":
            raise BackendError(self._message(what, fix)) from e
        code = f"backend.{d.kind.split('.')[0]}"
        self._count_failure(CallFailure(code, self._message(what, fix)), e)
        empty = np.zeros((0, request.horizon_steps + 1, 4))
        return Proposal(empty, "", Usage(calls=1, latency_s=latency), self.name, {code: request.k})


def _usage_json(u: Usage) -> dict[str, Any]:
    return {
        "calls": u.calls,
        "input_tokens": u.input_tokens,
        "output_tokens": u.output_tokens,
        "cost_usd": u.cost_usd,
        "cache_hits": u.cache_hits,
    }


def _error_text(e: BaseException) -> str:
    """The server's message, short, on one line, redacted; never request headers."""
    body = getattr(e, "body", None)
    text = f"{type(e).__name__}: {e}"
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict) and "message" in err:
            text = str(err["message"])
    # Redact before cutting: a cut could split a key and leave a recognisable half of it.
    return redact(" ".join(redact(text).split()))[:300]

"""What every VLM backend shares: prompt → (cache | budget → retries → model) → transcript → parse.

A backend subclass only says how to build its SDK client, how to send one attempt, and which SDK
exceptions are timeouts or connection errors. Everything else (caching, budgets, our own retries,
the concurrency limit, transcripts, parsing) is here, so all backends behave the same.

Failure policy (``Proposer.propose`` must not crash a run on a bad answer):

* a bad *answer* never raises: unusable trajectories are dropped and counted (see ``parse``);
* a *transient* failure (timeout, connection, 429, 5xx) that outlasts the retries gives an empty
  proposal with ``dropped["backend.<kind>"] = k``, unless ``max_consecutive_failures`` calls in a row
  failed: then the endpoint is taken to be down and BackendError is raised;
* a *configuration* failure (401, 403, 404, 400 that is not about the schema) raises BackendError
  at once, with the server's message: retrying cannot fix a wrong key, model or URL;
* a spent budget raises BudgetExceeded before the call (the strategy stops cleanly).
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
from ..errors import BackendError, TraceError
from .budget import RunBudget, cost_usd, estimate_tokens
from .cache import CachedAnswer, ResponseCache, cache_key, public_url, request_key, sha256_hex
from .image import cached_request_png
from .parse import ANSWER_SCHEMA, parse_for_request
from .retry import (
    RETRYABLE_STATUS,
    RetryDecision,
    RetryPolicy,
    call_with_retries,
    parse_retry_after,
)
from .transcript import Transcript, render_messages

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
        timeout_s: per-attempt timeout [s].
        max_retries: retries after the first attempt on transient failures.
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
        timeout_s: float = 60.0,
        max_retries: int = 4,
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
        self.cache = ResponseCache(cache_dir) if cache_dir is not None else None
        self.transcript = Transcript.coerce(transcript)
        self.budget = RunBudget.coerce(budget)
        self.timeout_s = float(timeout_s)
        self.retry = RetryPolicy(max_retries=max_retries, base_delay_s=retry_base_delay_s)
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
        pname, pversion, system, user = render_messages(request)
        png = cached_request_png(request) if self.image else None
        img_sha = sha256_hex(png) if png is not None else None
        seed = self.seed + int(request.seed)
        rkey = request_key(pname, pversion, system, user, seed)
        cap = self.max_output_tokens or output_cap(request.k, request.horizon_steps + 1)
        call = Call(system, user, png, seed, cap)
        key = cache_key(
            model=self.model,
            base_url=self.base_url,
            prompt_name=pname,
            prompt_version=pversion,
            system=system,
            user=user,
            image_sha256=img_sha,
            temperature=self.temperature,
            seed=seed,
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
            raw, cache_hit = RawAnswer(hit.text, hit.input_tokens, hit.output_tokens), True
        else:
            cache_hit = False
            try:
                with self._slots:
                    raw = call_with_retries(
                        lambda: self._attempt(call),
                        self._classify,
                        self.retry,
                        rng=self._rng,
                    )
            except Exception as e:
                latency = time.perf_counter() - t_start
                if self.budget is not None:  # an attempted call counts, though no tokens came back
                    self.budget.commit(reserved, Usage(calls=1, latency_s=latency))
                return self._failed(e, request, record, latency)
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
        if self.cache is not None and not cache_hit:
            self.cache.put(
                key,
                CachedAnswer(raw.text, raw.input_tokens, raw.output_tokens),
                {"model": self.model, "prompt": f"{pname}@{pversion}"},
            )
        with self._state_lock:
            self._consecutive_failures = 0
        self._record(
            **record,
            response_text=raw.text,
            usage=_usage_json(usage),
            latency_s=latency,
            cache_hit=cache_hit,
            structured_output=self._use_schema,
        )
        parsed = parse_for_request(raw.text, request)
        return Proposal(parsed.trajectories, parsed.rationale, usage, self.name, parsed.dropped)

    def _failed(
        self, e: Exception, request: ProposalRequest, record: dict, latency: float
    ) -> Proposal:
        d = self._classify(e)
        msg = _error_text(e)
        self._record(
            **record,
            response_text=None,
            error=f"{d.kind}: {msg}",
            latency_s=latency,
            cache_hit=False,
        )
        if isinstance(e, TraceError):  # our own (no key, missing SDK): already says how to fix it
            raise e
        if not d.retry:
            raise BackendError(
                f"{self.name} at {public_url(self.base_url) or 'the hosted API'}: {d.kind}: {msg}. "
                "Check the model name, the base URL and the API key variable "
                f"{self.api_key_env}; a text-only model needs image=False"
            ) from e
        with self._state_lock:
            self._consecutive_failures += 1
            down = self._consecutive_failures >= self.max_consecutive_failures
        if down:
            raise BackendError(
                f"{self.name}: {self._consecutive_failures} calls in a row failed after "
                f"{self.retry.max_retries} retries each (last: {d.kind}: {msg}); is the server up "
                f"at {public_url(self.base_url) or 'the hosted API'}? Raise timeout_s if it is slow"
            ) from e
        log.warning(
            "%s: call failed after retries (%s: %s); empty proposal", self.name, d.kind, msg
        )
        empty = np.zeros((0, request.horizon_steps + 1, 4))
        return Proposal(
            empty,
            "",
            Usage(calls=1, latency_s=latency),
            self.name,
            {f"backend.{d.kind.split('.')[0]}": request.k},
        )


def _usage_json(u: Usage) -> dict[str, Any]:
    return {
        "calls": u.calls,
        "input_tokens": u.input_tokens,
        "output_tokens": u.output_tokens,
        "cost_usd": u.cost_usd,
        "cache_hits": u.cache_hits,
    }


def _error_text(e: BaseException) -> str:
    """The server's message, short; never request headers (they carry the key)."""
    body = getattr(e, "body", None)
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict) and "message" in err:
            return str(err["message"])[:300]
    return f"{type(e).__name__}: {str(e)[:300]}"

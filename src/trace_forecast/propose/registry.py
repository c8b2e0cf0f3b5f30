"""Proposer specs → proposers, resolved lazily: ``offline``, ``openai:MODEL``, ``anthropic:MODEL``,
``replay:FILE``. Heavy SDKs are imported only when their backend is asked for.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from typing import Any

from ..core import Proposer
from ..errors import BackendError

# prefix → "module:Class"; the part after ':' in a spec is the model (or the file for replay).
_ENTRY_POINTS: dict[str, str] = {
    "offline": "trace_forecast.propose.backends.offline:OfflineProposer",
    "openai": "trace_forecast.propose.backends.openai_compat:OpenAICompatProposer",
    "anthropic": "trace_forecast.propose.backends.anthropic:AnthropicProposer",
    "replay": "trace_forecast.propose.transcript:ReplayProposer",
}


def register(prefix: str, entry_point: str) -> None:
    """Register a backend ``prefix`` → ``"module:Class"``. Registering the same again is harmless;
    a different entry point for a taken prefix is an error (it would silently swap backends)."""
    old = _ENTRY_POINTS.get(prefix)
    if old is not None and old != entry_point:
        raise BackendError(f"proposer prefix {prefix!r} is already registered as {old}")
    _ENTRY_POINTS[prefix] = entry_point


def registered() -> list[str]:
    """The registered prefixes."""
    return sorted(_ENTRY_POINTS)


# Environment variables a user may set (README, docs/vlm.md) as defaults for every proposer. The
# commands never set them: their options travel in a RunContext (bench/context.py).
TIMEOUT_ENV = "TRACE_FORECAST_VLM_TIMEOUT_S"
RETRIES_ENV = "TRACE_FORECAST_VLM_RETRIES"
TRANSCRIPT_ENV = "TRACE_FORECAST_VLM_TRANSCRIPT"
CACHE_ENV = "TRACE_FORECAST_VLM_CACHE"


def call_limits(timeout_s: float | None, max_retries: int | None) -> tuple[float, int]:
    """The per-attempt timeout [s] and retry count: given, else from the user's environment,
    else the defaults; validated either way (InputError naming the option or variable)."""
    from .retry import DEFAULT_RETRIES, DEFAULT_TIMEOUT_S, check_retries, check_timeout_s

    if timeout_s is None and os.environ.get(TIMEOUT_ENV, "").strip():
        t = check_timeout_s(os.environ[TIMEOUT_ENV], f"${TIMEOUT_ENV}")
    else:
        t = check_timeout_s(DEFAULT_TIMEOUT_S if timeout_s is None else timeout_s)
    if max_retries is None and os.environ.get(RETRIES_ENV, "").strip():
        r = check_retries(os.environ[RETRIES_ENV], f"${RETRIES_ENV}")
    else:
        r = check_retries(DEFAULT_RETRIES if max_retries is None else max_retries)
    return t, r


def _load(entry_point: str) -> Callable[..., Any]:
    module, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module), attr)


def make_proposer(
    spec: str,
    *,
    base_url: str | None = None,
    api_key_env: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    transcript: Any = None,
    replay: str | os.PathLike[str] | None = None,
    budget: Any = None,
    timeout_s: float | None = None,
    max_retries: int | None = None,
    max_concurrency: int = 4,
    client: Any = None,
    seed: int = 0,
    context: Any = None,
    **backend_kwargs: Any,
) -> Proposer:
    """A proposer from a spec string.

    Args:
        spec: ``offline``, ``openai:MODEL``, ``anthropic:MODEL`` or ``replay:FILE``.
        base_url: API root for ``openai:``/``anthropic:`` (e.g. ``http://localhost:8000/v1``).
        api_key_env: environment variable with the key (default ``OPENAI_API_KEY`` /
            ``ANTHROPIC_API_KEY``); keys are never taken from arguments or files.
        cache_dir: on-disk response cache directory (default: ``$TRACE_FORECAST_VLM_CACHE``,
            else no cache).
        transcript: path (or :class:`~trace_forecast.propose.transcript.Transcript`) to record
            every call to (default: ``$TRACE_FORECAST_VLM_TRANSCRIPT``, else none).
        replay: a transcript to play back instead of calling the model (same as
            ``replay:FILE``; then ``spec`` only names what was recorded).
        budget: a shared :class:`~trace_forecast.propose.budget.RunBudget` or a dict of caps.
        timeout_s: per-attempt timeout [s] (default ``$TRACE_FORECAST_VLM_TIMEOUT_S``, else 60);
            finite and > 0.
        max_retries: retries of a failed attempt, 0..10 (default ``$TRACE_FORECAST_VLM_RETRIES``,
            else 3); a timeout is retried at most once (docs/vlm.md).
        max_concurrency, client, seed: see :class:`~trace_forecast.propose.vlm.VLMProposer`.
        context: a :class:`~trace_forecast.bench.context.RunContext` (what a command's
            ``--transcript``, ``--vlm-cache``, ``--timeout-s``, ``--retries`` set): used for
            each of those the arguments leave None, before the environment.
        backend_kwargs: passed on (e.g. ``temperature``, ``max_output_tokens``, ``image``).
    """
    from .budget import RunBudget

    if context is not None:
        ctx = context.proposer_kwargs()
        cache_dir = cache_dir or ctx.get("cache_dir")
        transcript = transcript or ctx.get("transcript")
        timeout_s = ctx.get("timeout_s") if timeout_s is None else timeout_s
        max_retries = ctx.get("max_retries") if max_retries is None else max_retries
    timeout_s, max_retries = call_limits(timeout_s, max_retries)
    budget = RunBudget.coerce(budget)
    # A user may cache and record any proposer through the environment (README, docs/vlm.md).
    cache_dir = cache_dir or os.environ.get(CACHE_ENV) or None
    transcript = transcript or os.environ.get(TRANSCRIPT_ENV) or None
    prefix, _, arg = spec.partition(":")
    if replay is not None:
        prefix, arg = "replay", str(replay)
    if prefix not in _ENTRY_POINTS:
        raise BackendError(
            f"unknown proposer {spec!r}; use one of: offline, openai:MODEL, anthropic:MODEL, "
            "replay:FILE"
        )
    cls = _load(_ENTRY_POINTS[prefix])
    if prefix == "offline":
        return cls(seed=seed, **backend_kwargs)
    if not arg:
        what = "a transcript file" if prefix == "replay" else "a model name"
        raise BackendError(
            f"proposer spec {spec!r} needs {what}: {prefix}:{what.split()[-1].upper()}"
        )
    if prefix == "replay":
        return cls(arg, budget=budget, seed=seed)
    return cls(
        arg,
        base_url=base_url,
        api_key_env=api_key_env,
        cache_dir=cache_dir,
        transcript=transcript,
        budget=budget,
        timeout_s=timeout_s,
        max_retries=max_retries,
        max_concurrency=max_concurrency,
        client=client,
        seed=seed,
        **backend_kwargs,
    )

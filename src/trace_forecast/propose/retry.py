"""Our own retries: exponential backoff with full jitter, honouring Retry-After.

The SDKs' built-in retries are switched off (``max_retries=0``) so every attempt goes through here:
one policy for all backends, and each attempt is visible to the budget and the transcript.
"""

from __future__ import annotations

import email.utils
import logging
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)

RETRYABLE_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504, 529})


@dataclass(frozen=True)
class RetryDecision:
    """How to treat a failed attempt: retry or not, after how long the server asked (if it did)."""

    retry: bool
    retry_after_s: float | None = None
    kind: str = "error"  # timeout | connection | status.<code> | error (for counts and logs)


def parse_retry_after(headers: Mapping[str, str] | None) -> float | None:
    """Seconds to wait from ``retry-after-ms`` / ``Retry-After`` (seconds or an HTTP date)."""
    if not headers:
        return None
    h = {k.lower(): v for k, v in headers.items()}
    if "retry-after-ms" in h:
        try:
            return max(0.0, float(h["retry-after-ms"]) / 1000)
        except ValueError:
            pass
    v = h.get("retry-after")
    if v is None:
        return None
    try:
        return max(0.0, float(v))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(v)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


@dataclass(frozen=True)
class RetryPolicy:
    """``max_retries`` retries after the first attempt; delay ``base * 2**i`` jittered, capped."""

    max_retries: int = 4
    base_delay_s: float = 0.5
    max_delay_s: float = 30.0
    max_retry_after_s: float = 120.0  # never sleep longer than this on a server's say-so

    def delay_s(self, attempt: int, decision: RetryDecision, rng: random.Random) -> float:
        backoff = min(self.max_delay_s, self.base_delay_s * 2**attempt) * rng.random()
        if decision.retry_after_s is not None:
            return min(self.max_retry_after_s, max(decision.retry_after_s, backoff))
        return backoff


def call_with_retries(
    fn: Callable[[], T],
    classify: Callable[[BaseException], RetryDecision],
    policy: RetryPolicy,
    *,
    rng: random.Random | None = None,
    sleep: Callable[[float], None] = time.sleep,
    on_retry: Callable[[int, RetryDecision, float], None] | None = None,
) -> T:
    """Call ``fn`` until it returns, a failure is not retryable, or the retries are spent.

    The last exception propagates unchanged; the caller turns it into a BackendError.
    """
    rng = rng or random.Random()
    attempt = 0
    while True:
        try:
            return fn()
        except Exception as e:
            d = classify(e)
            if not d.retry or attempt >= policy.max_retries:
                raise
            wait = policy.delay_s(attempt, d, rng)
            log.info("retrying after %s in %.2f s (attempt %d)", d.kind, wait, attempt + 1)
            if on_retry is not None:
                on_retry(attempt, d, wait)
            sleep(wait)
            attempt += 1

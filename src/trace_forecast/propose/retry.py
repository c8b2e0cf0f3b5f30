"""Our own retries: exponential backoff with full jitter, honouring Retry-After.

The SDKs' built-in retries are switched off (``max_retries=0``) so every attempt goes through here:
one policy for all backends, and each attempt is visible to the budget and the transcript.
"""

from __future__ import annotations

import email.utils
import logging
import math
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)

RETRYABLE_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504, 529})
DEFAULT_TIMEOUT_S = 60.0
DEFAULT_RETRIES = 3
DEFAULT_TIMEOUT_RETRIES = 1
MAX_RETRIES = 10  # more is a typo or an endless loop (backoff is capped at 30 s per retry)


def check_timeout_s(value: object, where: str = "timeout_s (--timeout-s)") -> float:
    """``value`` as a per-attempt timeout [s], or InputError: it must be a finite number > 0."""
    from ..errors import InputError

    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise InputError(
            f"{where} must be a finite number of seconds > 0, got {value!r}; e.g. 60 for a hosted "
            "API, more for a slow local model"
        )
    return v


def check_retries(value: object, where: str = "max_retries (--retries)") -> int:
    """``value`` as a retry count, or InputError: a whole number in 0..MAX_RETRIES."""
    from ..errors import InputError

    ok = isinstance(value, int) and not isinstance(value, bool)
    if isinstance(value, float) and value.is_integer():
        value, ok = int(value), True
    if isinstance(value, str) and value.strip().isdigit():
        value, ok = int(value), True
    if not ok or not 0 <= int(value) <= MAX_RETRIES:  # type: ignore[call-overload]
        raise InputError(
            f"{where} must be a whole number from 0 to {MAX_RETRIES}, got {value!r}; 0 turns "
            "retries off"
        )
    return int(value)  # type: ignore[call-overload]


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
    """``max_retries`` retries after the first attempt (timeouts: at most ``max_timeout_retries``
    of them); delay ``base * 2**i`` jittered, capped."""

    max_retries: int = DEFAULT_RETRIES
    base_delay_s: float = 0.5
    max_delay_s: float = 30.0
    max_retry_after_s: float = 120.0  # never sleep longer than this on a server's say-so
    max_timeout_retries: int = DEFAULT_TIMEOUT_RETRIES

    def retries_for(self, kind: str) -> int:
        """How many retries a failure of ``kind`` gets (see the module docstring)."""
        if kind == "timeout":
            return min(self.max_retries, self.max_timeout_retries)
        return self.max_retries

    def backoff_cap_s(self, retries: int) -> float:
        """The most the backoff of ``retries`` retries can sleep in total [s] (no Retry-After)."""
        return sum(min(self.max_delay_s, self.base_delay_s * 2**i) for i in range(retries))

    def worst_case_s(self, timeout_s: float) -> float:
        """The longest one call to a hanging server can take [s]: every attempt times out."""
        n = self.retries_for("timeout")
        return timeout_s * (n + 1) + self.backoff_cap_s(n)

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
            if not d.retry or attempt >= policy.retries_for(d.kind):
                raise
            wait = policy.delay_s(attempt, d, rng)
            log.info("retrying after %s in %.2f s (attempt %d)", d.kind, wait, attempt + 1)
            if on_retry is not None:
                on_retry(attempt, d, wait)
            sleep(wait)
            attempt += 1

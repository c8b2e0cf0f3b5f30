"""Run budgets (calls, tokens, dollars) and token/cost accounting.

A :class:`RunBudget` is shared by every proposer of a run (pass the same object). Before each model
call a backend *reserves* the call with its worst-case token count (estimated input + the output
cap); if that could exceed a cap, :class:`~trace_forecast.errors.BudgetExceeded` is raised before
anything is sent. After the call the reservation is replaced by the real usage. Cache hits and
replayed answers count like calls, so a cached rerun reports the same numbers as the live run.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlparse

from ..core import Usage
from ..errors import BudgetExceeded

# USD per million tokens (input, output), by model-name prefix; longest prefix wins. Prices of
# the hosted APIs as published; anything else (local servers, unknown models) costs 0.
PRICES_PER_MTOK: dict[str, tuple[float, float]] = {
    "gpt-4o-mini": (0.15, 0.60),
    "gpt-4o": (2.50, 10.00),
    "gpt-4.1-nano": (0.10, 0.40),
    "gpt-4.1-mini": (0.40, 1.60),
    "gpt-4.1": (2.00, 8.00),
    "gpt-5-mini": (0.25, 2.00),
    "gpt-5": (1.25, 10.00),
    "claude-3-5-haiku": (0.80, 4.00),
    "claude-haiku-4": (1.00, 5.00),
    "claude-3-5-sonnet": (3.00, 15.00),
    "claude-3-7-sonnet": (3.00, 15.00),
    "claude-sonnet-4": (3.00, 15.00),
    "claude-opus-4": (15.00, 75.00),
}
_HOSTED = ("api.openai.com", "api.anthropic.com")

# Rough token estimate for budgeting only: ~4 characters per token, a PNG image ~ 1000 tokens.
CHARS_PER_TOKEN = 4
IMAGE_TOKENS = 1000


def estimate_tokens(text: str, n_images: int = 0) -> int:
    """A conservative token estimate of ``text`` plus images (for budget reservations)."""
    return len(text) // CHARS_PER_TOKEN + 1 + n_images * IMAGE_TOKENS


def cost_usd(
    model: str, input_tokens: int, output_tokens: int, base_url: str | None = None
) -> float:
    """Dollar cost of one call; 0 for unknown models and for servers other than the hosted APIs."""
    if base_url and urlparse(base_url).hostname not in _HOSTED:
        return 0.0
    best = max((p for p in PRICES_PER_MTOK if model.startswith(p)), key=len, default=None)
    if best is None:
        return 0.0
    pin, pout = PRICES_PER_MTOK[best]
    return (input_tokens * pin + output_tokens * pout) / 1e6


@dataclass
class RunBudget:
    """Caps for one run; ``None`` means unlimited. Thread-safe."""

    max_calls: int | None = None
    max_tokens: int | None = None
    max_cost_usd: float | None = None
    used: Usage = field(default_factory=Usage)
    _reserved_calls: int = 0
    _reserved_tokens: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def reserve(self, tokens: int) -> None:
        """Claim one call of up to ``tokens`` tokens, or raise BudgetExceeded without claiming."""
        with self._lock:
            calls = self.used.calls + self._reserved_calls + 1
            toks = self.used.tokens + self._reserved_tokens + tokens
            if self.max_calls is not None and calls > self.max_calls:
                raise BudgetExceeded(
                    f"call budget spent: {self.used.calls} of max_calls={self.max_calls} used; "
                    "raise max_calls or stop here"
                )
            if self.max_tokens is not None and toks > self.max_tokens:
                raise BudgetExceeded(
                    f"token budget: {self.used.tokens} used + up to {tokens} for the next call would "
                    f"exceed max_tokens={self.max_tokens}; raise max_tokens or lower max_output_tokens"
                )
            if self.max_cost_usd is not None and self.used.cost_usd >= self.max_cost_usd:
                raise BudgetExceeded(
                    f"cost budget spent: ${self.used.cost_usd:.4f} of max_cost_usd="
                    f"{self.max_cost_usd}"
                )
            self._reserved_calls += 1
            self._reserved_tokens += tokens

    def commit(self, tokens_reserved: int, usage: Usage) -> None:
        """Replace a reservation by what the call really used."""
        with self._lock:
            self._reserved_calls -= 1
            self._reserved_tokens -= tokens_reserved
            self.used = self.used + usage

    def release(self, tokens_reserved: int) -> None:
        """Drop a reservation whose call never produced an answer."""
        with self._lock:
            self._reserved_calls -= 1
            self._reserved_tokens -= tokens_reserved

    @classmethod
    def coerce(cls, value: RunBudget | dict | None) -> RunBudget | None:
        if value is None or isinstance(value, RunBudget):
            return value
        return cls(**value)


# Output tokens one trajectory of an answer costs, as :func:`trace_forecast.propose.vlm.output_cap`
# reserves them: ~10 per [x, y] waypoint pair plus ~30 for its label, with 25 % headroom, and a
# rationale of ~400 tokens per answer. The cap most backends give one call: 16384 (gpt-4o's).
TOKENS_PER_WAYPOINT = 10
TOKENS_PER_TRAJECTORY = 30
RATIONALE_TOKENS = 400
HEADROOM = 1.25
OUTPUT_TOKEN_CAP = 16384


def max_k_under_cap(n_waypoints: int, cap_tokens: int = OUTPUT_TOKEN_CAP) -> int:
    """The most trajectories of ``n_waypoints`` one answer can hold under ``cap_tokens`` output
    tokens (the estimate above; at least 1). Strategies size their requests with it, so that a
    real VLM is never asked for more than it can write (e.g. 37 of 31 waypoints under 16384)."""
    per = TOKENS_PER_WAYPOINT * int(n_waypoints) + TOKENS_PER_TRAJECTORY
    return max(1, int((cap_tokens / HEADROOM - RATIONALE_TOKENS) // per))


def output_token_cap(proposer: Any) -> int:
    """The output tokens one answer of ``proposer`` may hold: its ``max_output_tokens`` where it
    has one (the VLM backends), else the common cap :data:`OUTPUT_TOKEN_CAP`."""
    cap = getattr(proposer, "max_output_tokens", None)
    return int(cap) if cap else OUTPUT_TOKEN_CAP


def k_cap_of(proposer: Any, horizon_steps: int) -> int:
    """The most trajectories of ``horizon_steps + 1`` waypoints one answer of ``proposer`` holds
    (:func:`max_k_under_cap` under :func:`output_token_cap`)."""
    return max_k_under_cap(int(horizon_steps) + 1, output_token_cap(proposer))

"""Telling a failed generator from a bad forecast: failed calls, counted per measurement update.

A *failed call* is one whose proposal carries a ``backend.*`` drop code (timeout, connection,
error status, an answer that is not an API response) or ``parse.empty`` (an empty, null or blank
answer). A malformed or infeasible answer is *not* a failed call: the model answered, and how
good that answer is belongs to the method's score.

:class:`WatchedProposer` wraps any proposer and counts calls and failed calls since
:meth:`WatchedProposer.start`; the episode runner starts it at every update and records an update
whose every call failed as *failed* (its coverage is not a measurement of the method), and
``run`` / ``bench`` / ``propose`` exit with code 4 (``GeneratorFailed``) when that happened.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from ..core import Proposal, ProposalRequest
from ..errors import GeneratorFailed
from .redact import redact

# The columns an update row gains (bench results.csv, run.json): see failure_columns().
FAILURE_COLUMNS: tuple[str, ...] = (
    "generator_failed",
    "failed_calls",
    "failures",
    "generator_error",
)


def failed_codes(dropped: dict[str, int]) -> list[str]:
    """The drop codes of ``dropped`` that mean the call itself failed."""
    return sorted(c for c in dropped if c.startswith("backend.") or c == "parse.empty")


def format_counts(codes: dict[str, int]) -> str:
    """``{"backend.timeout": 2, "parse.empty": 1}`` → ``"backend.timeout=2,parse.empty=1"``."""
    return ",".join(f"{c}={n}" for c, n in sorted(codes.items()))


@dataclass
class UpdateFailures:
    """Calls and failed calls of one update (or any span between two ``start()``).

    Attributes:
        calls: generator calls made.
        failed: how many of them failed.
        codes: failed calls by drop code.
        message: the last failure's one-line message (backend, endpoint, what, fix), redacted.
        down: the generator was declared down (GeneratorFailed) in this span.
    """

    calls: int = 0
    failed: int = 0
    codes: Counter = field(default_factory=Counter)
    message: str = ""
    down: bool = False

    @property
    def all_failed(self) -> bool:
        """Every call failed (and at least one was made, or the generator was down)."""
        return self.down or (self.calls > 0 and self.failed == self.calls)


class WatchedProposer:
    """A proposer that counts its failed calls (see the module docstring); otherwise the same.

    Attribute access falls through to the wrapped proposer (``name``, ``model``, ...).
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self._lock = threading.Lock()
        self._span = UpdateFailures()
        self.total = UpdateFailures()

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def start(self) -> None:
        """Begin a new span (one measurement update)."""
        with self._lock:
            self._span = UpdateFailures()

    def failures(self) -> UpdateFailures:
        """The counts since the last :meth:`start`."""
        with self._lock:
            s = self._span
            return UpdateFailures(s.calls, s.failed, Counter(s.codes), s.message, s.down)

    def _count(self, codes: list[str], message: str, down: bool = False) -> None:
        with self._lock:
            for s in (self._span, self.total):
                s.calls += 1
                if codes:
                    s.failed += 1
                    s.codes.update(codes)
                    s.message = message or s.message
                s.down = s.down or down

    def _last_message(self) -> str:
        f = getattr(self.inner, "last_failure", None)
        return redact(getattr(f, "message", "")) if f is not None else ""

    def propose(self, request: ProposalRequest) -> Proposal:
        try:
            prop = self.inner.propose(request)
        except GeneratorFailed as e:
            f = getattr(self.inner, "last_failure", None)
            self._count([getattr(f, "code", "backend.down")], redact(str(e)), down=True)
            raise
        codes = failed_codes(prop.dropped)
        self._count(codes, self._last_message() if codes else "")
        return prop


def failure_columns(f: UpdateFailures | None) -> dict[str, Any]:
    """The :data:`FAILURE_COLUMNS` of one update row (zeros / empty for model-based methods)."""
    if f is None:
        return {"generator_failed": 0, "failed_calls": 0, "failures": "", "generator_error": ""}
    return {
        "generator_failed": int(f.all_failed),
        "failed_calls": int(f.failed),
        "failures": format_counts(dict(f.codes)),
        "generator_error": f.message,
    }

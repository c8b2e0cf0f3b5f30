"""Keeping API keys out of everything we write or print: one function, :func:`redact`, at every sink.

A server may echo the key it was sent (in an error message, or inside an answer), and an SDK's
exception text may carry request details. So every text that came from a server or an SDK is
passed through :func:`redact` before it reaches a transcript, the response cache, a result file,
a log record or the terminal. It replaces:

* the value of every key variable in use: ``OPENAI_API_KEY``, ``ANTHROPIC_API_KEY`` and each
  ``api_key_env`` a proposer was made with (:func:`register_key_env`), read from the environment
  at call time, so a key set after start-up is covered too;
* any value registered with :func:`register_secret`;
* header values of ``Authorization`` (``Bearer``/``Basic``/bare), ``x-api-key`` and
  ``api-key`` wherever they appear in text;
* ``sk-...``-shaped tokens (OpenAI ``sk-``/``sk-proj-``, Anthropic ``sk-ant-``), even ones that
  are not the configured key (another key of the same account is as secret);
* credentials in URLs (``user:password@host``) and ``api_key=`` / ``key=`` / ``token=`` query
  parameters.

Values shorter than :data:`MIN_SECRET_CHARS` are not replaced as plain substrings: a 3-character
"key" would garble numbers and words everywhere (local servers ignore the key anyway).
"""

from __future__ import annotations

import os
import re
import threading
from typing import Any

REDACTED = "[REDACTED]"
MIN_SECRET_CHARS = 8
DEFAULT_KEY_ENVS: tuple[str, ...] = ("OPENAI_API_KEY", "ANTHROPIC_API_KEY")

_lock = threading.Lock()
_key_envs: set[str] = set(DEFAULT_KEY_ENVS)
_secrets: set[str] = set()

_PATTERNS: tuple[re.Pattern[str], ...] = (
    # Header values, as an SDK or a server may print them ("Authorization: Bearer X", JSON, repr).
    re.compile(
        r"(?i)((?:authorization|proxy-authorization)[\"']?\s*[:=]\s*[\"']?(?:bearer|basic)?\s*)"
        r"[^\s\"',;}]+"
    ),
    re.compile(r"(?i)((?:x-api-key|api-key|x-goog-api-key)[\"']?\s*[:=]\s*[\"']?)[^\s\"',;}]+"),
    re.compile(r"(?i)(\bbearer\s+)[A-Za-z0-9._~+/=-]{8,}"),
    # Key-shaped tokens: sk-..., sk-proj-..., sk-ant-api03-...
    re.compile(r"(\b)sk-[A-Za-z0-9_-]{8,}"),
    # Credentials in URLs and key-like query parameters.
    re.compile(r"(\b[a-z][a-z0-9+.-]*://)[^/\s:@]+:[^/\s@]+(?=@)"),
    re.compile(r"(?i)([?&](?:api[_-]?key|key|token|access_token|secret)=)[^&\s\"']+"),
)


def register_key_env(name: str) -> None:
    """Treat the value of environment variable ``name`` as a secret from now on."""
    if name:
        with _lock:
            _key_envs.add(name)


def register_secret(value: str) -> None:
    """Treat ``value`` itself as a secret from now on (e.g. a key that did not come from the
    environment)."""
    if value and len(value) >= MIN_SECRET_CHARS:
        with _lock:
            _secrets.add(value)


def _literal_secrets() -> list[str]:
    with _lock:
        envs, extra = sorted(_key_envs), set(_secrets)
    vals = {os.environ.get(e, "") for e in envs} | extra
    # Longest first: a key that contains another is replaced whole.
    return sorted((v for v in vals if len(v) >= MIN_SECRET_CHARS), key=len, reverse=True)


def redact(text: str) -> str:
    """``text`` with every secret (see the module docstring) replaced by ``[REDACTED]``."""
    if not text:
        return text
    for s in _literal_secrets():
        if s in text:
            text = text.replace(s, REDACTED)
    for p in _PATTERNS:  # group 1 is the part kept (a header name, a URL scheme)
        text = p.sub(lambda m: m.group(1) + REDACTED, text)
    return text


def redact_obj(obj: Any) -> Any:
    """A copy of a JSON-like object (dicts, lists, strings, numbers) with every string redacted
    (keys too)."""
    if isinstance(obj, str):
        return redact(obj)
    if isinstance(obj, dict):
        return {redact_obj(k): redact_obj(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [redact_obj(v) for v in obj]
    return obj

"""On-disk response cache: one JSON file per answer, keyed by everything that changes the answer.

The key hashes model, base URL (without credentials), prompt name and version, the messages'
text, the image's SHA-256, temperature, seed, the answer schema and the output cap. Writes are
atomic (temp file + rename) so concurrent tree expansion cannot leave a half-written entry, and
redacted (:func:`~trace_forecast.propose.redact.redact_obj`): no key reaches the disk.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse, urlunparse

from .redact import redact_obj


def sha256_hex(data: bytes | str) -> str:
    if isinstance(data, str):
        data = data.encode("utf-8")
    return hashlib.sha256(data).hexdigest()


def public_url(url: str | None) -> str | None:
    """``url`` without user:password (never record credentials that hide in a URL)."""
    if not url:
        return url
    p = urlparse(url)
    if p.username or p.password:
        netloc = p.hostname or ""
        if p.port:
            netloc += f":{p.port}"
        p = p._replace(netloc=netloc)
    return urlunparse(p)


def canonical_hash(fields: dict[str, Any]) -> str:
    """SHA-256 hex of ``fields`` as canonical JSON (sorted keys, no spaces)."""
    return sha256_hex(json.dumps(fields, sort_keys=True, separators=(",", ":"), default=str))


@dataclass(frozen=True)
class RequestFingerprint:
    """What was asked in one call, and the one place its keys are hashed.

    ``request_key``: what was asked, independent of who answers (replay finds the recorded
    answer by it); :meth:`cache_key`: that plus everything of the answering side that changes
    the answer (the response cache's key). Made from a request by
    :func:`~trace_forecast.propose.transcript.fingerprint`.
    """

    prompt_name: str
    prompt_version: str
    system: str
    user: str
    seed: int

    def _fields(self) -> dict[str, Any]:
        return {
            "prompt": self.prompt_name,
            "version": self.prompt_version,
            "system": self.system,
            "user": self.user,
            "seed": self.seed,
        }

    @property
    def request_key(self) -> str:
        return canonical_hash(self._fields())

    def cache_key(
        self,
        *,
        model: str,
        base_url: str | None,
        image_sha256: str | None,
        temperature: float | None,
        schema: dict[str, Any] | None,
        max_output_tokens: int,
    ) -> str:
        """The cache key of this request answered by ``model`` at ``base_url`` (SHA-256 hex)."""
        return canonical_hash(
            self._fields()
            | {
                "model": model,
                "base_url": public_url(base_url),
                "image": image_sha256,
                "temperature": temperature,
                "schema": canonical_hash(schema) if schema else None,
                "max_output_tokens": max_output_tokens,
            }
        )


def request_key(prompt_name: str, prompt_version: str, system: str, user: str, seed: int) -> str:
    """What was asked, independent of who answers (:attr:`RequestFingerprint.request_key`)."""
    return RequestFingerprint(prompt_name, prompt_version, system, user, seed).request_key


def cache_key(
    *,
    model: str,
    base_url: str | None,
    prompt_name: str,
    prompt_version: str,
    system: str,
    user: str,
    image_sha256: str | None,
    temperature: float | None,
    seed: int,
    schema: dict[str, Any] | None,
    max_output_tokens: int,
) -> str:
    """The cache key of one call (:meth:`RequestFingerprint.cache_key`)."""
    return RequestFingerprint(prompt_name, prompt_version, system, user, seed).cache_key(
        model=model,
        base_url=base_url,
        image_sha256=image_sha256,
        temperature=temperature,
        schema=schema,
        max_output_tokens=max_output_tokens,
    )


@dataclass(frozen=True)
class CachedAnswer:
    text: str
    input_tokens: int
    output_tokens: int


class ResponseCache:
    """A directory of ``<key[:2]>/<key>.json`` answers."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> CachedAnswer | None:
        try:
            d = json.loads(self._path(key).read_text(encoding="utf-8"))
            return CachedAnswer(d["text"], int(d["input_tokens"]), int(d["output_tokens"]))
        except (OSError, ValueError, KeyError, TypeError):
            return None  # absent or damaged: treat as a miss and overwrite

    def put(self, key: str, answer: CachedAnswer, meta: dict[str, Any] | None = None) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        d = redact_obj(
            {
                "text": answer.text,
                "input_tokens": answer.input_tokens,
                "output_tokens": answer.output_tokens,
                **(meta or {}),
            }
        )
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(d, f)
        os.replace(tmp, path)

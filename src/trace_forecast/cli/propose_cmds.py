"""CLI commands of the propose stage."""

from __future__ import annotations

from .main import app  # noqa: F401

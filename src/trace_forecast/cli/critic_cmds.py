"""CLI commands of the critic stage."""

from __future__ import annotations

from .main import app  # noqa: F401

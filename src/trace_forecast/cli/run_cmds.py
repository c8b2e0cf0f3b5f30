"""CLI commands of the run stage."""

from __future__ import annotations

from .main import app  # noqa: F401

"""CLI commands of the world stage."""

from __future__ import annotations

from .main import app  # noqa: F401

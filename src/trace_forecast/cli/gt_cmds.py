"""CLI commands of the gt stage."""

from __future__ import annotations

from .main import app  # noqa: F401

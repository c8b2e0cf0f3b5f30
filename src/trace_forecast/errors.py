"""Every error trace-forecast raises on purpose. Each says what went wrong, where, and how to fix it."""

from __future__ import annotations


class TraceError(Exception):
    """Base class of all trace-forecast errors."""


class ScenarioError(TraceError, ValueError):
    """A scenario file or object is malformed.

    Args:
        path: the file (or built-in id) the scenario came from.
        field: dotted path of the offending field, e.g. ``map.obstacles[2].radius_m``.
        reason: what is wrong and how to fix it.
    """

    def __init__(self, path: str, field: str, reason: str) -> None:
        self.path = str(path)
        self.field = field
        self.reason = reason
        super().__init__(f"{self.path}: field '{field}': {reason}")


class TrajectoryError(TraceError, ValueError):
    """A trajectory batch has the wrong shape, grid or values."""


class MissingExtra(TraceError, ImportError):
    """An optional dependency is not installed."""

    def __init__(self, package: str, extra: str, purpose: str = "") -> None:
        self.package = package
        self.extra = extra
        what = f" (needed for {purpose})" if purpose else ""
        super().__init__(
            f"{package} is not installed{what}. Install it with: pip install 'trace-forecast[{extra}]'"
        )


class BackendError(TraceError, RuntimeError):
    """A proposer backend failed after its retries (network, HTTP status, auth)."""


class ParseError(TraceError, ValueError):
    """A model's answer could not be turned into trajectories."""


class BudgetExceeded(TraceError, RuntimeError):
    """A run budget (calls, tokens) is spent; the run stops cleanly with what it has."""


class CheckpointError(TraceError, ValueError):
    """A critic checkpoint is missing, tampered with or does not match its config."""


def require(module: str, extra: str, purpose: str = ""):
    """Import ``module`` or raise :class:`MissingExtra` naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtra(module.split(".")[0], extra, purpose) from e

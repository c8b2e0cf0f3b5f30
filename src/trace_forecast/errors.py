"""Every error trace-forecast raises on purpose. Each says what went wrong, where, and how to fix it."""

from __future__ import annotations


class TraceError(Exception):
    """Base class of all trace-forecast errors.

    ``exit_code`` is what the command line exits with when this error ends a command; every code
    is listed in :data:`EXIT_CODES` and docs/reliability.md.
    """

    exit_code: int = 3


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


class InputError(TraceError, ValueError):
    """A file or option given by the user is unusable (not a scenario file, not a trajectory file)."""


class MissingExtra(TraceError, ImportError):
    """An optional dependency is not installed."""

    exit_code = 5

    def __init__(self, package: str, extra: str, purpose: str = "") -> None:
        self.package = package
        self.extra = extra
        what = f" (needed for {purpose})" if purpose else ""
        super().__init__(
            f"{package} is not installed{what}. Install it with: pip install 'trace-forecast[{extra}]'"
        )


class BackendError(TraceError, RuntimeError):
    """A proposer backend failed after its retries (network, HTTP status, auth)."""

    exit_code = 4


class GeneratorFailed(BackendError):
    """A generator produced nothing usable for the job asked (every call failed or was empty)."""


class ParseError(TraceError, ValueError):
    """A model's answer could not be turned into trajectories."""


class BudgetExceeded(TraceError, RuntimeError):
    """A run budget (calls, tokens) is spent; the run stops cleanly with what it has."""

    exit_code = 7


class CheckpointError(TraceError, ValueError):
    """A critic checkpoint is missing, tampered with or does not match its config."""

    exit_code = 6


class StoreLocked(TraceError, RuntimeError):
    """Another live process holds the result store (a second bench on the same folder)."""

    exit_code = 8


# Every exit code the command line uses (documented in docs/reliability.md).
EXIT_CODES: dict[int, str] = {
    0: "the job did what was asked",
    1: "internal error (a bug: please report it with the traceback)",
    2: "usage error: an unknown command, option or option value (from the CLI parser)",
    3: "invalid input: a scenario, trajectory or config file, or an option value, is unusable",
    4: "generator failed: the proposer (VLM backend) produced nothing usable",
    5: "a needed optional dependency (extra) is not installed",
    6: "a critic checkpoint is missing, tampered with or does not match its config",
    7: "a run budget (calls, tokens) was exceeded",
    8: "the result store is in use by another live process",
    130: "interrupted (Ctrl-C); partial results are on disk and the run resumes",
}


def require(module: str, extra: str, purpose: str = ""):
    """Import ``module`` or raise :class:`MissingExtra` naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtra(module.split(".")[0], extra, purpose) from e

"""Every error trace-forecast raises on purpose. Each says what went wrong, where, and how to fix it."""

from __future__ import annotations


class TraceError(Exception):
    """Base class of all trace-forecast errors.

    ``exit_code`` is what the command line exits with when this error ends a command; every code
    is listed in :data:`EXIT_CODES` and docs/reliability.md.
    """

    exit_code: int = 3

    def __reduce__(self):
        # Pickle rebuilds an exception as ``cls(*self.args)``, which breaks every subclass whose
        # __init__ takes other arguments than its message (ScenarioError(path, field, reason)):
        # a process pool then reports BrokenProcessPool instead of the error. Rebuild without
        # calling __init__, restoring the message, the fields and a changed exit code as they were.
        return (_rebuild_error, (type(self), self.args, self.__dict__.copy()))


def _rebuild_error(cls: type, args: tuple, state: dict) -> TraceError:
    e = cls.__new__(cls)
    e.args = args
    e.__dict__.update(state)
    return e


def _locate(e: TraceError, path: str, field: str, reason: str) -> str:
    """Set ``e.path, e.field, e.reason``; the one-line message ``path: field 'f': reason``."""
    e.path, e.field, e.reason = str(path), field, reason
    return f"{e.path}: field '{field}': {reason}"


class ScenarioError(TraceError, ValueError):
    """A scenario file or object is malformed.

    Args:
        path: the file (or built-in id) the scenario came from.
        field: dotted path of the offending field, e.g. ``map.obstacles[2].radius_m``.
        reason: what is wrong and how to fix it.
    """

    def __init__(self, path: str, field: str, reason: str) -> None:
        super().__init__(_locate(self, path, field, reason))


class TrajectoryError(TraceError, ValueError):
    """A trajectory batch has the wrong shape, grid or values."""


class TrajectoryFileError(TrajectoryError):
    """A trajectory FILE (``{"t0_s", "dt_s", "trajectories"}``) is unusable.

    Args:
        path: the file.
        field: where in it, e.g. ``trajectories[3][7]`` or ``t0_s`` (``<file>`` for the whole file).
        reason: what is wrong and how to fix it.
    """

    def __init__(self, path: str, field: str, reason: str) -> None:
        super().__init__(_locate(self, path, field, reason))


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


def check_writable(path, option: str, kind: str = "file") -> None:
    """Raise :class:`InputError` naming ``option`` now if ``path`` cannot be written as a ``kind``
    (``"file"`` or ``"folder"``), so a command fails before it computes anything rather than with
    a traceback at the end. Nothing is created: the nearest existing ancestor must be a writable
    folder, and an existing ``path`` must be of the right kind."""
    import os
    from pathlib import Path

    if path is None:
        return
    p = Path(path)
    if p.exists():
        if kind == "folder" and not p.is_dir():
            raise InputError(
                f"{option} {p}: is a file, and a folder is needed here; pass another path or "
                "remove the file"
            )
        if kind == "file" and p.is_dir():
            raise InputError(f"{option} {p}: is a folder; pass a file path in it (e.g. {p}/NAME)")
        if not os.access(p, os.W_OK):
            raise InputError(f"{option} {p}: is not writable; pass a path you can write to")
        return
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(
            f"{option} {p}: {anc} is a file, so nothing can be written below it; pass another path"
        )
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{option} {p}: {anc} is not writable; pass a path you can write to")

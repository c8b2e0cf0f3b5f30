"""Process hygiene of a bench: one bench per result store, and workers that die with their bench.

* :class:`StoreLock`: ``DIR/results.lock``, an exclusive ``flock`` held for the whole run. The
  kernel drops it when its holder dies (``kill -9`` included), so a lock file left behind by a
  dead bench never blocks the next one; a live holder makes a second bench fail at once with
  :class:`~trace_forecast.errors.StoreLocked` naming its pid.
* :func:`watch_parent`: run in every pool worker when it starts. On Linux
  ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` has the kernel kill the worker the moment its parent dies;
  everywhere a daemon thread polls ``getppid()`` and exits once the worker has been re-parented.
  A worker killed this way loses only the (task, method, run) it was computing: each is stored in
  one transaction once finished.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import warnings
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..errors import StoreLocked

LOCK_NAME = "results.lock"
PARENT_POLL_S = 0.25  # [s] the watchdog's period: how long an orphaned worker may outlive its bench


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


class StoreLock:
    """An exclusive lock on a bench folder (``with StoreLock(dir): ...``); see the module doc."""

    def __init__(self, folder: str | Path) -> None:
        self.path = Path(folder) / LOCK_NAME
        self._fd: int | None = None

    def holder(self) -> dict[str, Any]:
        """What the lock file says about its last holder (``{}`` if nothing readable)."""
        try:
            return json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return {}

    def acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # no flock (Windows): run unlocked rather than not at all
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreLocked(self._busy_message()) from None
        except OSError as e:  # a file system without locks (some network mounts)
            os.close(fd)
            warnings.warn(
                f"cannot lock {self.path} ({e.strerror}); running without the one-bench-per-"
                "folder guard: do not start a second bench on this folder",
                stacklevel=2,
            )
            return
        # Ours now; whatever pid the file names (a killed bench) is stale and overwritten.
        os.ftruncate(fd, 0)
        info = {
            "pid": os.getpid(),
            "host": os.uname().nodename if hasattr(os, "uname") else "",
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "argv": sys.argv[:1],
        }
        os.write(fd, json.dumps(info).encode())
        self._fd = fd

    def _busy_message(self) -> str:
        h = self.holder()
        pid = h.get("pid")
        folder = self.path.parent
        if isinstance(pid, int) and not _pid_alive(pid):
            who = (
                f"bench pid {pid} has exited but processes it started still hold the lock; "
                "wait a few seconds and retry"
            )
        elif pid is not None:
            who = f"bench pid {pid} (started {h.get('started', '?')}) is running on it"
        else:
            who = "another process holds it"
        return (
            f"{folder} is in use: {who}. Wait for it to finish, stop it (kill {pid or 'PID'}; "
            "the stored runs are kept and resume), or use another --out folder"
        )

    def release(self) -> None:
        if self._fd is None:
            return
        import fcntl

        os.ftruncate(self._fd, 0)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> StoreLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def watch_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Make this (worker) process die with ``parent_pid``; a process pool's ``initializer``."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still holds
    if os.getppid() != parent_pid:  # the parent died before this worker got here
        os._exit(1)
    threading.Thread(
        target=_watch, args=(parent_pid, poll_s), daemon=True, name="trace-forecast-parent-watch"
    ).start()


def _watch(parent_pid: int, poll_s: float) -> None:
    while True:
        time.sleep(poll_s)
        if os.getppid() != parent_pid:
            # os._exit, not sys.exit: skip atexit and the pool's own shutdown (its parent is gone).
            os._exit(1)

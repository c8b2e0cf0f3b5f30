"""``--src DIR`` for the benchmark scripts: import ``trace_forecast`` from another source tree.

Read from ``sys.argv`` before the package is imported (the option decides which package that is),
so a script measures another commit's tree with the same code: ``python benchmarks/X.py --src
/path/to/other/src``. The scripts still declare ``--src`` to argparse for their ``--help``.
"""

from __future__ import annotations

import os
import sys


def pre_option(flag: str) -> str | None:
    """An option's value read before the package is imported (``--src`` decides which one)."""
    for i, arg in enumerate(sys.argv):
        if arg == flag and i + 1 < len(sys.argv):
            return sys.argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def use_src() -> str | None:
    """Put ``--src DIR`` first on ``sys.path`` (if given); returns it."""
    src = pre_option("--src")
    if src:
        sys.path.insert(0, os.path.abspath(src))
    return src

"""docs/reliability.md states the exit codes the code uses: same codes, same meanings, and every
error class named in a row really exits with that row's code."""

from __future__ import annotations

import re
from pathlib import Path

import trace_forecast.errors as errors

DOC = Path(__file__).parents[1] / "docs/reliability.md"


def _rows() -> dict[int, tuple[str, str]]:
    text = DOC.read_text()
    section = text.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for m in re.finditer(r"^\|\s*(\d+)\s*\|([^|]+)\|([^|]*)\|\s*$", section, re.M):
        rows[int(m[1])] = (m[2].strip(), m[3])
    return rows


def test_exit_code_table_matches_the_code():
    rows = _rows()
    assert {c: m for c, (m, _) in rows.items()} == errors.EXIT_CODES
    named = set()
    for code, (_, classes) in rows.items():
        for name in re.findall(r"`(\w+)`", classes):
            cls = getattr(errors, name, None)
            if isinstance(cls, type) and issubclass(cls, errors.TraceError):
                assert cls.exit_code == code, f"{name} exits {cls.exit_code}, the doc says {code}"
                named.add(name)
    every = {
        n
        for n, c in vars(errors).items()
        if isinstance(c, type) and issubclass(c, errors.TraceError)
    }
    assert every - {"TraceError"} <= named, f"not in the table: {every - named - {'TraceError'}}"

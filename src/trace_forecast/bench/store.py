"""The bench's result store: one SQLite file, one row per finished (task, method, proposer, run).

A (task, method, run) is written in one transaction with all its update rows, only once it has
finished, so a bench killed at any moment leaves either all of a run or none of it; on restart the
runner skips what is stored. ``INSERT OR IGNORE`` on the key makes a duplicate write harmless.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    task TEXT NOT NULL, method TEXT NOT NULL, proposer TEXT NOT NULL, run INTEGER NOT NULL,
    rows_json TEXT NOT NULL, finished_at TEXT DEFAULT CURRENT_TIMESTAMP,
    PRIMARY KEY (task, method, proposer, run)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class ResultStore:
    """``DIR/results.sqlite``: finished runs (each with its per-update rows as JSON)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as con:
            con.executescript(_SCHEMA)

    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=30)
        con.execute("PRAGMA journal_mode=WAL")
        return con

    def done(self) -> set[tuple[str, str, str, int]]:
        """Keys ``(task, method, proposer, run)`` already stored."""
        with self._connect() as con:
            return {
                (t, m, p, int(r))
                for t, m, p, r in con.execute("SELECT task, method, proposer, run FROM runs")
            }

    def add(
        self, task: str, method: str, proposer: str, run: int, rows: list[dict[str, Any]]
    ) -> bool:
        """Store one finished run atomically; False if it was already there."""
        with self._connect() as con:
            cur = con.execute(
                "INSERT OR IGNORE INTO runs (task, method, proposer, run, rows_json) "
                "VALUES (?, ?, ?, ?, ?)",
                (task, method, proposer, int(run), json.dumps(rows, default=_json_default)),
            )
            return cur.rowcount == 1

    def rows(self) -> list[dict[str, Any]]:
        """Every stored update row, ordered by task, method, proposer, run, update."""
        with self._connect() as con:
            got = con.execute(
                "SELECT rows_json FROM runs ORDER BY task, method, proposer, run"
            ).fetchall()
        out = [r for (j,) in got for r in json.loads(j)]
        return sorted(
            out, key=lambda r: (r["task"], r["method"], r["proposer"], r["run"], r["update"])
        )

    def count(self) -> int:
        with self._connect() as con:
            return int(con.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def set_meta(self, key: str, value: Any) -> None:
        with self._connect() as con:
            con.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                (key, json.dumps(value, default=_json_default)),
            )

    def meta(self) -> dict[str, Any]:
        with self._connect() as con:
            return {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot store {type(o).__name__} in the result store")

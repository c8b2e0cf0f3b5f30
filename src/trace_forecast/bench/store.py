"""The bench's result store: one SQLite file, one row per finished (task, method, proposer,
variant, run) (see :mod:`.plan` for what the key means).

A (task, method, run) is written in one transaction with all its update rows, only once it has
finished, so a bench killed at any moment leaves either all of a run or none of it; on restart the
runner skips what is stored. ``INSERT OR IGNORE`` on the key makes a duplicate write harmless.
A store written before the key had its ``variant`` is migrated on opening: its runs keep their
rows under the variant ``v1-unknown``, which no bench asks for, so they are rerun, never mixed in.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

_RUNS = """CREATE TABLE IF NOT EXISTS runs (
    task TEXT NOT NULL, method TEXT NOT NULL, proposer TEXT NOT NULL,
    variant TEXT NOT NULL DEFAULT '', run INTEGER NOT NULL,
    identity_json TEXT NOT NULL DEFAULT '{}', rows_json TEXT NOT NULL,
    finished_at TEXT DEFAULT CURRENT_TIMESTAMP,
    PRIMARY KEY (task, method, proposer, variant, run)
)"""
_META = "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
LEGACY_VARIANT = "v1-unknown"
_KEY = "task, method, proposer, variant, run"


class ResultStore:
    """``DIR/results.sqlite``: finished runs (each with its per-update rows as JSON)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as con:
            cols = {r[1] for r in con.execute("PRAGMA table_info(runs)")}
        if cols and "variant" not in cols:
            self._migrate_v1()
        with self._connect() as con:
            con.execute(_RUNS)
            con.execute(_META)

    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=30)
        con.execute("PRAGMA journal_mode=WAL")
        return con

    def done(self) -> set[tuple[str, str, str, str, int]]:
        """Keys ``(task, method, proposer, variant, run)`` already stored."""
        with self._connect() as con:
            return {
                (t, m, p, v, int(r)) for t, m, p, v, r in con.execute(f"SELECT {_KEY} FROM runs")
            }

    def add(
        self,
        task: str,
        method: str,
        proposer: str,
        run: int,
        rows: list[dict[str, Any]],
        variant: str = "",
        identity: dict[str, Any] | None = None,
    ) -> bool:
        """Store one finished run atomically; False if it was already there."""
        with self._connect() as con:
            cur = con.execute(
                f"INSERT OR IGNORE INTO runs ({_KEY}, identity_json, rows_json) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    task,
                    method,
                    proposer,
                    variant,
                    int(run),
                    json.dumps(identity or {}, sort_keys=True),
                    json.dumps(rows, default=_json_default),
                ),
            )
            return cur.rowcount == 1

    def rows(self, keys: Any = None) -> list[dict[str, Any]]:
        """Stored update rows (each with its run's ``variant``), ordered by task, method,
        proposer, run, update; only the runs whose key ``(task, method, proposer, variant, run)``
        is in ``keys`` if given."""
        want = None if keys is None else {tuple(k) for k in keys}
        with self._connect() as con:
            got = con.execute(f"SELECT {_KEY}, rows_json FROM runs").fetchall()
        out = []
        for t, m, p, v, r, j in got:
            if want is not None and (t, m, p, v, int(r)) not in want:
                continue
            out.extend({**row, "variant": v} for row in json.loads(j))
        return sorted(
            out, key=lambda r: (r["task"], r["method"], r["proposer"], r["run"], r["update"])
        )

    def _migrate_v1(self) -> None:
        """Rebuild a pre-variant ``runs`` table under the new key, in one transaction (a kill
        leaves the old table or the new one), its runs marked LEGACY_VARIANT."""
        con = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        try:
            con.execute("BEGIN IMMEDIATE")
            con.execute("ALTER TABLE runs RENAME TO runs_v1")
            con.execute(_RUNS)
            con.execute(
                f"INSERT OR IGNORE INTO runs ({_KEY}, rows_json, finished_at) "
                "SELECT task, method, proposer, ?, run, rows_json, finished_at FROM runs_v1",
                (LEGACY_VARIANT,),
            )
            con.execute("DROP TABLE runs_v1")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        finally:
            con.close()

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

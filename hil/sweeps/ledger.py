"""The sweep's ledger: one SQLite file (DIR/ledger.sqlite), one row per run, committed as each run ends.

A run's row is written in one transaction (INSERT OR IGNORE on the run index, the primary key), so a sweep
killed at any point (kill -9 included) leaves every finished run in the ledger exactly once and no half
row; `hil sweep SPEC --resume DIR` reads which runs are there and runs only the others. The meta table
keeps the spec's text and hash (a resume with another spec is refused).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path
from typing import Any

LEDGER = "ledger.sqlite"


def spec_hash(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Ledger:
    """The ledger of one sweep folder (created when missing)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / LEDGER
        # autocommit mode: each statement below is its own transaction (a row is on disk when add returns)
        self._db = sqlite3.connect(self.path, isolation_level=None, timeout=30.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        self._db.execute("CREATE TABLE IF NOT EXISTS runs (run INTEGER PRIMARY KEY, row TEXT NOT NULL)")

    def meta(self, key: str) -> str | None:
        r = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if r is None else r[0]

    def set_meta(self, key: str, value: str) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

    def add(self, row: dict[str, Any]) -> bool:
        """Commit one run's row; False when that run is already there (the first row is kept)."""
        cur = self._db.execute(
            "INSERT OR IGNORE INTO runs (run, row) VALUES (?, ?)", (int(row["run"]), json.dumps(row))
        )
        return cur.rowcount == 1

    def done(self) -> set[int]:
        return {r[0] for r in self._db.execute("SELECT run FROM runs")}

    def rows(self) -> list[dict[str, Any]]:
        """Every row, by run index."""
        return [json.loads(r[0]) for r in self._db.execute("SELECT row FROM runs ORDER BY run")]

    def count(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def close(self) -> None:
        self._db.close()

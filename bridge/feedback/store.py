"""A durable queue of preference queries and their answers, in one SQLite file in the run's folder.

Both sides use it: the RLHF loop adds the pairs it wants labelled and reads the answers back; the web page
shows pending pairs and records answers. Every answer is committed before ``answer`` returns, a query takes
one answer only (the first; a repeated identical answer is acknowledged again), and nothing is ever deleted,
so restarting either side loses nothing.
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Iterable

from bridge.sim.episode import Episode

# Answer → preference label μ for the first (top) trajectory; "not sure" drops the pair.
ANSWERS: dict[str, float | None] = {"top": 1.0, "same": 0.5, "bottom": 0.0, "not_sure": None}

_SCHEMA = """
CREATE TABLE IF NOT EXISTS queries (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    round INTEGER NOT NULL,
    created REAL NOT NULL,
    first TEXT NOT NULL,
    second TEXT NOT NULL,
    answer TEXT,
    labeller TEXT,
    answered_at REAL,
    consumed INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS pending ON queries (answer, id);
"""


class AlreadyAnswered(ValueError):
    """A different answer was given to a query that already has one."""


@dataclasses.dataclass(frozen=True)
class Query:
    """A pair of episodes to compare, and its answer if it has one.

    Attributes:
        id: the query's id. round: the RLHF round that asked it. created: when (Unix time).
        first, second: the two episodes ("top" and "bottom" on the page).
        answer: one of :data:`ANSWERS`, or ``None`` while pending.
        labeller: who answered. answered_at: when. consumed: the loop has read the answer.
    """

    id: int
    round: int
    created: float
    first: Episode
    second: Episode
    answer: str | None = None
    labeller: str | None = None
    answered_at: float | None = None
    consumed: bool = False

    @property
    def label(self) -> float | None:
        """The preference μ for ``first`` (``None`` if pending or "not sure")."""
        return None if self.answer is None else ANSWERS[self.answer]


class QueryStore:
    """The queue in ``path`` (created if missing). Safe to share between threads and processes.

    Args:
        path: the SQLite file.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, timeout=30, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")  # an acknowledged answer survives a power cut
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        """Close the connection."""
        self._db.close()

    def add(self, round: int, pairs: Iterable[tuple[Episode, Episode]]) -> list[int]:
        """Queue pairs for labelling (one transaction); returns their ids."""
        now = time.time()
        rows = [(round, now, json.dumps(a.to_dict()), json.dumps(b.to_dict())) for a, b in pairs]
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            first_id = self._db.execute("SELECT COALESCE(MAX(id), 0) FROM queries").fetchone()[0] + 1
            self._db.executemany("INSERT INTO queries (round, created, first, second) VALUES (?, ?, ?, ?)", rows)
            self._db.execute("COMMIT")
        return list(range(first_id, first_id + len(rows)))

    def get(self, query_id: int) -> Query | None:
        """The query with this id, or ``None``."""
        row = self._fetch("SELECT * FROM queries WHERE id = ?", (query_id,))
        return row[0] if row else None

    def next_pending(self, after: int = 0) -> Query | None:
        """The oldest pending query with an id above ``after`` (or the oldest of all if none)."""
        rows = self._fetch("SELECT * FROM queries WHERE answer IS NULL AND id > ? ORDER BY id LIMIT 1", (after,))
        if not rows and after:
            rows = self._fetch("SELECT * FROM queries WHERE answer IS NULL ORDER BY id LIMIT 1", ())
        return rows[0] if rows else None

    def answer(self, query_id: int, answer: str, labeller: str = "") -> Query:
        """Record ``answer`` for a query, durably, before returning it.

        Raises:
            ValueError: for an answer outside :data:`ANSWERS`.
            KeyError: for an unknown query.
            AlreadyAnswered: if the query already has a different answer.
        """
        if answer not in ANSWERS:
            raise ValueError(f"unknown answer {answer!r}; allowed: {', '.join(ANSWERS)}")
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                updated = self._db.execute(
                    "UPDATE queries SET answer = ?, labeller = ?, answered_at = ? WHERE id = ? AND answer IS NULL",
                    (answer, labeller, time.time(), query_id),
                ).rowcount
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        query = self.get(query_id)
        if query is None:
            raise KeyError(f"no query {query_id}")
        if not updated and query.answer != answer:
            raise AlreadyAnswered(f"query {query_id} was already answered {query.answer!r}")
        return query

    def unconsumed_answers(self) -> list[Query]:
        """Answered queries the loop has not read yet, oldest first."""
        return self._fetch("SELECT * FROM queries WHERE answer IS NOT NULL AND consumed = 0 ORDER BY id", ())

    def mark_consumed(self, ids: Iterable[int]) -> None:
        """Record that the loop has read these answers."""
        with self._lock:
            self._db.executemany("UPDATE queries SET consumed = 1 WHERE id = ?", [(i,) for i in ids])

    def counts(self, round: int | None = None) -> dict[str, int]:
        """``answered``, ``pending``, ``dropped`` ("not sure") and ``total``; also ``round_*`` for ``round``."""
        def count(where: str, args=()) -> int:
            return self._db.execute(f"SELECT COUNT(*) FROM queries WHERE {where}", args).fetchone()[0]

        with self._lock:  # one connection serves every thread of the web server: no interleaved statements
            out = {
                "answered": count("answer IS NOT NULL"), "pending": count("answer IS NULL"),
                "dropped": count("answer = 'not_sure'"), "total": count("1"),
            }
            if round is not None:
                out["round_answered"] = count("round = ? AND answer IS NOT NULL", (round,))
                out["round_total"] = count("round = ?", (round,))
        return out

    def latest_round(self) -> int | None:
        """The highest round that has queued a query (``None`` for an empty store)."""
        with self._lock:
            return self._db.execute("SELECT MAX(round) FROM queries").fetchone()[0]

    def _fetch(self, sql: str, args: tuple) -> list[Query]:
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [
            Query(r[0], r[1], r[2], Episode.from_dict(json.loads(r[3])), Episode.from_dict(json.loads(r[4])),
                  r[5], r[6], r[7], bool(r[8]))
            for r in rows
        ]

"""SQLite index of episodes, their results, human labels and API keys, shared by API workers and CLI runs.

Several processes and threads write at once (one per running episode), so: WAL mode (readers never block the
writer), a 30 s busy timeout, a fresh connection per call (nothing shared across threads or forks), and every
write in ``BEGIN IMMEDIATE`` so two writers queue on the lock instead of failing with "database is locked".
"""

from __future__ import annotations

import hashlib
import json
import secrets
import sqlite3
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1
BUSY_TIMEOUT_S = 30.0
STATUSES = ("running", "finished", "failed", "recovered")
KEY_PREFIX = "ea_"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS episodes (
    id TEXT PRIMARY KEY,
    owner TEXT,
    policy TEXT,
    task TEXT,
    seed INTEGER,
    env TEXT,
    model TEXT,
    action_interface TEXT,
    path TEXT,
    status TEXT NOT NULL CHECK (status IN ('running', 'finished', 'failed', 'recovered')),
    steps INTEGER NOT NULL DEFAULT 0,
    rounds INTEGER NOT NULL DEFAULT 0,
    success INTEGER,
    partial_credit REAL,
    judge TEXT,
    failure TEXT,
    label TEXT,
    created REAL NOT NULL,
    finished REAL,
    extra TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS episodes_owner ON episodes (owner, created);
CREATE INDEX IF NOT EXISTS episodes_policy_task ON episodes (policy, task);
CREATE TABLE IF NOT EXISTS labels (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    episode_id TEXT NOT NULL REFERENCES episodes (id) ON DELETE CASCADE,
    annotator TEXT NOT NULL,
    success INTEGER,
    stage REAL,
    note TEXT,
    created REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS labels_episode ON labels (episode_id, created);
CREATE TABLE IF NOT EXISTS api_keys (
    key_hash TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    created REAL NOT NULL,
    revoked INTEGER NOT NULL DEFAULT 0
);
"""

EPISODE_COLUMNS = (
    "id owner policy task seed env model action_interface path status steps rounds success partial_credit judge "
    "failure label created finished extra"
).split()
UPDATABLE = frozenset(EPISODE_COLUMNS) - {"id", "owner", "created"}
FILTERABLE = frozenset(EPISODE_COLUMNS) - {"judge", "extra"}
_JSON_COLUMNS = ("judge", "extra")


def hash_key(key: str) -> str:
    """API keys are stored only as their SHA-256: a leaked database leaks no usable key."""
    return hashlib.sha256(key.encode()).hexdigest()


def _encode(column: str, value: Any) -> Any:
    """Python value → column value (JSON for judge/extra, 0/1 for success), validating status."""
    if column in _JSON_COLUMNS:
        return None if value is None and column == "judge" else json.dumps(value if value is not None else {})
    if column == "success" and value is not None:
        return int(bool(value))
    if column == "status" and value not in STATUSES:
        raise ValueError(f"status must be one of {STATUSES}, got {value!r}")
    return value


def _decode(row: sqlite3.Row) -> dict[str, Any]:
    out = dict(row)
    for column in _JSON_COLUMNS:
        if out.get(column) is not None:
            out[column] = json.loads(out[column])
    if out.get("success") is not None:
        out["success"] = bool(out["success"])
    return out


class EpisodeIndex:
    """Episodes, labels and API keys in one SQLite file; safe to use from many threads and processes."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._init_schema()

    # ---- connections ----------------------------------------------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        conn = self._connect()
        try:
            yield conn
        finally:
            conn.close()

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One immediate transaction: takes the write lock up front, so the busy timeout applies and it waits."""
        conn = self._connect()
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")
        finally:
            conn.close()

    def _init_schema(self) -> None:
        # Switching a new file to WAL can fail with "database is locked" at once, without the busy handler, when
        # another process is switching it at the same moment (seen with 2 processes + 8 threads on a loaded
        # 2-core machine); the switch is idempotent, so retry it for as long as the busy timeout.
        deadline = time.monotonic() + BUSY_TIMEOUT_S
        while True:
            conn = self._connect()
            try:
                conn.execute("PRAGMA journal_mode = WAL")  # persistent: stored in the database file
                break
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
            finally:
                conn.close()
        with self._write() as conn:
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    conn.execute(statement)
            row = conn.execute("SELECT version FROM schema_version").fetchone()
            if row is None:
                conn.execute("INSERT INTO schema_version (version) VALUES (?)", (SCHEMA_VERSION,))
            elif row["version"] > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{self.path} has index schema version {row['version']}; this code knows only {SCHEMA_VERSION}"
                )

    @property
    def schema_version(self) -> int:
        with self._read() as conn:
            return int(conn.execute("SELECT version FROM schema_version").fetchone()["version"])

    # ---- episodes -------------------------------------------------------------------------------------------

    def add_episode(
        self,
        *,
        owner: str | None,
        policy: str | None = None,
        task: str | None = None,
        seed: int | None = None,
        env: str | None = None,
        model: str | None = None,
        action_interface: str | None = None,
        path: str | None = None,
        status: str = "running",
        extra: dict[str, Any] | None = None,
    ) -> str:
        """Register an episode (usually as it starts) and return its new id."""
        episode_id = uuid.uuid4().hex
        values = {
            "id": episode_id,
            "owner": owner,
            "policy": policy,
            "task": task,
            "seed": seed,
            "env": env,
            "model": model,
            "action_interface": action_interface,
            "path": None if path is None else str(path),
            "status": _encode("status", status),
            "created": time.time(),
            "extra": _encode("extra", extra),
        }
        columns = ", ".join(values)
        marks = ", ".join("?" for _ in values)
        with self._write() as conn:
            conn.execute(f"INSERT INTO episodes ({columns}) VALUES ({marks})", tuple(values.values()))
        return episode_id

    def update_episode(self, episode_id: str, **fields: Any) -> None:
        """Set some columns; a terminal status stamps ``finished`` unless given. Unknown id → KeyError."""
        unknown = sorted(set(fields) - UPDATABLE)
        if unknown:
            raise ValueError(f"update_episode: unknown or read-only field(s) {unknown}; allowed: {sorted(UPDATABLE)}")
        if not fields:
            return
        if fields.get("status") in ("finished", "failed", "recovered") and "finished" not in fields:
            fields["finished"] = time.time()
        if "path" in fields and fields["path"] is not None:
            fields["path"] = str(fields["path"])
        assignments = ", ".join(f"{name} = ?" for name in fields)
        values = tuple(_encode(name, value) for name, value in fields.items())
        with self._write() as conn:
            cursor = conn.execute(f"UPDATE episodes SET {assignments} WHERE id = ?", (*values, episode_id))
            if cursor.rowcount == 0:
                raise KeyError(f"no episode {episode_id!r}")

    def get(self, episode_id: str, owner: str | None = None) -> dict[str, Any] | None:
        """The episode, or None if it does not exist or belongs to someone other than ``owner``."""
        with self._read() as conn:
            row = conn.execute("SELECT * FROM episodes WHERE id = ?", (episode_id,)).fetchone()
        if row is None or (owner is not None and row["owner"] != owner):
            return None
        return _decode(row)

    def list(self, owner: str | None = None, limit: int | None = None, **filters: Any) -> list[dict[str, Any]]:
        """Episodes (oldest first), optionally only ``owner``'s and those whose columns equal ``filters``."""
        unknown = sorted(set(filters) - FILTERABLE)
        if unknown:
            raise ValueError(f"list: unknown filter(s) {unknown}; allowed: {sorted(FILTERABLE)}")
        if owner is not None:
            filters["owner"] = owner
        where = " AND ".join(f"{name} IS ?" for name in filters) or "1"
        values = [_encode(name, value) for name, value in filters.items()]
        sql = f"SELECT * FROM episodes WHERE {where} ORDER BY created, rowid"
        if limit is not None:
            sql += " LIMIT ?"
            values.append(int(limit))
        with self._read() as conn:
            return [_decode(row) for row in conn.execute(sql, values)]

    # ---- labels ---------------------------------------------------------------------------------------------

    def add_label(
        self, episode_id: str, annotator: str, success: bool | None, stage: float | None = None, note: str = ""
    ) -> int:
        """Record a human judgement of an episode (kept alongside, and later preferred over, the judge's)."""
        if not annotator:
            raise ValueError("add_label: annotator must be a non-empty name")
        with self._write() as conn:
            row = conn.execute("SELECT env FROM episodes WHERE id = ?", (episode_id,)).fetchone()
            if row is None:
                raise KeyError(f"no episode {episode_id!r}")
            if row[0] == "twin":  # the simulator measured it: ground truth takes no human labels
                raise ValueError(
                    f"add_label: episode {episode_id!r} is a twin episode, whose outcome is ground truth; "
                    "label world-model episodes only"
                )
            cursor = conn.execute(
                "INSERT INTO labels (episode_id, annotator, success, stage, note, created) VALUES (?, ?, ?, ?, ?, ?)",
                (episode_id, annotator, _encode("success", success), stage, note, time.time()),
            )
            return int(cursor.lastrowid)

    def labels(self, episode_id: str) -> list[dict[str, Any]]:
        """Human labels of an episode, oldest first."""
        with self._read() as conn:
            rows = conn.execute("SELECT * FROM labels WHERE episode_id = ? ORDER BY created, id", (episode_id,))
            return [_decode(row) for row in rows]

    # ---- API keys -------------------------------------------------------------------------------------------

    def create_key(self, name: str) -> str:
        """A new API key for owner ``name``; the plaintext is returned once and never stored."""
        if not name:
            raise ValueError("create_key: name must be non-empty")
        key = KEY_PREFIX + secrets.token_urlsafe(24)
        with self._write() as conn:
            conn.execute(
                "INSERT INTO api_keys (key_hash, name, created, revoked) VALUES (?, ?, ?, 0)",
                (hash_key(key), name, time.time()),
            )
        return key

    def check_key(self, key: str) -> str | None:
        """The owner name of a valid, unrevoked key, else None."""
        if not key or not key.startswith(KEY_PREFIX):
            return None
        with self._read() as conn:
            row = conn.execute("SELECT name, revoked FROM api_keys WHERE key_hash = ?", (hash_key(key),)).fetchone()
        return None if row is None or row["revoked"] else str(row["name"])

    def revoke_key(self, key: str) -> bool:
        """Revoke a key; True if it existed and was active."""
        with self._write() as conn:
            sql = "UPDATE api_keys SET revoked = 1 WHERE key_hash = ? AND revoked = 0"
            cursor = conn.execute(sql, (hash_key(key),))
            return cursor.rowcount > 0

"""A response cache on disk (SQLite): re-running an evaluation costs no queries.

Keyed by backend, model, messages, output format, sampling parameters and the query's sample
key (seed, step, query, agent). Failed queries are
never cached. Safe for concurrent episodes (one connection per call, WAL journal)."""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
from pathlib import Path
from typing import Sequence

from readjax.planning.llm.base import Completion, Message, OutputFormat, QueryContext


class CachedBackend:
    def __init__(self, backend, path: str | Path, params: dict | None = None):
        self.backend = backend
        self.name, self.simulated = backend.name, backend.simulated
        self.params = dict(params or {})
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("CREATE TABLE IF NOT EXISTS responses (key TEXT PRIMARY KEY, text TEXT, "
                       "prompt_tokens INTEGER, completion_tokens INTEGER)")

    def _connect(self):
        return sqlite3.connect(self.path, timeout=30)

    def key(self, messages: Sequence[Message], output: OutputFormat | None, context: QueryContext | None) -> str:
        blob = json.dumps({"backend": self.name, "params": self.params, "messages": list(messages),
                           "output": output.regex() if output else None,
                           "sample": list(context.sample_key) if context else None}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion:
        k = self.key(messages, output, context)
        with self._lock, self._connect() as db:
            row = db.execute("SELECT text, prompt_tokens, completion_tokens FROM responses WHERE key=?",
                             (k,)).fetchone()
        if row is not None:
            return Completion(row[0], row[1], row[2], cached=True)
        c = self.backend.complete(messages, output, context)
        if c.ok:
            with self._lock, self._connect() as db:
                db.execute("INSERT OR REPLACE INTO responses VALUES (?, ?, ?, ?)",
                           (k, c.text, c.prompt_tokens, c.completion_tokens))
        return c

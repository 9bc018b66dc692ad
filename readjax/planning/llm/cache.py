"""A response cache on disk (SQLite): re-running an evaluation costs no queries.

Keyed by a SHA-256 hash of backend, model, messages, output format, sampling parameters
(temperature, max_tokens, top_p when set; with the answer cap `max_response_chars`) and the
query's sample key (seed, step, query, agent): the key itself holds none of them. Failed queries are never cached. Text is scrubbed of the API key
(the backend's `scrub`, when it has one) before it is written and again when it is read. Safe
for concurrent episodes (one connection per call, WAL journal).

A file that is not a readjax cache (garbage, another database, unreadable) is an LLMSpecError
when the backend is made, naming the file and what to do. Should the file fail later in a run,
the answers are still returned (uncached) with one warning.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sqlite3
import threading
import warnings
from contextlib import closing
from pathlib import Path
from typing import Sequence

from readjax.planning.llm.base import Completion, LLMSpecError, Message, OutputFormat, QueryContext

COLUMNS = ("key", "text", "prompt_tokens", "completion_tokens", "truncated", "original_chars")
ADDED = {"truncated": "INTEGER DEFAULT 0", "original_chars": "INTEGER"}   # columns newer than the first caches


class CachedBackend:
    def __init__(self, backend, path: str | Path, params: dict | None = None):
        self.backend = backend
        self.name, self.simulated = backend.name, backend.simulated
        self.settings = getattr(backend, "settings", None)
        self.params = dict(params or {})
        self.path = Path(path)
        self._scrub = getattr(backend, "scrub", None) or (lambda text: text)
        if hasattr(backend, "count_tokens"):        # the planner fits prompts to the model's context
            self.context_tokens, self.count_tokens = backend.context_tokens, backend.count_tokens
        self._lock = threading.Lock()
        self._warned = False
        prepare_cache(self.path)

    def _connect(self):
        return _connect(self.path)

    def key(self, messages: Sequence[Message], output: OutputFormat | None, context: QueryContext | None) -> str:
        blob = json.dumps({"backend": self.name, "params": self.params, "messages": list(messages),
                           "output": output.regex() if output else None,
                           "sample": list(context.sample_key) if context else None}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    def _failed(self, e: Exception) -> None:
        if not self._warned:
            self._warned = True
            warnings.warn(f"the LLM response cache {self.path} failed ({e}); answers are no longer cached "
                          f"(delete the file or pass --cache false)", RuntimeWarning, stacklevel=3)

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion:
        k = self.key(messages, output, context)
        row = None
        try:
            with self._lock, closing(self._connect()) as db:
                row = db.execute(f"SELECT {', '.join(COLUMNS[1:])} FROM responses WHERE key=?", (k,)).fetchone()
        except sqlite3.Error as e:
            self._failed(e)
        if row is not None:
            text, prompt_tokens, completion_tokens, truncated, original = row
            return Completion(self._scrub(text), prompt_tokens, completion_tokens, cached=True,
                              truncated=bool(truncated), original_chars=original)
        c = self.backend.complete(messages, output, context)
        if not c.ok or c.context_overflow:
            return c
        text = self._scrub(c.text)
        if text != c.text:
            c = dataclasses.replace(c, text=text)
        try:
            with self._lock, closing(self._connect()) as db, db:
                db.execute(f"INSERT OR REPLACE INTO responses ({', '.join(COLUMNS)}) VALUES (?, ?, ?, ?, ?, ?)",
                           (k, text, c.prompt_tokens, c.completion_tokens, int(c.truncated), c.original_chars))
        except sqlite3.Error as e:
            self._failed(e)
        return c


def _connect(path: Path):
    return sqlite3.connect(path, timeout=30)


def prepare_cache(path: str | Path) -> None:
    """Create the cache file or check an existing one (adding columns newer than it); an unusable file
    is an LLMSpecError naming it and what to do."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with closing(_connect(path)) as db, db:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("CREATE TABLE IF NOT EXISTS responses (key TEXT PRIMARY KEY, text TEXT, "
                       "prompt_tokens INTEGER, completion_tokens INTEGER, truncated INTEGER DEFAULT 0, "
                       "original_chars INTEGER)")
            have = {row[1] for row in db.execute("PRAGMA table_info(responses)")}
            missing = set(COLUMNS) - set(ADDED) - have
            if missing:
                raise sqlite3.DatabaseError(f"its table 'responses' has no column {', '.join(sorted(missing))}")
            for column, decl in ADDED.items():
                if column not in have:
                    db.execute(f"ALTER TABLE responses ADD COLUMN {column} {decl}")
            db.execute(f"SELECT {', '.join(COLUMNS)} FROM responses LIMIT 1").fetchall()
    except (sqlite3.Error, OSError) as e:
        raise LLMSpecError(f"the LLM response cache {path} is not a readable readjax cache ({e}): "
                           f"delete it (its answers will be asked again) or run without the cache "
                           f"(--cache false)") from None

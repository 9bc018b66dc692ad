"""episodes.jsonl, the log of an evaluation: one JSON episode record per line, appended as each
episode finishes (`append`; the critic's LLM-policy episodes, readjax.critic.llm_data, are written
by the same `jsonio.append_line`), read back by resuming, the summary, replays and the critic's data.

A crash mid-write leaves a last line without its newline (`drop_partial_line` cuts it off: that
episode runs again). A malformed line (not UTF-8, not JSON, not an episode record:
`summary.record_problem`) is skipped by `load_episodes`, and set aside by `scan_episodes` in
episodes.rejected.jsonl with its line number and reason.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
from pathlib import Path

from readjax import jsonio
from readjax.planning import summary

EPISODES, REJECTED = "episodes.jsonl", "episodes.rejected.jsonl"


def now() -> str:
    """The local time, ISO 8601 to the second, as the logs record it."""
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def append(path: Path, record: dict, lock=None) -> None:
    """`record` as one line, on disk (fsync) before this returns; under `lock` when given
    (`jsonio.append_line`, which the critic's LLM-policy collection writes its lines with too)."""
    jsonio.append_line(path, record, lock)


def drop_partial_line(path: Path) -> None:
    """A crash mid-write leaves a line without its newline: cut it off (that episode runs again)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        data = fh.read()
        if not data.endswith(b"\n"):
            fh.truncate(data.rfind(b"\n") + 1)


def parse_line(raw: bytes):
    """(record, None) or (None, why the line is not an episode record)."""
    try:
        rec = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except (json.JSONDecodeError, RecursionError) as e:
        return None, f"not JSON ({getattr(e, 'msg', type(e).__name__)})"
    why = summary.record_problem(rec)
    return (None, why) if why else (rec, None)


def load_episodes(path: Path) -> list[dict]:
    """The episode records of a file; a line cut short by a crash or a malformed line is skipped
    (`scan_episodes` moves malformed lines to episodes.rejected.jsonl)."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, "rb") as fh:
        return [rec for rec, _ in map(parse_line, fh) if rec is not None]


def has_episodes(path: Path) -> bool:
    """Whether the file holds at least one episode record."""
    if not path.is_file():
        return False
    with open(path, "rb") as fh:
        return any(line.strip() and parse_line(line)[0] is not None for line in fh)


def count_lines(path: Path) -> int:
    """The file's non-blank lines (0 when there is no file)."""
    if not path.exists():
        return 0
    with open(path, "rb") as fh:
        return sum(1 for line in fh if line.strip())


def scan_episodes(path: Path, rejected: Path) -> list[dict]:
    """Every episode record of `path` without its steps (what resuming and the summary need); a
    malformed line (not JSON, not an object, a missing or mistyped field) is appended to `rejected`
    with its line number and reason, and removed from `path` (its other lines are kept byte for byte)."""
    drop_partial_line(path)
    if not path.exists():
        return []
    records, bad = [], []
    with open(path, "rb") as fh:
        for n, raw in enumerate(fh, 1):
            if not raw.strip():
                continue
            rec, why = parse_line(raw)
            if why:
                bad.append((n, raw, why))
                continue
            light = {k: v for k, v in rec.items() if k != "steps"}
            if not summary.is_complete(rec):
                light["first_error"] = summary.first_error(rec)
            records.append(light)
    if bad:
        _set_aside(path, rejected, bad)
    return records


def _set_aside(path: Path, rejected: Path, bad: list[tuple[int, bytes, str]]) -> None:
    """The (line number, line, reason) of `bad` appended to `rejected`, then removed from `path`."""
    when = now()
    with open(rejected, "a") as fh:
        for n, raw, why in bad:
            fh.write(jsonio.dumps({"line": n, "reason": why, "set_aside": when, "file": path.name,
                                    "text": raw.decode("utf-8", "replace").rstrip("\r\n")}, indent=None) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    lines = {n for n, _, _ in bad}
    tmp = path.with_name(path.name + ".tmp")
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        for n, raw in enumerate(src, 1):
            if n not in lines:
                dst.write(raw)
        dst.flush()
        os.fsync(dst.fileno())
    os.replace(tmp, path)
    print(f"warning: set aside {len(bad)} malformed line(s) of {path} in {rejected} "
          f"(line {', '.join(str(n) for n in sorted(lines)[:10])}{', ...' if len(lines) > 10 else ''}: "
          f"{bad[0][2]})", file=sys.stderr)

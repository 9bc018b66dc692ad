"""Strict JSON for everything readjax writes (config.json, metrics.json, critic.json, run.json,
episodes.jsonl, summary.json, the dataset's metadata): NaN and infinities become null (JSON has no such numbers; Python's
``json.dumps`` would write a bare ``NaN`` that other readers reject), numpy scalars and arrays
plain numbers and lists, dataclasses dicts. Files are replaced atomically; a JSON-lines log
(episodes.jsonl) grows one fsynced line at a time (`append_line`)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def plain(x: Any) -> Any:
    """`x` as JSON-ready Python values; non-finite floats as None."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, np.generic):
        return plain(x.item())
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return plain(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if x is None or isinstance(x, str):
        return x
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def dumps(obj: Any, indent: int | None = 2) -> str:
    return json.dumps(plain(obj), indent=indent, allow_nan=False)


def save_json(path: str | os.PathLike, obj: Any) -> None:
    """`obj` as strict JSON at `path`, written to a temporary file and renamed into place."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dumps(obj))
    os.replace(tmp, path)


def append_line(path: str | os.PathLike, obj: Any, lock=None) -> None:
    """`obj` as one strict-JSON line appended to `path`, on disk (fsync) before this returns; under
    `lock` when given. The one writer of episodes.jsonl lines (`readjax.planning.episode_log.append`,
    and the critic's LLM-policy collection, which imports no planning module)."""
    line = dumps(obj, indent=None) + "\n"
    if lock is None:
        _append(path, line)
        return
    with lock:
        _append(path, line)


def _append(path: str | os.PathLike, line: str) -> None:
    with open(path, "a") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())

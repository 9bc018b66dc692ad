"""readjax's on-disk cache of derived data (text embeddings, ranking-check labels):
$READJAX_CACHE, else ~/.cache/readjax. Deleting it costs only the time to make them again."""

from __future__ import annotations

import os
from pathlib import Path


def root() -> Path:
    return Path(os.environ.get("READJAX_CACHE", Path.home() / ".cache" / "readjax"))

"""JAX's persistent compilation cache, on by default for readjax's commands, so that a second
process does not compile again what the first one did (an MJX step is 10-20 s of XLA on a GPU).

The directory: $READJAX_COMPILATION_CACHE if set (empty, "0" or "off" turns the cache off), else
JAX's own $JAX_COMPILATION_CACHE_DIR, else `readjax/jax` under the user cache dir ($XDG_CACHE_HOME
or ~/.cache). Entries are keyed by the program, the JAX version and the device, so a stale one is
never used; deleting the directory only costs compile time.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV_VAR = "READJAX_COMPILATION_CACHE"
OFF = ("", "0", "off", "false", "none")
MIN_COMPILE_SECONDS = 0.5     # programs that compile faster than this are not worth a file


def directory() -> Path | None:
    """Where the cache lives, or None when it is turned off."""
    if ENV_VAR in os.environ:
        value = os.environ[ENV_VAR].strip()
        return None if value.lower() in OFF else Path(value).expanduser()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "readjax" / "jax"


def enable() -> Path | None:
    """Turn the persistent cache on (idempotent); returns its directory, or None when turned off."""
    path = directory()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path

"""Task specs in file and folder names, jax-free (the commands' --help and file layout use it).

A spec ``MODULE:family/level`` (`readjax.envs.plugins`) has its module's ':' written as
`MODULE_SEP` ('+'): ':' is no file-name character on Windows (and a path separator to macOS's
Finder). `task_path` still finds a file or folder written before, with the ':' in its name.
"""

from __future__ import annotations

from pathlib import Path

MODULE_SEP = "+"        # a spec's ':' in file and folder names (no module or Python name has one)


def path_part(spec: str, flat: bool = False) -> str:
    """Task `spec` as a relative path every OS accepts: ``MODULE:family/level`` ->
    ``MODULE+family/level`` (a folder per family, as train_critic's per-task folders), a spec
    without a module unchanged; `flat`: one file or folder name, its '/' as '_'
    (``MODULE+family_level``)."""
    part = spec.replace(":", MODULE_SEP)
    return part.replace("/", "_") if flat else part


def task_path(folder: str | Path, spec: str, *, flat: bool = False, prefix: str = "", suffix: str = "") -> Path:
    """`folder / (prefix + path_part(spec, flat) + suffix)`, where a file or folder of `spec` lies;
    one written before ':' was replaced (the spec's ':' in its name) when only that one exists, so
    that runs written then still read."""
    folder = Path(folder)
    new = folder / f"{prefix}{path_part(spec, flat)}{suffix}"
    old = folder / f"{prefix}{spec.replace('/', '_') if flat else spec}{suffix}"
    return old if old != new and not new.exists() and old.exists() else new

"""Task families from outside the library, as gymnasium finds them.

A task spec is ``family/level`` or ``MODULE:family/level``. `split` parts a spec; `import_module`
imports MODULE (which calls `readjax.envs.register`) before the name is looked up, so
``--task mymod:myfam/lvl1`` works in every command. Installed packages register through the
entry-point group ``readjax.tasks`` (`GROUP`): `load_entry_points` loads each entry point once
(an object it names that is callable and not a module is called), lazily, when a name is not
found or the names are listed. A module that cannot be imported is an `UnknownTaskError` (a
`UserError`: one line and exit code 2 from the commands).

A spec in a file or folder name (`path_part`, `task_path`) has its module's ':' written as
`PATH_MODULE_SEP` ('+'): ':' is no file-name character on Windows (and a path separator to macOS's
Finder). `task_path` still finds a file or folder written before, with the ':' in its name.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import re
import warnings
from pathlib import Path

from readjax.envs.errors import UnknownTaskError

GROUP = "readjax.tasks"
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_loaded_entry_points = False


def split(spec: str) -> tuple[str | None, str]:
    """(MODULE, "family/level") of "MODULE:family/level"; (None, spec) of a spec without a module."""
    if not isinstance(spec, str) or ":" not in spec:
        return None, spec
    module, name = spec.split(":", 1)
    if not _MODULE.fullmatch(module):
        raise UnknownTaskError(f"task {spec!r}: {module!r} is not a module name; a task is 'family/level' or "
                        f"'MODULE:family/level' (MODULE a dotted Python module that registers the family)")
    return module, name


PATH_MODULE_SEP = "+"        # a spec's ':' in file and folder names (no module or Python name has one)


def path_part(spec: str, flat: bool = False) -> str:
    """Task `spec` as a relative path every OS accepts: ``MODULE:family/level`` ->
    ``MODULE+family/level`` (a folder per family, as train_critic's per-task folders), a spec
    without a module unchanged; `flat`: one file or folder name, its '/' as '_'
    (``MODULE+family_level``)."""
    part = spec.replace(":", PATH_MODULE_SEP)
    return part.replace("/", "_") if flat else part


def task_path(folder: str | Path, spec: str, *, flat: bool = False, prefix: str = "", suffix: str = "") -> Path:
    """`folder / (prefix + path_part(spec, flat) + suffix)`, where a file or folder of `spec` lies;
    one written before ':' was replaced (the spec's ':' in its name) when only that one exists, so
    that runs written then still read."""
    folder = Path(folder)
    new = folder / f"{prefix}{path_part(spec, flat)}{suffix}"
    old = folder / f"{prefix}{spec.replace('/', '_') if flat else spec}{suffix}"
    return old if old != new and not new.exists() and old.exists() else new


def import_module(module: str, spec: str) -> None:
    """Import `module`, named by task `spec`; an UnknownTaskError when it cannot be imported
    (not found, or its code raised: --debug shows the traceback)."""
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name is None or not (module == e.name or module.startswith(e.name + ".")):
            raise UnknownTaskError(f"task {spec!r}: importing module {module!r} failed: {e}") from e
        raise UnknownTaskError(f"task {spec!r}: no module named {module!r} (is its folder on PYTHONPATH, or its "
                        f"package installed?)") from e
    except Exception as e:
        raise UnknownTaskError(f"task {spec!r}: importing module {module!r} failed: {type(e).__name__}: {e}") from e


def load_entry_points() -> None:
    """Load every entry point of the group `GROUP` once. One that fails is a warning naming it, so
    that a broken package does not stop the tasks of the others."""
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    for ep in importlib.metadata.entry_points(group=GROUP):
        try:
            obj = ep.load()
            if callable(obj) and not inspect.ismodule(obj):
                obj()
        except Exception as e:
            warnings.warn(f"the {GROUP} entry point {ep.name} = {ep.value} failed to load: "
                          f"{type(e).__name__}: {e}", RuntimeWarning, stacklevel=2)

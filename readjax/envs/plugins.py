"""Task families from outside the library, as gymnasium finds them.

A task spec is ``family/level`` or ``MODULE:family/level``. `split` parts a spec; `import_module`
imports MODULE (which calls `readjax.envs.register`) before the name is looked up, so
``--task mymod:myfam/lvl1`` works in every command. Installed packages register through the
entry-point group ``readjax.tasks`` (`GROUP`): `load_entry_points` loads each entry point once
(an object it names that is callable and not a module is called), lazily, when a name is not
found or the names are listed. A module that cannot be imported is an `UnknownTaskError` (a
`UserError`: one line and exit code 2 from the commands).

A spec in a file or folder name: `readjax.task_paths` (jax-free, for the commands' file names).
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

"""Task registry: `make(name, **overrides)` and `names()`.

Names follow ``family/level``. Each family registers a factory that takes the level and the
parameter overrides, so per-task defaults live beside the task (MuJoCo Playground style).
"""

from __future__ import annotations

from typing import Any, Callable

from readjax.envs.errors import ParseError, UnknownTaskError

_FACTORIES: dict[str, Callable[..., Any]] = {}


def register(name: str, factory: Callable[..., Any]) -> None:
    _FACTORIES[name] = factory


def names() -> list[str]:
    """Every registered task name."""
    return sorted(_FACTORIES)


def make(name: str, **overrides: Any):
    """Build a task by name; `overrides` replace fields of its default parameters."""
    if name not in _FACTORIES:
        raise UnknownTaskError(f"unknown task {name!r}; valid names: {', '.join(names())}")
    return _FACTORIES[name](**overrides)


def _register_overcooked() -> None:
    from functools import partial

    from readjax.envs.overcooked import env as overcooked
    from readjax.envs.overcooked.layouts import LAYOUTS

    for layout in LAYOUTS:
        register(f"overcooked/{layout}", partial(overcooked.make, layout))


def _register_rocobench() -> None:
    from functools import partial

    from readjax.envs.rocobench import LEVELS, make as roco_make

    for family, levels in LEVELS.items():
        for level in levels:
            register(f"{family}/{level}", partial(roco_make, family, level))


_register_overcooked()
_register_rocobench()

__all__ = ["ParseError", "UnknownTaskError", "make", "names", "register"]

"""Task registry: `register(name, factory, profile)`, `make(name, **overrides)`, `names()`, `profile(name)`;
`make_task(name, arms=...)` for the commands' flags (`check_arms` asks the family's profile whether
it has arms).

Names follow ``family/level``. A family registers a factory per name and its `TaskProfile`
(thresholds, prompt rules, critic data defaults), kept beside its env code; a family without a
profile cannot register, so nothing downstream falls back to a silent default. `make` checks that
what the factory built offers the `Task` interface (readjax/envs/base.py).

Every function that takes a name also takes ``MODULE:family/level``: it imports MODULE (which
registers the family) first, and `make` names the task it builds so (``env.name``), so that the
files a run writes (critic.json, episodes.jsonl, run.json) make it again in a process that was not
told of MODULE. Installed packages register through the entry-point group ``readjax.tasks``,
loaded when a name is not found or the names are listed (readjax/envs/plugins.py). A spec in a
file or folder name has its ':' as '+' (`path_part`, `task_path`, which still finds old names).
"""

from __future__ import annotations

import fnmatch
from functools import partial
from typing import Any, Callable

from readjax.envs import plugins
from readjax.envs.base import (AsWaitTask, HostSteppedTask, MotionCheckedTask, Task, TaskProfile, checks_motion, family_of,
                               missing_members)
from readjax.envs.errors import ParseError, UnknownTaskError
from readjax.task_paths import path_part, task_path
from readjax.errors import UserError

_REGISTRY: dict[str, tuple[Callable[..., Any], TaskProfile]] = {}


def register(name: str, factory: Callable[..., Any], profile: TaskProfile) -> None:
    """Register task `name` ("family/level"): `factory(**overrides)` builds it, `profile` is its
    family's settings."""
    if not isinstance(name, str) or name.count("/") != 1 or not all(name.split("/")) or ":" in name:
        raise ValueError(f"task names are 'family/level' (no ':', which sets a module apart), got {name!r}")
    if not isinstance(profile, TaskProfile):
        raise TypeError(f"register({name!r}, ...) needs the family's TaskProfile (readjax.envs.base), "
                        f"got {type(profile).__name__}")
    if profile.family != family_of(name):
        raise ValueError(f"{name!r} is of family {family_of(name)!r} but its profile is {profile.family!r}'s")
    _REGISTRY[name] = (factory, profile)


def names() -> list[str]:
    """Every registered task name (those of installed packages' ``readjax.tasks`` entry points too)."""
    plugins.load_entry_points()
    return sorted(_REGISTRY)


def match(pattern: str) -> list[str]:
    """The registered names that the fnmatch `pattern` matches, in order; ``MODULE:PATTERN`` imports
    MODULE first and gives its matches as ``MODULE:family/level``."""
    module, bare = _resolve(pattern)
    found = fnmatch.filter(names(), bare)
    return [f"{module}:{n}" for n in found] if module else found


def _resolve(spec: str) -> tuple[str | None, str]:
    """(MODULE, name) of a task spec, MODULE imported."""
    module, name = plugins.split(spec)
    if module is not None:
        plugins.import_module(module, spec)
    return module, name


def _entry(spec: str):
    module, name = _resolve(spec)
    if name not in _REGISTRY:
        plugins.load_entry_points()
    if name not in _REGISTRY:
        source = f"module {module} registers no task {name!r}" if module else f"unknown task {name!r}"
        raise UnknownTaskError(f"{source}; valid names: {', '.join(names())}")
    return _REGISTRY[name]


def profile(name: str) -> TaskProfile:
    """The profile task `name` was registered with."""
    return _entry(name)[1]


def make(name: str, **overrides: Any) -> Task:
    """Build a task by name; `overrides` replace fields of its default parameters. The task's
    `profile` is the one it was registered with (the only source: task classes declare none). A
    task made by ``MODULE:family/level`` is named so. A task that checks motions on the host
    (`checks_motion`) must be of a family whose profile declares `arms`."""
    factory, prof = _entry(name)
    env = factory(**overrides)
    env.profile = prof
    if plugins.split(name)[0] is not None:
        env.name = name
    if not isinstance(env, Task):
        raise TypeError(f"the factory of {name!r} built a {type(env).__name__} without the Task interface "
                        f"(readjax.envs.base.Task); missing: {', '.join(missing_members(env))}")
    if checks_motion(env) and not prof.arms:
        raise TypeError(f"the factory of {name!r} built a task that checks motions on the host, but the "
                        f"{prof.family} profile declares no arms (TaskProfile.arms)")
    return env


def arm_families() -> list[str]:
    """The families whose profile declares arms (their tasks take arms=True), of the registered names."""
    return sorted({prof.family for _, prof in (_REGISTRY[n] for n in names()) if prof.arms})


def check_arms(name: str) -> None:
    """A UserError unless task `name` can be made with arms=True, as its family's profile says
    (`TaskProfile.arms`: its robot arms verify each joint action; docs/arms.md): the commands'
    --arms true checks every task before any work."""
    if profile(name).arms:
        return
    raise UserError(f"{name} has no robot arms (its family's profile declares none); the tasks with "
                    f"arms (--arms true) are {', '.join(f + '/*' for f in arm_families())}")


def make_task(name: str, *, arms: bool = False) -> Task:
    """The task the commands' flags ask for: `make(name)`, or with `arms` the tabletop task with its
    robot arms (`make(name, arms=True)`; a UserError for a task without them, `check_arms`). An
    episode record's "arms" makes it again (replays)."""
    if not arms:
        return make(name)
    check_arms(name)
    return make(name, arms=True)


def _register_builtin() -> None:
    from readjax.envs.overcooked.layouts import LAYOUTS
    from readjax.envs.overcooked.profile import PROFILE as OVERCOOKED
    from readjax.envs.rocobench import profiles as roco

    for layout in LAYOUTS:
        register(f"overcooked/{layout}", partial(_make_overcooked, layout), OVERCOOKED)
    for family, levels in roco.LEVELS.items():
        for level in levels:
            register(f"{family}/{level}", partial(roco.make, family, level), roco.PROFILES[family])


def _make_overcooked(layout: str, **overrides):
    from readjax.envs.overcooked.env import make as make_overcooked
    return make_overcooked(layout, **overrides)


_register_builtin()

__all__ = ["AsWaitTask", "HostSteppedTask", "MotionCheckedTask", "ParseError", "Task", "TaskProfile", "UnknownTaskError",
           "arm_families", "check_arms", "checks_motion", "make", "make_task", "match", "names", "path_part", "profile",
           "register", "task_path"]

"""The task interface: what every task offers (`Task`), what tasks with a host simulator add
(`HostSteppedTask`), what tasks with a host-side motion check add (`MotionCheckedTask`, asked through
`checks_motion`), and the per-family settings every family registers with (`TaskProfile`).

The planners, the critic and the episode runner are written against these and nothing else, so a
new task family is its own module(s) plus one `readjax.envs.register(name, factory, profile)` line.
The jittable members (reset, reset_random, step, verify, features, expert) are pure functions of
their array arguments; `describe`, `parse`, `violation_text` and `render` are host code.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Generic, Mapping, Optional, Protocol, runtime_checkable

import numpy as np

# RoCo's line before a plan whose motion failed (its prompting/dialog_prompter.py): a task with a
# host-side motion check (`MotionCheckedTask.motion_feedback`, e.g. the tabletop tasks made with arms=True) starts its
# feedback lines with it, and the prompts put it where "Your previous plan:" would be.
MOTION_FAILED = "Plans below failed to execute, improve them to avoid collision and smoothly reach the targets:"


@dataclasses.dataclass(frozen=True)
class TaskProfile:
    """One task family's settings, kept beside its env code (MuJoCo Playground's `default_config`).

    Planning: `threshold` is ReAd's alpha in critic units (one unit of task progress is 1) and
    `max_replans` the re-plans per step; `rules` and `action_help` are the prompt's task text
    (`rules` is formatted with `agents` and the fields of the task's params). Critic data:
    `behavior` and `episodes` are `train_critic`'s defaults (`task_episodes` a task's own count
    where it differs: `episodes_for`), `paper_episodes` the paper's counts per task,
    `reward_scale` maps the env's reward to critic units. `disturbance` is the level and reset
    steps of the paper's disturbance test on this family (none when it has none).
    `select_every` and `patience` are the critic training's defaults of model selection
    (readjax.critic.selection: steps between held-out measurements, None for `TrainConfig`'s rule)
    and of early stopping (measurements without a better held-out MSE; 0: the whole schedule).
    `gate_r2` and `gate_sign_agreement` are the critic quality gate's thresholds
    (readjax.critic.quality). `refused_as_wait` is the critic data's default of recording each
    refused step also as an all-WAIT step (readjax.critic.collect), `explore_legal` its default fraction of
    legal exploring actions instead of uniform random ones (the same module). `arms` says that the family's
    tasks can be made with robot arms (`make(name, arms=True)`, the commands' --arms true: their
    motion planning checks each rule-legal joint action on the host, a `MotionCheckedTask`);
    `readjax.envs.check_arms` asks it."""

    family: str
    rules: str
    action_help: str
    threshold: float
    max_replans: int = 15                      # the paper's, except Sort Cubes (10)
    behavior: str = "eps-expert"               # critic data: "eps-expert", "expert" or "random"
    episodes: int = 2_000                      # critic data: collected episodes by default
    task_episodes: Mapping[str, int] = dataclasses.field(default_factory=dict)   # ... a task's own, where it differs
    paper_episodes: Mapping[str, int] = dataclasses.field(default_factory=dict)
    reward_scale: float = 1.0
    disturbance: Optional[tuple[str, tuple[int, ...]]] = None   # (level, reset steps) of the paper's test
    select_every: Optional[int] = None         # critic training: steps between held-out measurements (model selection)
    patience: int = 0                          # critic training: stop after this many without a better held-out MSE
    gate_r2: float = 0.0                       # a critic's quality gate: held-out R^2 above this on every head
    gate_sign_agreement: float = 0.8           # ... and advantage-sign agreement with Monte-Carlo at least this
    arms: bool = False                         # the family's tasks take arms=True (a MotionCheckedTask then)
    refused_as_wait: bool = False              # critic data: each refused step also recorded as WAIT (CollectConfig)
    explore_legal: float = 0.0                 # critic data: the fraction of exploring actions drawn legal (CollectConfig)

    def __post_init__(self):
        if not self.family or "/" in self.family:
            raise ValueError(f"a profile's family is a name without '/', got {self.family!r}")
        if not isinstance(self.rules, str) or not self.rules.strip():
            raise ValueError(f"the {self.family} profile needs the prompt's task rules")
        if not np.isfinite(self.threshold):
            raise ValueError(f"the {self.family} profile's threshold must be finite, got {self.threshold}")
        if self.max_replans < 0 or min([self.episodes, *self.task_episodes.values()]) < 1 or not self.reward_scale > 0:
            raise ValueError(f"the {self.family} profile needs max_replans >= 0, episodes >= 1 (task_episodes too) and "
                             f"reward_scale > 0")
        if any(not name.startswith(f"{self.family}/") for name in self.task_episodes):
            raise ValueError(f"the {self.family} profile's task_episodes name tasks of other families: "
                             f"{sorted(self.task_episodes)}")
        if (self.select_every is not None and self.select_every < 1) or self.patience < 0:
            raise ValueError(f"the {self.family} profile needs select_every >= 1 (or None) and patience >= 0")
        if not 0.0 <= self.explore_legal <= 1.0:
            raise ValueError(f"the {self.family} profile's explore_legal is a fraction in [0, 1], got {self.explore_legal}")
        if self.behavior not in ("eps-expert", "expert", "random"):
            raise ValueError(f"the {self.family} profile's behavior must be eps-expert, expert or random, "
                             f"got {self.behavior!r}")

    def episodes_for(self, task: str) -> int:
        """The critic data's default count of collected episodes for `task` (a full name)."""
        return self.task_episodes.get(task, self.episodes)


@runtime_checkable
class Task(Protocol):
    """What every task offers; `readjax.envs.make(name)` returns one.

    State is a pytree (a `flax.struct` dataclass) with at least a `time` field: the () int steps
    taken (0 after `reset`, +1 per `step`; `describe` shows it as the time step and `features` may
    use it). The episode runner may set it (`state.replace(time=...)`): the disturbance test puts
    the initial state back with `time` still counting. A joint action is an int array with one
    action id per agent, in the order of `agents` (the planning order). `params` is a frozen
    dataclass with at least `horizon` (the step limit)."""

    name: str
    agents: tuple[str, ...]
    params: Any
    profile: TaskProfile

    @property
    def n_agents(self) -> int: ...

    @property
    def wait_action(self) -> int:
        """The action id that leaves the state unchanged and earns 0, for every agent."""

    def action_names(self, agent: int | str = 0) -> tuple[str, ...]:
        """The text of each action id of `agent`."""

    def reset(self, key) -> Any: ...

    def reset_random(self, key) -> Any:
        """A legal state the behaviour policy would not start from (the critic's coverage)."""

    def step(self, state, joint_action) -> tuple[Any, Any, Any, dict]:
        """(state, reward, done, info); info holds at least "success", and "as_wait" (bool: the joint
        action changed nothing but the time, as all-WAIT does) where the task refuses actions."""

    def verify(self, state, joint_action) -> Any:
        """(n_agents,) violation codes, 0 where the action can run."""

    def violation_text(self, violations, joint_action) -> list[str]:
        """RoCo-style feedback lines for the failing actions."""

    def features(self, state) -> Any:
        """The critic's numeric state vector."""

    def expert(self, state) -> Any:
        """A jittable scripted joint action."""

    def describe(self, state, agent: int | str | None = None) -> str: ...

    def parse(self, text: str, agent: int | str | None = None) -> Any:
        """The joint action (or `agent`'s action id) in an LLM's answer; raises ParseError only."""

    def render(self, state) -> np.ndarray:
        """An (H, W, 3) uint8 image."""


@runtime_checkable
class HostSteppedTask(Task, Protocol):
    """A task that can also step one environment on the host (C MuJoCo), which is faster than the
    jitted `step` for a single environment on a CPU."""

    def step_host(self, state, joint_action, frames: list | None = None, frame_every: int = 3,
                  timings: dict | None = None) -> tuple[Any, Any, Any, dict]: ...


@runtime_checkable
class MotionCheckedTask(Task, Protocol):
    """A task whose rule-legal joint actions can also fail a check that runs on the host: the
    tabletop tasks, whose robot arms plan each joint action's motion when made with arms=True
    (docs/arms.md). `checks_motion` says whether this task object checks (a tabletop task made
    without arms does not); `motion_feedback` gives RoCo's lines for a joint action whose motion
    fails, `MOTION_FAILED` first, and [] where it plans or nothing is checked. Callers ask
    `checks_motion(env)`; a family whose tasks check motions declares `TaskProfile.arms`, and
    `readjax.envs.make` refuses a task that checks without it. A task that checks motions on the
    host also steps on the host on every backend (`readjax.envs.compiled.host_stepping`)."""

    @property
    def checks_motion(self) -> bool:
        """Whether this task object's joint actions pass the host-side motion check."""

    def motion_feedback(self, state, joint_action, agents: Any = None) -> list[str]:
        """RoCo's lines for a rule-legal joint action whose motion fails; with `agents` (agent
        indices), only failures that involve them."""


@runtime_checkable
class AsWaitTask(Task, Protocol):
    """A task that tells, without stepping, whether `step` would change nothing but the time (its
    info["as_wait"]: the rules refuse the joint action, or it is all WAIT). The Monte-Carlo checks
    give such a pair WAIT's returns without tracing the physics (readjax.critic.agreement); a task
    that checks motions on the host is not asked (its motion check can also refuse)."""

    def as_wait(self, state, joint_action) -> Any:
        """() bool, jittable."""


def checks_motion(env: Task) -> bool:
    """Whether `env` checks each rule-legal joint action's motion on the host (a `MotionCheckedTask`
    whose `checks_motion` is true); a task that is no MotionCheckedTask has no motion checks."""
    return isinstance(env, MotionCheckedTask) and bool(env.checks_motion)


def family_of(name: str) -> str:
    return name.split("/")[0]


def protocol_members(protocol: type) -> list[str]:
    """The public members `protocol` and the protocols it extends declare (methods, properties and
    annotated attributes), sorted."""
    found = set()
    for cls in protocol.__mro__:
        if cls in (object, Protocol, Generic):
            continue
        found.update(vars(cls))
        found.update(vars(cls).get("__annotations__", {}))
    return sorted(m for m in found if not m.startswith("_"))


def missing_members(obj, protocol=Task) -> list[str]:
    """The members of `protocol` that `obj` lacks (empty when it implements the interface)."""
    return [m for m in protocol_members(protocol) if not hasattr(obj, m)]

"""What the three DV-RoCoBench tasks share: the state (a MuJoCo simulation), the step, the
violation codes, the parser of RoCo's action syntax (text.py) and rendering.

A task subclass supplies the scene, reads its symbolic state from the simulation
(`symbolic`), checks a joint action against its rules (`check`), turns a legal joint action into
a scripted `Motion`, and says how far the task has progressed (`progress`: the reward is its
increase) and whether it is done (`solved`). `step` ties them together:

    verify -> (legal and not all WAIT) ? simulate the motion : keep the state -> read -> reward

A joint action that fails verification is not simulated (RoCo's physical verification):
the state comes back unchanged and `info["violations"]` says why.

A task object is built whole by its constructor (the MuJoCo model, the MJX physics, the host
stepper, the jitted symbolic reader and the action parser); nothing its jitted functions read
changes afterwards (the host stepper's MjData is C MuJoCo's scratch), so `jax.jit(env.step)` is
safe anywhere. `step_host` steps one environment in C MuJoCo (`host.HostStepper`, which the task
holds).

With `arms=True` (`readjax.envs.make("sort/sort1", arms=True)`; every family) the task comes
wrapped in its robot arms (`arms/armed.py`, `ArmedTask`): a joint action that passes the rules
is also planned with the arms, and one whose motion fails (out of reach, IK, collision: the
`ARM_*` codes) is not simulated either; the state carries the arms' configuration
(`RocoState.arm_q`) the last executed motion left (docs/arms.md, "The arms in the tasks").
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs import plan_text
from readjax.envs.base import TaskProfile
from readjax.envs.rocobench import host, physics, scene, text
from readjax.envs.rocobench import render as rendering
# The result codes, also read by the tasks as base.OK, base.WAIT, ...
from readjax.envs.rocobench.codes import (  # noqa: F401
    ALREADY_DONE, ARM_COLLISION, ARM_DUMP, ARM_IK_FAILED, ARM_LIFT, ARM_OUT_OF_REACH, ARM_SWEEP, CANNOT_DO,
    COLLISION, HANDS_FULL, MUST_WAIT, NOT_HOLDING, NOTHING_TO_DUMP, OCCUPIED, OK, TARGET_PANEL, TOOLS_NOT_AT_CUBE,
    TWO_PUTS, UNREACHABLE, VIOLATION_NAMES, WAIT)
from readjax.envs.rocobench.mujoco_setup import import_mujoco

mujoco = import_mujoco()


def runs(violations, joint_action) -> jax.Array:
    """Whether a joint action's motion runs: no rule refuses it and it is not all WAIT."""
    return jnp.all(violations == OK) & jnp.any(joint_action != WAIT)


@struct.dataclass
class RocoState:
    qpos: jax.Array      # (7 * n_objects,) free joints of the objects
    qvel: jax.Array      # (6 * n_objects,)
    mocap: jax.Array     # (n_robots, 3) end-effector positions
    eq: jax.Array        # (n_welds,) bool: which weld constraints are active (grasps, dustpan contents)
    time: jax.Array      # () int32 high-level steps taken
    arm_q: Any = None    # (nq_arms,) the arms' joints (arms=True only, arms/armed.py; None: no arms, no leaves)


@dataclasses.dataclass(frozen=True)
class RocoParams:
    horizon: int = 15                # the paper's step limit on DV-RoCoBench
    arms: ClassVar[bool] = False     # no arms (a task made with arms=True has ArmParams)


@dataclasses.dataclass(frozen=True)
class ArmParams(RocoParams):
    """The parameters of a task made with arms=True: the robot arms' motion planning verifies each
    rule-legal joint action (host side). A subclass, not a field of RocoParams, so that a task
    without arms keeps the parameters it had before the option (a critic's `env_params` stay
    {"horizon": 15}): a critic trained without arms scores the task with them (the same features
    and actions, docs/arms.md "The option"), and one trained with arms records arms=True and scores
    only tasks with arms."""
    arms: bool = True


class RocoEnv:
    """Base of the tabletop tasks; see the module docstring. Subclasses set `spec`, `agents`,
    `_actions` (texts, WAIT first) and implement the task hooks."""

    profile: TaskProfile          # the family's (profiles.py), set by readjax.envs.make from its registration
    verbs: dict[str, str] = {}           # verb -> syntax, for parse errors ("MOVE": "MOVE <cube>")

    def __init__(self, name: str, spec: scene.SceneSpec, agents: tuple[str, ...], actions: tuple[str, ...],
                 params: RocoParams = RocoParams()):
        self.name, self.spec, self.agents, self.params = name, spec, agents, params
        self._actions = actions
        self.mj_model = scene.build_model(spec)
        self.object_names = tuple(o.name for o in spec.objects)
        self.physics = physics.MjxPhysics(self.mj_model)
        self.host = host.HostStepper(self)
        self._symbolic = jax.jit(self.symbolic)
        self.parser = text.ActionParser(actions, self.verbs, self.object_names, self.extra_targets(), self.shape_hint)

    # ------------------------------------------------------------------ contract
    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def wait_action(self) -> int:
        return WAIT

    def action_names(self, agent: int | str = 0) -> tuple[str, ...]:
        return self._actions

    def reset(self, key: jax.Array) -> RocoState:
        """A start state of this level; the key randomises placements within the level's layout."""
        xyz, mocap, eq = self.sample_start(key)
        return self._state(xyz, mocap, eq)

    def reset_random(self, key: jax.Array) -> RocoState:
        """A legal state the expert never starts from (task-specific: see the subclass)."""
        xyz, mocap, eq = self.sample_unusual(key)
        return self._state(xyz, mocap, eq)

    def _state(self, xyz, mocap, eq) -> RocoState:
        n = len(self.spec.objects)
        qpos = jnp.concatenate([xyz, jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1))], -1).reshape(-1)
        return RocoState(qpos=qpos.astype(jnp.float32), qvel=jnp.zeros(6 * n, jnp.float32),
                         mocap=jnp.asarray(mocap, jnp.float32), eq=jnp.asarray(eq, bool),
                         time=jnp.zeros((), jnp.int32))

    def verify(self, state: RocoState, joint_action) -> jax.Array:
        """(n_agents,) violation codes (OK when the action can run)."""
        return self.check(self.symbolic(state), jnp.asarray(joint_action, jnp.int32))

    def as_wait(self, state: RocoState, joint_action) -> jax.Array:
        """Whether `step` changes nothing but the time (its info["as_wait"]), from the rules alone,
        without the physics (`readjax.envs.base.AsWaitTask`)."""
        a = jnp.asarray(joint_action, jnp.int32)
        return ~runs(self.check(self.symbolic(state), a), a)

    def step(self, state: RocoState, joint_action):
        """Returns (state, reward, done, info) with info = success, violations (per agent) and
        as_wait (nothing but the time changed: the joint action was refused, or all WAIT)."""
        sym, violations, run, mocap, eq = self.prepare_step(state, joint_action)
        qpos, qvel = self.physics.run(state.qpos, state.qvel, mocap, eq)
        return self.finish_step(state, sym, violations, run, qpos, qvel, mocap, eq)

    def step_host(self, state: RocoState, joint_action, frames: list | None = None, frame_every: int = 3,
                  timings: dict | None = None):
        """`step` for one environment with the physics in C MuJoCo (same motion, same rules;
        `host.HostStepper.step`, which says what `frames` and `timings` collect)."""
        return self.host.step(state, joint_action, frames, frame_every, timings)

    def prepare_step(self, state, joint_action):
        """What a step decides before the physics: (symbolic state, violations, whether the motion
        runs, the per-substep mocap targets and weld states)."""
        a = jnp.asarray(joint_action, jnp.int32)
        sym = self.symbolic(state)
        violations = self.check(sym, a)
        run = runs(violations, a)
        mocap, eq = physics.schedule(self.motion(sym, state, a), state.mocap, state.eq)
        return sym, violations, run, mocap, eq

    def finish_step(self, state, sym, violations, run, qpos, qvel, mocap_seq, eq_seq):
        """The step's result from the substeps' final qpos / qvel and the schedule's (the last row of
        `mocap_seq` / `eq_seq`, taken here, inside the jitted function)."""
        mocap, eq = mocap_seq[-1], eq_seq[-1]
        moved = state.replace(qpos=qpos, qvel=qvel, mocap=mocap, eq=eq)
        new = jax.tree.map(lambda x, y: jnp.where(run, x, y), moved, state)
        new = new.replace(time=state.time + 1)
        sym2 = self.symbolic(new)
        reward = (self.progress(sym2) - self.progress(sym)).astype(jnp.float32)
        success = self.solved(sym2)
        done = success | (new.time >= self.params.horizon)
        # as_wait: the joint action changed nothing but the time (refused, or all WAIT), as WAIT does
        return new, reward, done, {"success": success, "violations": violations, "as_wait": ~run}

    def features(self, state: RocoState) -> jax.Array:
        """Numeric state for the critic: object positions, robot positions, active welds (what is
        held / in the dustpan), the task's symbolic facts (`sym_features`) and the time."""
        return jnp.concatenate([self.object_xyz(state).ravel(), state.mocap.ravel(), state.eq.astype(jnp.float32),
                                self.sym_features(self.symbolic(state)),
                                (state.time / self.params.horizon)[None]]).astype(jnp.float32)

    # ------------------------------------------------------------------ helpers for tasks
    def object_xyz(self, state: RocoState) -> jax.Array:
        return state.qpos.reshape(len(self.spec.objects), 7)[:, :3]

    def symbolic_host(self, state: RocoState):
        """`symbolic(state)` as numpy arrays, through one jitted call: the text functions run on the
        host once per prompt, and `symbolic` run op by op there was most of the planning loop's own
        cost (benchmarks/eval_throughput.py --part host)."""
        return jax.device_get(self._symbolic(state))

    @property
    def checks_motion(self) -> bool:
        """Whether the arms plan each rule-legal joint action on the host (`MotionCheckedTask`):
        only the task wrapped in its arms (arms/armed.py)."""
        return False

    def motion_feedback(self, state: RocoState, joint_action, agents=None) -> list[str]:
        """[]: no arms, no motion to fail (the armed task's says why a motion fails)."""
        return []

    def arm_rest(self) -> np.ndarray | None:
        """(n_agents, 3) where each arm's tool rests, pointing down: at the start and after each
        release. None: the arm's own home pose (Sort). Sandwich and Sweep override it."""
        return None

    def arm_put_on(self, sym, a) -> jax.Array:
        """(n_agents,) the object each agent puts what it holds on (-1: none, the table or a panel):
        the arms' collision check allows that pair. Sandwich's PUT on a food overrides it."""
        return jnp.full(len(self.agents), -1, jnp.int32)

    def arm_carry(self, sym, a) -> jax.Array:
        """(n_agents,) how each arm carries out its action after the grasp (ARM_LIFT, ARM_SWEEP,
        ARM_DUMP); Sweep overrides it."""
        return jnp.full(len(self.agents), ARM_LIFT, jnp.int32)

    def arm_tool_welds(self) -> np.ndarray:
        """(n_welds,) bool: welds that hold an object in a tool rather than in a gripper (Sweep's
        dustpan slots): such objects ride in the tool and are not collision-checked."""
        return np.zeros(len(self.spec.welds), bool)

    # ------------------------------------------------------------------ task hooks
    def sample_start(self, key): raise NotImplementedError
    def sample_unusual(self, key): raise NotImplementedError
    def symbolic(self, state): raise NotImplementedError
    def check(self, sym, a): raise NotImplementedError
    def motion(self, sym, state, a) -> physics.Motion: raise NotImplementedError
    def progress(self, sym): raise NotImplementedError
    def solved(self, sym): raise NotImplementedError
    def sym_features(self, sym): raise NotImplementedError
    def expert(self, state): raise NotImplementedError
    def describe(self, state, agent=None) -> str: raise NotImplementedError
    def violation_line(self, agent: int, action: str, code: int) -> str: raise NotImplementedError

    # ------------------------------------------------------------------ text (text.py)
    def violation_text(self, violations, joint_action) -> list[str]:
        """RoCo-style feedback lines for the agents whose actions fail."""
        return text.violation_text(self.violation_line, self._actions, violations, joint_action)

    def agent_index(self, agent) -> int:
        return plan_text.agent_index(self.agents, agent, "robot")

    def parse_action(self, action: str) -> int:
        """One action's text -> its id, or a ParseError that says what is wrong (`text.ActionParser.action`)."""
        return self.parser.action(action)

    def extra_targets(self) -> tuple[str, ...]:
        return ()

    def shape_hint(self, words) -> str:
        return "check the object names and their order"

    def parse(self, answer, agent: int | str | None = None):
        """RoCo's syntax: ``NAME <robot> ACTION <action>`` lines (an ``EXECUTE`` line and any other
        text are ignored). Returns the joint action, or with `agent` that robot's action id alone."""
        return self.parser.plan(answer, self.agents, agent)

    # ------------------------------------------------------------------ images
    def render(self, state: RocoState, width: int = 480, height: int = 360) -> np.ndarray:
        """An RGB image of the scene from the overview camera (offscreen OpenGL: EGL by default,
        OSMesa with MUJOCO_GL=osmesa). Raises RenderUnavailable with the reason when there is none."""
        return rendering.render(self, state, width, height)

    def mj_data(self, state: RocoState) -> mujoco.MjData:
        """The state as C MuJoCo data (positions computed), for rendering and inspection."""
        d = mujoco.MjData(self.mj_model)
        d.qpos[:] = np.asarray(state.qpos)
        d.qvel[:] = np.asarray(state.qvel)
        d.mocap_pos[:] = np.asarray(state.mocap)
        d.eq_active[:] = np.asarray(state.eq)
        mujoco.mj_forward(self.mj_model, d)
        return d

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def make_params(overrides: dict[str, Any]) -> RocoParams:
    """RocoParams, or ArmParams where `overrides` has arms=True (arms=False is the default task)."""
    fields = {f.name for f in dataclasses.fields(ArmParams)}
    unknown = set(overrides) - fields
    if unknown:
        raise TypeError(f"unknown parameter(s) {sorted(unknown)}; valid: {sorted(fields)}")
    arms = overrides.get("arms", False)
    if not isinstance(arms, bool):
        raise TypeError(f"arms must be True or False, got {arms!r}")
    rest = {k: v for k, v in overrides.items() if k != "arms"}
    return ArmParams(**rest) if arms else RocoParams(**rest)

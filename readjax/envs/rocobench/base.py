"""What the three DV-RoCoBench tasks share: the state (a MuJoCo simulation), the step, the
violation codes, the parser of RoCo's action syntax and rendering.

A task subclass supplies the scene, reads its symbolic state from the simulation
(`symbolic`), checks a joint action against its rules (`check`), turns a legal joint action into
a scripted `Motion`, and says how far the task has progressed (`progress`: the reward is its
increase) and whether it is done (`solved`). `step` ties them together:

    verify -> (legal and not all WAIT) ? simulate the motion : keep the state -> read -> reward

A joint action that fails verification is not simulated (RoCo's physical verification):
the state comes back unchanged and `info["violations"]` says why.
"""

from __future__ import annotations

import dataclasses
import re
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs import plan_text
from readjax.envs.base import TaskProfile
from readjax.envs.errors import ParseError
from readjax.envs.rocobench import physics, scene
from readjax.envs.rocobench import render as rendering

mujoco = rendering.import_mujoco()

# Violation codes of `verify`, one per agent.
(OK, CANNOT_DO, UNREACHABLE, COLLISION, NOT_HOLDING, HANDS_FULL, TWO_PUTS, TARGET_PANEL, OCCUPIED,
 ALREADY_DONE, TOOLS_NOT_AT_CUBE, MUST_WAIT, NOTHING_TO_DUMP) = range(13)
VIOLATION_NAMES = ("ok", "cannot_do", "unreachable", "collision", "not_holding", "hands_full", "two_puts",
                   "target_panel", "occupied", "already_done", "tools_not_at_cube", "must_wait",
                   "nothing_to_dump")
WAIT = 0   # action id 0 is WAIT for every robot of every task


@struct.dataclass
class RocoState:
    qpos: jax.Array      # (7 * n_objects,) free joints of the objects
    qvel: jax.Array      # (6 * n_objects,)
    mocap: jax.Array     # (n_robots, 3) end-effector positions
    eq: jax.Array        # (n_welds,) bool: which weld constraints are active (grasps, dustpan contents)
    time: jax.Array      # () int32 high-level steps taken


@dataclasses.dataclass(frozen=True)
class RocoParams:
    horizon: int = 15     # the paper's step limit on DV-RoCoBench


class RocoEnv:
    """Base of the tabletop tasks; see the module docstring. Subclasses set `spec`, `agents`,
    `_actions` (texts, WAIT first) and implement the task hooks."""

    profile: TaskProfile          # each task class sets its family's (profiles.py); make() sets it too
    verbs: dict[str, str] = {}           # verb -> syntax, for parse errors ("MOVE": "MOVE <cube>")

    def __init__(self, name: str, spec: scene.SceneSpec, agents: tuple[str, ...], actions: tuple[str, ...],
                 params: RocoParams = RocoParams()):
        self.name, self.spec, self.agents, self.params = name, spec, agents, params
        self._actions = actions
        self.mj_model = scene.build_model(spec)
        self.object_names = tuple(o.name for o in spec.objects)
        self._mjx = None
        self._host = None
        self._lookup = {_norm(a): i for i, a in enumerate(actions)}

    # ------------------------------------------------------------------ contract
    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def wait_action(self) -> int:
        return WAIT

    def action_names(self, agent: int | str = 0) -> tuple[str, ...]:
        return self._actions

    @property
    def physics(self) -> physics.MjxPhysics:
        if self._mjx is None:
            # Made concrete even when first touched inside a trace (jit of `step`), so later traces
            # do not capture that trace's arrays.
            with jax.ensure_compile_time_eval():
                self._mjx = physics.MjxPhysics(self.mj_model)
        return self._mjx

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

    def step(self, state: RocoState, joint_action):
        """Returns (state, reward, done, info) with info = success, violations (per agent)."""
        a = jnp.asarray(joint_action, jnp.int32)
        sym, violations, run, mocap, eq = self._plan(state, a)
        qpos, qvel = self.physics.run(state.qpos, state.qvel, mocap, eq)
        return self._finish(state, sym, violations, run, qpos, qvel, mocap[-1], eq[-1])

    def step_host(self, state: RocoState, joint_action, frames: list | None = None, frame_every: int = 3,
                  timings: dict | None = None):
        """`step` for one environment with the physics in C MuJoCo (same motion, same rules).
        With `frames` (a list), a rendered image of every `frame_every`-th substep is appended; with
        `timings` (a dict), the seconds spent in the C substeps are added to its "physics_s"."""
        if self._host is None:
            self._host = (physics.HostPhysics(self.mj_model), jax.jit(self._plan), jax.jit(self._finish))
        host, plan, finish = self._host
        a = jnp.asarray(joint_action, jnp.int32)
        sym, violations, run, mocap, eq = plan(state, a)
        if bool(run):
            record = None
            if frames is not None:
                record = lambda i, d: frames.append(rendering.render_data(self, d)) if i % frame_every == 0 else None
            t0 = time.perf_counter()
            qpos, qvel = host.run(state.qpos, state.qvel, mocap, eq, on_substep=record)
            if timings is not None:
                timings["physics_s"] = timings.get("physics_s", 0.0) + time.perf_counter() - t0
        else:
            qpos, qvel = state.qpos, state.qvel
        return finish(state, sym, violations, run, jnp.asarray(qpos), jnp.asarray(qvel), mocap[-1], eq[-1])

    def _plan(self, state, a):
        sym = self.symbolic(state)
        violations = self.check(sym, a)
        run = jnp.all(violations == OK) & jnp.any(a != WAIT)
        mocap, eq = physics.schedule(self.motion(sym, state, a), state.mocap, state.eq)
        return sym, violations, run, mocap, eq

    def _finish(self, state, sym, violations, run, qpos, qvel, mocap, eq):
        moved = RocoState(qpos=qpos, qvel=qvel, mocap=mocap, eq=eq, time=state.time)
        new = jax.tree.map(lambda x, y: jnp.where(run, x, y), moved, state)
        new = new.replace(time=state.time + 1)
        sym2 = self.symbolic(new)
        reward = (self.progress(sym2) - self.progress(sym)).astype(jnp.float32)
        success = self.solved(sym2)
        done = success | (new.time >= self.params.horizon)
        return new, reward, done, {"success": success, "violations": violations}

    def features(self, state: RocoState) -> jax.Array:
        """Numeric state for the critic: object positions, robot positions, active welds (what is
        held / in the dustpan), the task's symbolic facts (`sym_features`) and the time."""
        return jnp.concatenate([self.object_xyz(state).ravel(), state.mocap.ravel(), state.eq.astype(jnp.float32),
                                self.sym_features(self.symbolic(state)),
                                (state.time / self.params.horizon)[None]]).astype(jnp.float32)

    # ------------------------------------------------------------------ helpers for tasks
    def object_xyz(self, state: RocoState) -> jax.Array:
        return state.qpos.reshape(len(self.spec.objects), 7)[:, :3]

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

    # ------------------------------------------------------------------ text
    def violation_text(self, violations, joint_action) -> list[str]:
        """RoCo-style feedback lines for the agents whose actions fail."""
        lines = []
        for i, (v, a) in enumerate(zip(np.asarray(violations).tolist(), np.asarray(joint_action).tolist())):
            if v != OK:
                lines.append(self.violation_line(i, self._actions[a], v))
        return lines

    def agent_index(self, agent) -> int:
        return plan_text.agent_index(self.agents, agent, "robot")

    def parse_action(self, text: str) -> int:
        """One action's text ("PICK cheese", "PUT ham on cutting_board") -> its id, or a ParseError
        that says what is wrong (unknown verb, unknown object, wrong shape)."""
        key = _norm(text)
        if key in self._lookup:
            return self._lookup[key]
        words = key.split()
        verbs = ", ".join(self.verbs.values())
        if not words:
            raise ParseError(f"empty action; the actions are {verbs}")
        if words[0] not in self.verbs:
            raise ParseError(f"unknown action {words[0]!r}; the actions are {verbs}")
        names = set(self.object_names) | set(self.extra_targets())
        unknown = [w for w in words[1:] if w not in names and w not in ("on", "place")]
        if unknown:
            raise ParseError(f"unknown object {unknown[0]!r} in {text.strip()!r}; the objects are "
                             f"{', '.join(self.object_names + tuple(self.extra_targets()))}")
        raise ParseError(f"{text.strip()!r} is not a valid action: {self.verbs[words[0]]} "
                         f"({self.shape_hint(words)})")

    def extra_targets(self) -> tuple[str, ...]:
        return ()

    def shape_hint(self, words) -> str:
        return "check the object names and their order"

    def parse(self, text, agent: int | str | None = None):
        """RoCo's syntax: ``NAME <robot> ACTION <action>`` lines (an ``EXECUTE`` line and any other
        text are ignored). Returns the joint action, or with `agent` that robot's action id alone."""
        return plan_text.parse_plan(text, self.agents, lambda i, words: self.parse_action(words), agent, "robot")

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


def _norm(text: str) -> str:
    """Case, surrounding punctuation, brackets and repeated spaces do not matter."""
    t = text.strip().strip(".,;").replace("[", "").replace("]", "")
    t = re.sub(r"\s+", " ", t).lower()
    return t


def make_params(overrides: dict[str, Any]) -> RocoParams:
    fields = {f.name for f in dataclasses.fields(RocoParams)}
    unknown = set(overrides) - fields
    if unknown:
        raise TypeError(f"unknown parameter(s) {sorted(unknown)}; valid: {sorted(fields)}")
    return RocoParams(**overrides)

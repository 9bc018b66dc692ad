"""A tabletop task with its robot arms: `ArmedTask`, what `readjax.envs.make(name, arms=True)`
builds (docs/arms.md, "The arms in the tasks").

The wrapper owns everything the arms need, built by its constructor: the host verifier
(`arms`, verify.ArmVerifier, with its plan cache), the jitted planner (`arm_planner`,
batched.BatchedArmPlanner) and a host stepper that plans with the verifier (`host`). A joint
action that passes the task's rules is planned with the arms and runs only when its motion plans
(its ARM_* codes otherwise, the state kept but for the time); the state carries the arms'
configuration (`RocoState.arm_q`), where the last executed motion's path ended. The objects still
move by the task's scripted mocap motion. Everything else (features, rules, text, the critic's
view) is the wrapped task's (`task`): the Task interface's members by forwarding properties
declared on the class (Python 3.12's `isinstance` on a runtime protocol looks members up
statically, with `inspect.getattr_static`, and would not see `__getattr__`'s), the rest through
attribute lookup.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from readjax.envs import base as base_protocol
from readjax.envs.rocobench import base, host
from readjax.envs.rocobench import render as rendering
from readjax.envs.rocobench.arms.batched import BatchedArmPlanner
from readjax.envs.rocobench.arms.verify import ArmVerifier
from readjax.envs.rocobench.codes import OK


class ArmedTask:
    """`task` (a base.RocoEnv without arms) with its robot arms; see the module docstring. `share`:
    the jitted planner's sub-batch (`batched.cond_some`; None: `cond_any`, every lane; "auto":
    `batched.default_share`, 1/8 on an accelerator, None on the CPU)."""

    def __init__(self, task: base.RocoEnv, params: base.ArmParams, share: float | None | str = "auto"):
        if task.params.horizon != params.horizon:
            raise ValueError(f"{task.name}: the task's horizon {task.params.horizon} is not the arms' {params.horizon}")
        self.task, self.params = task, params
        self.name, self.agents = task.name, task.agents
        if "profile" in vars(task):          # `readjax.envs.make` sets it on the task it returns
            self.profile = task.profile
        self.arms = ArmVerifier(task)
        self.arm_planner = BatchedArmPlanner(task, self.arms, share=share)
        self.host = host.HostStepper(task, self.arms)
        self.rest_q = jnp.asarray(self.arms.rest_q, jnp.float32)

    def __getattr__(self, name):
        if name == "task":                  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.task, name)

    @property
    def checks_motion(self) -> bool:
        """The arms plan each rule-legal joint action on the host (`MotionCheckedTask`)."""
        return True

    def reset(self, key: jax.Array) -> base.RocoState:
        """The task's start state, the arms at rest (`ArmVerifier.rest_q`)."""
        return self.task.reset(key).replace(arm_q=self.rest_q)

    def reset_random(self, key: jax.Array) -> base.RocoState:
        return self.task.reset_random(key).replace(arm_q=self.rest_q)

    def step(self, state: base.RocoState, joint_action):
        """The task's step, a rule-legal joint action planned first by the jitted arm planner
        (`arm_planner`) and run only when its motion plans, as in `step_host`; `arm_q` becomes
        where the planned path ends. On a CPU, jit it with `arms.ik.jit` (MJX kinematics of the arms)."""
        task = self.task
        a = jnp.asarray(joint_action, jnp.int32)
        sym, violations, run, mocap, eq = task.prepare_step(state, a)
        arm = self.arm_planner.plan(state, a, _arm_key(state, a))
        failed = run & (arm.codes != OK).any()
        violations, run = jnp.where(failed, arm.codes, violations), run & ~failed
        qpos, qvel = task.physics.run(state.qpos, state.qvel, mocap, eq)
        new, reward, done, info = task.finish_step(state, sym, violations, run, qpos, qvel, mocap, eq)
        return new.replace(arm_q=jnp.where(run, arm.arm_q_end, state.arm_q)), reward, done, info

    def step_host(self, state: base.RocoState, joint_action, frames: list | None = None, frame_every: int = 3,
                  timings: dict | None = None):
        """`step` for one environment on the host: the host verifier plans, C MuJoCo simulates
        (`host.HostStepper.step`)."""
        return self.host.step(state, joint_action, frames, frame_every, timings)

    def motion_feedback(self, state: base.RocoState, joint_action, agents=None) -> list[str]:
        """RoCo's lines for a rule-legal joint action whose arm motion fails ([] when it plans);
        with `agents`, only failures involving them (`ArmVerifier.feedback`)."""
        return self.arms.feedback(state, joint_action, agents)

    def render(self, state: base.RocoState, width: int = 480, height: int = 360):
        """An image of the scene with the arms at `state.arm_q` (`base.RocoEnv.render` says how)."""
        return rendering.render_arms(self.task, self.arms, state, width, height)

    def __repr__(self) -> str:
        return repr(self.task)


def _forwarded(name: str) -> property:
    return property(lambda self: getattr(self.task, name), doc=f"The wrapped task's `{name}`.")


# The interface members ArmedTask does not define itself, forwarded to the task by class-level
# properties (module docstring); the data attributes are the instance's own (set in __init__).
for _member in sorted(set(base_protocol.protocol_members(base_protocol.HostSteppedTask))
                      | set(base_protocol.protocol_members(base_protocol.MotionCheckedTask))):
    if _member not in vars(ArmedTask) and _member not in ("name", "agents", "params", "profile"):
        setattr(ArmedTask, _member, _forwarded(_member))


def _arm_key(state: base.RocoState, a) -> jax.Array:
    """The arm planner's random key, a hash of the state's objects and arms and the joint action:
    a rerun, or the same proposal in another batch, plans the same (the host seeds by them too)."""
    bits = jax.lax.bitcast_convert_type(jnp.concatenate([state.qpos, state.arm_q]), jnp.uint32)
    mix = jnp.arange(1, bits.size + 1, dtype=jnp.uint32) * jnp.uint32(2654435761)
    h = (bits * mix).sum() + (a.astype(jnp.uint32) * (jnp.arange(1, a.size + 1, dtype=jnp.uint32) * jnp.uint32(40503))).sum()
    return jax.random.fold_in(jax.random.key(0), h)

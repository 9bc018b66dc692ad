"""One tabletop environment stepped on the host: the task's step with the physics in C MuJoCo
(`physics.HostPhysics`), faster than MJX at batch 1 on a CPU. The rules and the result are the
task's own jitted functions (`prepare_step`, `finish_step`), so both steppers simulate the same
motion under the same rules.

A task holds one `HostStepper` (`env.host`, `env.step_host`); a task with arms (arms/armed.py)
holds one with its host arm verifier, which plans each rule-legal joint action first. The stepper
reuses one MjData: callers that step one task from several threads take turns
(`readjax.envs.compiled.CompiledTask.step_one`).
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp

from readjax.envs.rocobench import physics
from readjax.envs.rocobench import render as rendering


class HostStepper:
    """`step` of one environment of `task` in C MuJoCo; with `arms` (the task's
    `arms.verify.ArmVerifier`), a rule-legal joint action runs only when the arms' motion plans."""

    def __init__(self, task, arms: Any = None):
        self.task, self.arms = task, arms
        self.physics = physics.HostPhysics(task.mj_model)
        self.prepare, self.finish = jax.jit(task.prepare_step), jax.jit(task.finish_step)

    def step(self, state, joint_action, frames: list | None = None, frame_every: int = 3,
             timings: dict | None = None):
        """(state, reward, done, info) as the task's `step`. With `frames` (a list), a rendered
        image of every `frame_every`-th substep is appended (with arms, as many of the arms along
        their planned path, `render.arm_frames`); with `timings` (a dict), the seconds spent in the C
        substeps are added to its "physics_s". With arms, a rule-legal joint action whose motion
        fails gets its ARM_* codes and does not run, and the new state's `arm_q` is where the
        planned path ends."""
        task, arms = self.task, self.arms
        a = jnp.asarray(joint_action, jnp.int32)
        sym, violations, run, mocap, eq = self.prepare(state, a)
        arm = arms.plan(state, a) if arms is not None and bool(run) else None
        if arm is not None and not arm.ok:
            violations, run = jnp.asarray(arms.codes(arm)), jnp.asarray(False)
        if bool(run):
            record = None
            if frames is not None and arm is None:
                record = lambda i, d: frames.append(rendering.render_data(task, d)) if i % frame_every == 0 else None
            t0 = time.perf_counter()
            qpos, qvel = self.physics.run(state.qpos, state.qvel, mocap, eq, on_substep=record)
            if timings is not None:
                timings["physics_s"] = timings.get("physics_s", 0.0) + time.perf_counter() - t0
            if frames is not None and arm is not None:       # the arms along their planned path
                frames += rendering.arm_frames(task, arms, arm, state, qpos, frame_every)
        else:
            qpos, qvel = state.qpos, state.qvel
        new, reward, done, info = self.finish(state, sym, violations, run, qpos, qvel, mocap, eq)
        if arm is not None and arm.ok:
            new = new.replace(arm_q=jnp.asarray(arm.path[-1], jnp.float32))
        return new, reward, done, info

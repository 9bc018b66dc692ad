"""Each task's jitted functions, built once per task object and shared by every episode, planner,
scorer and thread; and the one place that decides whether a single environment steps on the host.

A fresh `jax.jit(env.step)` is a new function to JAX and traces again: building the wrappers per
episode or per planner paid the trace (and, for MJX tasks, the compile) every time.
"""

from __future__ import annotations

import threading

import jax

from readjax.envs.base import HostSteppedTask, Task, checks_motion


def host_stepping(env: Task) -> bool:
    """Whether `env`'s rollouts (critic data, Monte-Carlo checks) step one environment at a time on
    the host (`step_host`, C MuJoCo) rather than batched through the jitted `step`: on a CPU, for
    tasks that have a host simulator (C MuJoCo for one environment is faster there than any MJX
    batch; docs/benchmarks.md); on any backend for a task whose check runs on the host
    (`checks_motion`: a tabletop task made with arms=True)."""
    return episode_host_stepping(env) and (jax.default_backend() == "cpu" or checks_motion(env))


def episode_host_stepping(env: Task) -> bool:
    """Whether an episode's single environment (`CompiledTask.step_one`: evaluate, replay) steps on
    the host: every task with a host simulator, on every backend. C MuJoCo for one environment
    needs no MJX compile (an H100's first evaluate episode on sweep/Y3_G3 took 11.7 s cold with
    the MJX step) and gives a GPU machine's episodes the physics of a CPU's."""
    return isinstance(env, HostSteppedTask)


class CompiledTask:
    """`env`'s jittable functions under one `jax.jit` each, plus `step_one`, the single-environment
    step of the episode runner and the host-side rollouts (`episode_host_stepping` picks which)."""

    def __init__(self, env: Task):
        self.env = env
        self.reset = jax.jit(env.reset)
        self.reset_random = jax.jit(env.reset_random)
        self.step = jax.jit(env.step)
        self.verify = jax.jit(env.verify)
        self.features = jax.jit(env.features)
        self.expert = jax.jit(env.expert)
        # where the task says which start configuration a state is in (calibration's state identity)
        self.configuration = jax.jit(env.configuration) if callable(getattr(env, "configuration", None)) else None
        self.host = episode_host_stepping(env)
        # step_host reuses one MjData per env: concurrent episodes of one env take turns (callers
        # of `env.step_host` outside `step_one` hold it too).
        self.host_lock = threading.Lock()

    def step_one(self, state, joint_action):
        """(state, reward, done, info) of one environment."""
        if not self.host:
            return self.step(state, joint_action)
        with self.host_lock:
            return self.env.step_host(state, joint_action)


def compiled(env: Task) -> CompiledTask:
    """The CompiledTask of `env`, kept on the task object (it lives and dies with it; no global
    registry holds a task). Made on first use: building it traces nothing (the wrappers trace at
    their first call), and `dict.setdefault` is atomic, so threads asking at once all get the one
    that was stored."""
    c = vars(env).get("_compiled")
    return c if c is not None else vars(env).setdefault("_compiled", CompiledTask(env))

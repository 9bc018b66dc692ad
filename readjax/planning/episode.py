"""The episode runner: a host loop that asks the planner, executes the joint action in the
simulator, and records everything (what a critic needs to train on the planner's own data, and
what the metrics need).

SR: the task succeeded within the step limit. ES: steps executed (a failed episode counts the
full limit). NQ: every LLM request (refinements, dialog turns, reflections, failed queries).

Complete or not: a query that failed for server reasons (the backend's `error`, after its retries:
HTTP 5xx/429, timeouts, connection errors, malformed responses) says nothing about the planner. An
episode whose failed queries exceed `max_failed_fraction` of its NQ is recorded with
`"complete": false` (default 0: any failed query); `summary.py` leaves it out of SR / ES / NQ and
lists it, and `experiments.evaluate` runs it again on resume. Parse errors are the LLM's own
answers and never make an episode incomplete.

Disturbance (the paper's Table 1: "we reset the task and reinitialize the state without giving any
hints about this resetting"): with `disturb_at=n`, after n executed steps (before the planner plans
step n) the environment goes back to the state this episode started in (the state
`env.reset(jax.random.key(seed))` gave at t=0: the same layout and object positions, not a new
random one), except that its `time` (steps taken) is set to n, so the step counter the planner
sees keeps counting ("Time step: n", and the critic's time feature) and gives no hint. Only RoCo-P
is told (`Planner.told_reset`), in true words. n counts executed steps before the reset, so n = 0
(the first of the paper's n = 0..3) resets before the first step: the state already is the
initial state, nothing changes, no planner is told, and the record says `"reset_at": null` (the
undisturbed baseline of the test); for n >= 1 it says `"reset_at": n`. `"disturb_at"` stays the
asked-for n (part of the episode's key).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from readjax.envs.base import Task
from readjax.envs.compiled import compiled
from readjax.planning.planner import Planner, Query


def step_limit(env: Task) -> int:
    return int(env.params.horizon)


def is_complete(failed_queries: int, nq: int, max_failed_fraction: float = 0.0) -> bool:
    """An episode counts when at most `max_failed_fraction` of its queries failed (0: none may fail;
    1: always, the behaviour before episodes could be incomplete)."""
    return failed_queries <= max_failed_fraction * nq


def reset_to_start(initial, t: int):
    """The episode's initial state with its step counter (`time`, steps taken) set to `t`."""
    return initial.replace(time=jnp.asarray(t, jnp.asarray(initial.time).dtype))


def run_episode(env: Task, planner: Planner, seed: int, disturb_at: int | None = None,
                limit: int | None = None, max_failed_fraction: float = 0.0, start=None) -> dict:
    """One episode; returns its JSON-ready record (`episodes.jsonl` holds one per line; NaN or
    infinite numbers are made null when it is written). The task's jitted functions are shared by
    every episode (`compiled`); a task with a host simulator steps there on every backend
    (`compiled.episode_host_stepping`). `start`: a state from `env.reset_random` to begin in
    instead of `env.reset(key(seed))` (the critic's LLM-policy data, `readjax.critic.llm_data`);
    the record's `"start"` says `"random"` then, else `"reset"`."""
    limit = limit or step_limit(env)
    if disturb_at is not None and disturb_at >= limit:
        raise ValueError(f"disturb_at={disturb_at} is never reached: {env.name} stops after {limit} steps")
    fns = compiled(env)
    step, features = fns.step_one, fns.features
    state = initial = env.reset(jax.random.key(seed)) if start is None else start
    planner.begin_episode(seed)
    t0, steps, success, reset_at = time.perf_counter(), [], False, None
    queries: list[Query] = []
    for t in range(limit):
        if disturb_at is not None and t == disturb_at and t > 0:
            state = reset_to_start(initial, t)
            reset_at = t
            planner.told_reset(t)
        plan = planner.plan(state, t)
        joint = np.asarray(plan.joint_action, np.int32)
        f = np.asarray(features(state)).round(6).tolist()
        state, reward, done, info = step(state, joint)
        reward = float(reward)
        planner.end_step(t, joint, reward, plan)
        steps.append({"t": t, "features": f, "joint_action": joint.tolist(), "reward": reward,
                      "accepted": plan.accepted, "scores": plan.scores, "feedback": plan.feedback,
                      "executed_scores": plan.executed_scores, "evaluations": plan.evaluations,
                      "queries": [q.to_json() for q in plan.queries]})
        queries += plan.queries
        if bool(info["success"]):
            success = True
            break
        if bool(done):
            break
    failed = sum(q.error is not None for q in queries)
    return {
        "task": env.name, "method": planner.method, "seed": seed, "disturb_at": disturb_at,
        "reset_at": reset_at, "start": "reset" if start is None else "random",
        "llm": planner.llm.name, "simulated": bool(planner.llm.simulated),
        "success": success, "es": len(steps) if success else limit, "steps_executed": len(steps),
        "nq": len(queries), "cache_hits": sum(bool(q.cached) for q in queries),
        "failed_queries": failed, "complete": is_complete(failed, len(queries), max_failed_fraction),
        "parse_errors": sum(q.parse_error is not None for q in queries),
        "context_overflows": sum(q.context_overflow for q in queries),
        "prompt_tokens": sum(q.prompt_tokens for q in queries),
        "completion_tokens": sum(q.completion_tokens for q in queries),
        "wall_seconds": round(time.perf_counter() - t0, 3), "steps": steps,
    }

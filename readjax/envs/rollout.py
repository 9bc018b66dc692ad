"""The one episode engine, `runner(env, policy)(starts)`: batches of episodes of a policy from given
start states, on the device (`jit` + `vmap` over episodes + `lax.scan` over the steps) or on the host
(one environment at a time with `compiled(env).step_one`), as `readjax.envs.compiled.host_stepping`
decides; either way the result is the same `Transition` record. Plus the policies every caller
shares (uniform random, expert), the discounted returns-to-go, and `episodes` (per-episode
success, length and return).

A policy is ``policy(key, state) -> joint_action``. An episode may take one given joint action at
one given step instead of the policy's (`Starts.forced_step` / `forced_action`): the critic's
exploring starts and its Monte-Carlo Q(s, a) estimates both do. Every episode runs all the steps
of its keys (that keeps the scan static); steps after its end are marked invalid.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax import sharding
from readjax.envs.base import Task
from readjax.envs.compiled import compiled, host_stepping

Policy = Callable[[jax.Array, Any], jax.Array]


@struct.dataclass
class Transition:
    """Per-step records, (episodes, steps, ...) arrays. On invalid steps (after the episode's end)
    reward is 0, done is True, valid and success are False, and the other fields are unspecified."""

    action: Any           # (..., n_agents) the joint action taken
    reward: Any           # (...,) the env's reward (unscaled)
    done: Any             # (...,) bool: the episode has ended by the end of this step
    valid: Any            # (...,) bool: the step was taken before the episode's end
    success: Any          # (...,) bool: the env's info["success"] after this step
    features: Any = None  # (..., F) env.features of the state the step was taken from, when asked
    state: Any = None     # the state the step was taken from (a pytree), when asked
    as_wait: Any = None   # (...,) bool: the step changed nothing but the time, as all-WAIT does (the
                          # env's info["as_wait"], where its info has one: a refused joint action)


@struct.dataclass
class Starts:
    """A batch of episodes to run: start states, the policy's key of every step (the number of steps
    is `keys.shape[1]`), and the one joint action each episode takes instead of the policy's at
    step `forced_step` (none where forced_step >= the number of steps)."""

    state: Any                 # (n, ...) pytree
    keys: jax.Array            # (n, steps) keys
    forced_step: jax.Array     # (n,) int32
    forced_action: jax.Array   # (n, n_agents) int32

    @classmethod
    def plain(cls, env: Task, state, keys) -> "Starts":
        """Episodes that follow the policy at every step."""
        n, steps = keys.shape[:2]
        return cls(state, keys, jnp.full((n,), steps, jnp.int32), jnp.zeros((n, env.n_agents), jnp.int32))


def random_joint_action(env: Task, key, shape: tuple[int, ...] = ()) -> jax.Array:
    """(*shape, n_agents) actions uniform over each agent's actions."""
    n_actions = jnp.array([len(env.action_names(i)) for i in range(env.n_agents)])
    return jnp.floor(jax.random.uniform(key, shape + (env.n_agents,)) * n_actions).astype(jnp.int32)


def legal_joint_action(env: Task, key, state, candidates: int = 16) -> tuple[jax.Array, jax.Array]:
    """(joint action (n_agents,), found): a joint action of `state` that `env.verify` lets run and
    that is not all WAIT, uniform over `candidates` draws. Each draw gives every agent an action
    uniform over those `verify` lets run while the others WAIT (WAIT included), so a draw is a
    random combination of individually legal actions; the draws the joint check refuses, or that
    are all WAIT, are dropped. found is False where every draw was (the first draw is returned)."""
    n_actions = [len(env.action_names(i)) for i in range(env.n_agents)]
    width, wait = max(n_actions), jnp.full((env.n_agents,), env.wait_action, jnp.int32)
    ids = jnp.arange(width, dtype=jnp.int32)

    def alone(i):       # (width,) agent i's action j runs while the others WAIT
        ok = jax.vmap(lambda j: env.verify(state, wait.at[i].set(j))[i] == 0)(jnp.minimum(ids, n_actions[i] - 1))
        return ok & (ids < n_actions[i])

    legal_alone = jnp.stack([alone(i) for i in range(env.n_agents)]) | (ids == env.wait_action)[None]
    k_draw, k_pick = jax.random.split(key)
    logits = jnp.where(legal_alone, 0.0, -jnp.inf)
    draws = jax.random.categorical(k_draw, logits, shape=(candidates, env.n_agents)).astype(jnp.int32)
    ok = jax.vmap(lambda a: (env.verify(state, a) == 0).all() & (a != wait).any())(draws)
    pick = jax.random.categorical(k_pick, jnp.where(ok, 0.0, -jnp.inf))
    return draws[jnp.where(ok.any(), pick, 0)], ok.any()


def random_policy(env: Task) -> Policy:
    """Uniform over each agent's actions."""
    return lambda key, state: random_joint_action(env, key)


def expert_policy(env: Task) -> Policy:
    return lambda key, state: env.expert(state)


@jax.jit
def returns_to_go(reward, done, gamma):
    """Discounted returns-to-go along the last (time) axis, restarting after every done step: one
    batch of episodes (..., steps) or a flat dataset of whole episodes in order. Usable under vmap
    and jit."""
    reward = jnp.moveaxis(jnp.asarray(reward, jnp.float32), -1, 0)
    done = jnp.moveaxis(jnp.asarray(done).astype(jnp.float32), -1, 0)

    def back(g, x):
        r, d = x
        g = r + gamma * g * (1.0 - d)
        return g, g

    _, out = jax.lax.scan(back, jnp.zeros(reward.shape[1:], jnp.float32), (reward, done), reverse=True)
    return jnp.moveaxis(out, 0, -1)


def _run_device(env: Task, policy: Policy, starts: Starts, features: bool, states: bool) -> Transition:
    """Every episode of `starts` under `vmap`, its steps under `lax.scan` (pure, jittable)."""
    steps = starts.keys.shape[1]

    def one(start: Starts) -> Transition:
        def body(carry, x):
            s, ended = carry
            k, t = x
            a = jnp.where(t == start.forced_step, start.forced_action, policy(k, s))
            s2, r, d, info = env.step(s, a)
            live = ~ended
            record = Transition(action=a, reward=jnp.where(live, r, 0.0), done=ended | d, valid=live,
                                success=live & info["success"], features=env.features(s) if features else None,
                                state=s if states else None, as_wait=info.get("as_wait"))
            return (s2, ended | d), record

        _, out = jax.lax.scan(body, (start.state, jnp.array(False)), (start.keys, jnp.arange(steps)))
        return out

    return jax.vmap(one)(starts)


def _run_host(env: Task, act: Callable, starts: Starts, features: bool, states: bool) -> Transition:
    """The episodes of `starts` one at a time, each step by `compiled(env).step_one` (C MuJoCo for
    the tasks with a host simulator); `act`, jitted, gives the policy's action (and the features);
    numpy arrays."""
    step = compiled(env).step_one
    n, n_steps = starts.keys.shape[:2]
    forced_step, forced_action = jax.device_get((starts.forced_step, starts.forced_action))
    actions = np.zeros((n, n_steps, env.n_agents), np.int32)
    reward = np.zeros((n, n_steps), np.float32)
    done = np.ones((n, n_steps), bool)
    valid = np.zeros((n, n_steps), bool)
    success = np.zeros((n, n_steps), bool)
    as_wait = None
    feats = None
    trace = jax.tree.map(lambda x: np.zeros((n, n_steps) + x.shape[1:], x.dtype), starts.state) if states else None
    for e in range(n):
        s = jax.tree.map(lambda x: x[e], starts.state)
        for t in range(n_steps):
            if states:
                jax.tree.map(lambda buf, x: buf.__setitem__((e, t), np.asarray(x)), trace, s)
            a, f = act(starts.keys[e, t], s)
            a = forced_action[e] if t == forced_step[e] else np.asarray(a)
            if features:
                if feats is None:
                    feats = np.zeros((n, n_steps) + f.shape, np.float32)
                feats[e, t] = f
            actions[e, t] = a
            s, r, d, info = step(s, a)
            reward[e, t], done[e, t], valid[e, t], success[e, t] = float(r), bool(d), True, bool(info["success"])
            if "as_wait" in info:
                as_wait = np.zeros((n, n_steps), bool) if as_wait is None else as_wait
                as_wait[e, t] = bool(info["as_wait"])
            if done[e, t]:
                break
    return Transition(action=actions, reward=reward, done=done, valid=valid, success=success, features=feats,
                      state=trace, as_wait=as_wait)


def runner(env: Task, policy: Policy, features: bool = True, states: bool = False) -> Callable[[Starts], Transition]:
    """`run(starts) -> Transition`: the episodes of `starts` under `policy`, recording env.features
    (`features`) and the states (`states`) of every step. Jitted on the device (vmap over episodes,
    lax.scan over steps), or one environment at a time on the host where `host_stepping(env)` says
    so; the same record either way. Made once per policy, it compiles once per batch shape."""
    if host_stepping(env):
        act = jax.jit(lambda k, s: (policy(k, s), env.features(s) if features else None))
        return lambda starts: _run_host(env, act, starts, features, states)
    # Several local devices: the episodes are split over them (readjax.sharding); one: this jit as is.
    return sharding.over_rows(jax.jit(lambda starts: _run_device(env, policy, starts, features, states)))


def _queue_device(env: Task, policy: Policy, starts: Starts, n, gamma, slots: int) -> jax.Array:
    """(capacity,) the discounted return of each of the first `n` episodes of `starts` (0 after them),
    `slots` episodes stepped at a time: a slot whose episode ended takes the next one waiting, so no
    step is spent on an ended episode except while the queue's last ones run (pure, jittable)."""
    cap, steps = starts.keys.shape[:2]
    load = lambda idx: jax.tree.map(lambda x: x[jnp.minimum(idx, cap - 1)], starts.state)
    first = jnp.arange(slots)
    step = jax.vmap(lambda s, a: env.step(s, a)[:3])

    def body(c):
        task, state, t, ret, disc, nxt, out = c
        live, tk = task < n, jnp.minimum(task, cap - 1)
        policy_a = jax.vmap(policy)(starts.keys[tk, t], state)
        a = jnp.where((t == starts.forced_step[tk])[:, None], starts.forced_action[tk], policy_a)
        s2, r, d = step(state, a)
        ret, disc, t = ret + disc * r, disc * gamma, t + 1
        end = live & (d | (t >= steps))
        out = out.at[jnp.where(end, task, cap)].set(ret, mode="drop")
        new = jnp.where(end, nxt + jnp.cumsum(end) - 1, task)
        fresh = load(new)
        pick = lambda f, x: jnp.where(end.reshape(end.shape + (1,) * (x.ndim - 1)), f, x)
        return (new, jax.tree.map(pick, fresh, s2), jnp.where(end, 0, t), jnp.where(end, 0.0, ret),
                jnp.where(end, 1.0, disc), nxt + end.sum(), out)

    init = (first, load(first), jnp.zeros(slots, jnp.int32), jnp.zeros(slots, jnp.float32),
            jnp.ones(slots, jnp.float32), jnp.asarray(slots, jnp.int32), jnp.zeros(cap, jnp.float32))
    return jax.lax.while_loop(lambda c: (c[0] < n).any(), body, init)[-1]


def returns_runner(env: Task, policy: Policy, gamma: float, slots: int, capacity: int) -> Callable[[Starts], np.ndarray]:
    """`fn(starts) -> (n,)` the discounted return (unscaled rewards) of each episode of `starts` under
    `policy`: `returns_to_go(runner(env, policy)(starts).reward, ...)[:, 0]` to float rounding, with
    the same keys and forced actions. On one device, for a device-stepped task, the episodes run
    through a work queue (`_queue_device`: `slots` at a time, no steps after an episode's end; one
    compiled program for `capacity` episodes, their count as data); elsewhere through `runner`: on
    the host one episode at a time, on several devices in pieces of `slots` (the last padded by
    repeating its final episode, so that one shape is compiled)."""
    if not host_stepping(env) and sharding.size() == 1:
        queue = jax.jit(lambda s, m: _queue_device(env, policy, s, m, gamma, min(slots, capacity)))
        return lambda starts: _in_pieces(starts, capacity, True, lambda part, m: queue(part, jnp.asarray(m, jnp.int32)))
    run = runner(env, policy, features=False)

    def scan(part, m):
        steps = run(part)
        return returns_to_go(steps.reward, steps.done, gamma)[:, 0]

    host = host_stepping(env)
    return lambda starts: _in_pieces(starts, starts.keys.shape[0] if host else slots, not host, scan)


@jax.jit
def take(tree, idx):
    """The rows `idx` of every leaf of `tree` (leading axis), as one jitted program per tree
    structure, shapes and index length: indexing each leaf eagerly compiles a gather per leaf
    shape and index length (the ranking labels' thread compiled ~30 such programs)."""
    return jax.tree.map(lambda x: x[idx], tree)


@jax.jit
def take_concat(trees: tuple, idxs: tuple):
    """The rows `idxs[i]` of `trees[i]`, concatenated leaf by leaf (one jitted program)."""
    return jax.tree.map(lambda *x: jnp.concatenate(x), *(jax.tree.map(lambda x: x[i], t) for t, i in zip(trees, idxs)))


def _in_pieces(starts: Starts, size: int, pad: bool, fn: Callable) -> np.ndarray:
    """np.concatenate of fn(piece, count) over pieces of `size` episodes of `starts` (each padded to
    `size` by repeating its final episode where `pad`), each cut to its count."""
    total, out = starts.keys.shape[0], [np.zeros(0, np.float32)]
    for lo in range(0, total, max(size, 1)):
        m = min(size, total - lo)
        idx = np.minimum(np.arange(lo, lo + size), total - 1) if pad else np.arange(lo, lo + m)
        out.append(np.asarray(fn(take(starts, idx), m))[:m])
    return np.concatenate(out)


@struct.dataclass
class EpisodeStats:
    success: jax.Array   # (episodes,) bool
    length: jax.Array    # (episodes,) steps until done (the horizon when never done)
    ret: jax.Array       # (episodes,) undiscounted team return


def episodes(env: Task, policy: Policy, key: jax.Array, n: int, start: str = "reset") -> EpisodeStats:
    """`n` episodes of at most the horizon from `env.reset` (start="reset") or `env.reset_random`
    ("random"). Traceable under an outer `jit` for device-stepped tasks."""
    reset = {"reset": env.reset, "random": env.reset_random}[start]

    def draw(key):
        k0, k1 = jax.random.split(key)
        return reset(k0), jax.random.split(k1, env.params.horizon)

    state, keys = jax.vmap(draw)(jax.random.split(key, n))
    steps = runner(env, policy, features=False)(Starts.plain(env, state, keys))
    return EpisodeStats(success=jnp.any(steps.success, 1), length=jnp.sum(steps.valid, 1),
                        ret=jnp.sum(steps.reward, 1))

"""Batched data collection, entirely in JAX: `vmap` over episodes, `lax.scan` over the horizon.

Behaviour policies: ``expert``, ``random`` (uniform over each agent's actions) and
``eps-expert`` (each agent follows the expert with probability 1 - eps, else acts at random;
the default). A fraction ``random_start`` of the episodes starts from ``env.reset_random``:
the paper's resets to states the behaviour policy would not reach, for coverage. A fraction
``explore`` of the episodes takes one uniformly random joint action at a random step and follows
the behaviour policy before and after it; only the steps from that one on are kept (Monte-Carlo
"exploring starts" at on-policy states and times): every return in the data is still a sample of
Q^mu, and the critic sees what non-behaviour actions lead to, which scoring an LLM's proposal needs.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from readjax.critic.dataset import Dataset
from readjax.envs.compiled import host_stepping

Behavior = Literal["eps-expert", "expert", "random"]
BEHAVIORS = ("eps-expert", "expert", "random")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    behavior: Behavior = "eps-expert"
    eps: float = 0.2             # eps-expert: chance that an agent acts at random instead
    random_start: float = 0.5    # fraction of episodes started from reset_random
    explore: float = 1.0         # fraction of episodes with one uniformly random joint action (see above)
    gamma: float = 0.8           # see docs/critic.md: 0.95 hid one-step delays in the fit error


def random_joint_action(env, key):
    n_actions = jnp.array([len(env.action_names(i)) for i in range(env.n_agents)])
    return jnp.floor(jax.random.uniform(key, (env.n_agents,)) * n_actions).astype(jnp.int32)


def behavior_policy(env, behavior: str, eps: float = 0.2):
    """policy(key, state) -> joint action."""
    if behavior not in BEHAVIORS:
        raise ValueError(f"unknown behavior {behavior!r}; choose one of {', '.join(BEHAVIORS)}")

    def random_actions(key):
        return random_joint_action(env, key)

    def policy(key, state):
        if behavior == "random":
            return random_actions(key)
        expert = env.expert(state)
        if behavior == "expert":
            return expert
        k_explore, k_act = jax.random.split(key)
        explore = jax.random.uniform(k_explore, (env.n_agents,)) < eps
        return jnp.where(explore, random_actions(k_act), expert)

    return policy


def reward_scale(env) -> float:
    """Rewards are scaled so that one unit of task progress is 1 (the task profile's; Overcooked's
    delivery is 20)."""
    return float(env.profile.reward_scale)


def _episode_start(env, cfg: CollectConfig, key):
    """An episode's random draws: its start state, whether and when it takes its one random joint
    action (and which), and the per-step keys of the behaviour policy."""
    k_start, k_which, k_explore, k_first, k_steps = jax.random.split(key, 5)
    random_start = jax.random.uniform(k_which) < cfg.random_start
    s0 = jax.tree.map(lambda r, s: jnp.where(random_start, r, s), env.reset_random(k_start), env.reset(k_start))
    k_explore, k_when = jax.random.split(k_explore)
    explore = jax.random.uniform(k_explore) < cfg.explore
    t_explore = jnp.where(explore, jax.random.randint(k_when, (), 0, env.params.horizon), env.params.horizon)
    return s0, explore, t_explore, random_joint_action(env, k_first), jax.random.split(k_steps, env.params.horizon)


def _returns(rew, done, gamma):
    """Discounted returns-to-go of one episode (time-major arrays)."""
    def back(g, x):
        r, d = x
        g = r + gamma * g * (1.0 - d)
        return g, g

    return jax.lax.scan(back, jnp.zeros(()), (rew, done.astype(jnp.float32)), reverse=True)[1]


def make_collect(env, cfg: CollectConfig, with_states: bool = False):
    """A jitted `collect(key, n_episodes)` returning per-episode arrays (n, horizon, ...): features,
    actions, reward, done, valid, return-to-go, success (the env's info["success"], every step from
    the episode's start, kept or not), then the states when `with_states`."""
    policy = behavior_policy(env, cfg.behavior, cfg.eps)
    horizon, scale = env.params.horizon, reward_scale(env)

    def one(key):
        s0, explore, t_explore, first, step_keys = _episode_start(env, cfg, key)

        def body(carry, x):
            s, ended = carry
            k, t = x
            a = jnp.where(t == t_explore, first, policy(k, s))
            s2, r, d, info = env.step(s, a)
            keep = ~ended & ((t >= t_explore) | ~explore)   # before the random action: not Q^mu samples
            out = (env.features(s), a, r * scale, d, keep, ~ended & info["success"]) + ((s,) if with_states else ())
            return (s2, ended | d), out

        _, out = jax.lax.scan(body, (s0, jnp.array(False)), (step_keys, jnp.arange(horizon)))
        feats, acts, rew, done, valid, success = out[:6]
        rew = jnp.where(valid, rew, 0.0)
        return (feats, acts, rew, done, valid, _returns(rew, done, cfg.gamma), success) + tuple(out[6:])

    return jax.jit(lambda key, n: jax.vmap(one)(jax.random.split(key, n)), static_argnums=1)


def make_collect_host(env, cfg: CollectConfig, with_states: bool = False):
    """The same episodes as `make_collect`, one at a time with the physics of `env.step_host`
    (C MuJoCo): on a CPU that is far faster than MJX under vmap for the tabletop tasks. With
    `with_states`, also the states (a pytree of (n, horizon, ...) arrays)."""
    policy = behavior_policy(env, cfg.behavior, cfg.eps)
    act = jax.jit(lambda k, s: (policy(k, s), env.features(s)))
    starts = jax.jit(lambda key, n: jax.vmap(lambda k: _episode_start(env, cfg, k))(jax.random.split(key, n)),
                     static_argnums=1)
    returns = jax.jit(jax.vmap(_returns, in_axes=(0, 0, None)))
    horizon, scale = env.params.horizon, reward_scale(env)

    def run(key, n):
        s0, explore, t_explore, first, step_keys = starts(key, n)
        explore, t_explore, first = jax.device_get((explore, t_explore, first))
        feats = None
        acts = np.zeros((n, horizon, env.n_agents), np.int32)
        rew = np.zeros((n, horizon), np.float32)
        done = np.ones((n, horizon), bool)      # steps after the end: done, masked out (as the scan's)
        valid = np.zeros((n, horizon), bool)
        success = np.zeros((n, horizon), bool)
        states = jax.tree.map(lambda x: np.repeat(np.asarray(x)[:, None], horizon, 1), s0) if with_states else None
        for e in range(n):
            s = jax.tree.map(lambda x: x[e], s0)
            for t in range(horizon):
                if with_states:
                    jax.tree.map(lambda buf, x: buf.__setitem__((e, t), np.asarray(x)), states, s)
                a, f = act(step_keys[e, t], s)
                a = first[e] if t == t_explore[e] else np.asarray(a)
                if feats is None:
                    feats = np.zeros((n, horizon) + f.shape, np.float32)
                feats[e, t], acts[e, t] = f, a
                s, r, d, info = env.step_host(s, a)
                success[e, t] = bool(info["success"])
                valid[e, t] = keep = bool(t >= t_explore[e] or not explore[e])
                rew[e, t] = float(r) * scale if keep else 0.0
                done[e, t] = bool(d)
                if done[e, t]:
                    break
        out = (feats, acts, rew, done, valid, np.asarray(returns(rew, done, cfg.gamma)), success)
        return out + ((states,) if with_states else ())

    return run


def use_host_physics(env) -> bool:
    """Tabletop tasks on a CPU collect with C MuJoCo (measured: MJX under vmap there is ~20 transitions/s)."""
    return host_stepping(env)


def collect(env, key: jax.Array, episodes: int, cfg: CollectConfig = CollectConfig(), task: str | None = None,
            chunk: int = 4096) -> Dataset:
    """Roll out `episodes` episodes (in chunks of at most `chunk`) into a flat Dataset. Each chunk is
    cut to its valid steps as it arrives: the padded (episodes, horizon) arrays of a large collection
    would be several times the dataset's size."""
    run = make_collect_host(env, cfg) if use_host_physics(env) else make_collect(env, cfg)
    parts, solved = [], []
    for start in range(0, episodes, chunk):
        n = min(chunk, episodes - start)
        key, k = jax.random.split(key)
        feats, acts, rew, done, valid, ret, success = jax.device_get(run(k, n))
        m = valid.astype(bool)
        ep = np.broadcast_to(np.arange(start, start + n)[:, None], m.shape)
        parts.append((feats[m].astype(np.float32), acts[m].astype(np.int32), rew[m].astype(np.float32),
                      done[m].astype(bool), ret[m].astype(np.float32), ep[m].astype(np.int32)))
        solved.append(np.asarray(success).any(1))
    feats, acts, rew, done, ret, ep = (np.concatenate([p[i] for p in parts]) for i in range(6))
    meta = dict(task=task or env.name, behavior=cfg.behavior, eps=cfg.eps, random_start=cfg.random_start,
                explore=cfg.explore,
                gamma=cfg.gamma, reward_scale=reward_scale(env), episodes=episodes, steps=len(ret),
                success_rate=float(np.concatenate(solved).mean()))   # the env's own success, within the horizon
    return Dataset(feats, acts, rew, done, ret, ep, meta)

"""Batched episodes of any env under a jittable policy: `lax.scan` over the horizon, `vmap` over episodes.

A policy is ``policy(key, state) -> joint_action``. Steps after an episode's end are still
computed (that is what keeps the scan static) but masked out of every statistic.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

Policy = Callable[[jax.Array, Any], jax.Array]


@struct.dataclass
class EpisodeStats:
    success: jax.Array   # (episodes,) bool
    length: jax.Array    # (episodes,) steps until done (the horizon when never done)
    ret: jax.Array       # (episodes,) undiscounted team return


def random_policy(env) -> Policy:
    """Uniform over each agent's actions."""
    n_actions = [len(env.action_names(a)) for a in range(env.n_agents)]

    def policy(key, state):
        keys = jax.random.split(key, env.n_agents)
        return jnp.stack([jax.random.randint(k, (), 0, n) for k, n in zip(keys, n_actions)])
    return policy


def expert_policy(env) -> Policy:
    return lambda key, state: env.expert(state)


def episodes(env, policy: Policy, key: jax.Array, n: int, start: str = "reset", trajectory: bool = False):
    """Run `n` episodes from `env.reset` (start="reset") or `env.reset_random` ("random").

    Returns EpisodeStats, and with `trajectory=True` also (states, actions) stacked over time.
    """
    reset = {"reset": env.reset, "random": env.reset_random}[start]
    horizon = env.params.horizon

    def one(key):
        k0, k1 = jax.random.split(key)
        s0 = reset(k0)

        def body(carry, k):
            s, done, ok, length, ret = carry
            a = policy(k, s)
            s2, r, d, info = env.step(s, a)
            live = ~done
            carry = (s2, done | d, ok | (live & info["success"]), length + live, ret + jnp.where(live, r, 0.0))
            return carry, ((s, a) if trajectory else None)

        init = (s0, jnp.array(False), jnp.array(False), jnp.array(0), jnp.array(0.0))
        (_, _, ok, length, ret), traj = jax.lax.scan(body, init, jax.random.split(k1, horizon))
        return EpisodeStats(success=ok, length=length, ret=ret), traj

    stats, traj = jax.vmap(one)(jax.random.split(key, n))
    return (stats, traj) if trajectory else stats

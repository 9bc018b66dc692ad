"""Does the critic's advantage have the right sign? Checked against Monte-Carlo estimates.

For held-out states (reached by the behaviour policy from the same start distribution as the
training data, with fresh keys) and random candidate joint actions, the Monte-Carlo advantage
is Q(s, a) - Q(s, w) / gamma with each Q the mean discounted return of `rollouts` episodes that
take that action and then follow the behaviour policy, all with the same batched machinery as
collection. Pairs whose Monte-Carlo advantage is within `tol` of zero have no sign and are left
out (their share is reported). Both branches of a pair use the same rollout keys (common random
numbers), so the exploration noise of the behaviour policy cancels in the difference.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from readjax.critic.collect import (CollectConfig, behavior_policy, make_collect, make_collect_host, reward_scale,
                                   use_host_physics)


def mc_q(env, cfg: CollectConfig, rollouts: int):
    """jit(fn(key, state, joint_action)) -> mean discounted return of taking the action, then mu."""
    policy = behavior_policy(env, cfg.behavior, cfg.eps)
    scale, gamma, horizon = reward_scale(env), cfg.gamma, env.params.horizon

    def one(key, state, action):
        s, r, d, _ = env.step(state, action)

        def body(carry, k):
            s, done, g, disc = carry
            s2, r, d, _ = env.step(s, policy(k, s))
            g = g + jnp.where(done, 0.0, disc * r * scale)
            return (s2, done | d, g, disc * gamma), None

        (_, _, g, _), _ = jax.lax.scan(body, (s, d, r * scale, gamma), jax.random.split(key, horizon))
        return g

    def q(key, state, action):
        return jax.vmap(one, in_axes=(0, None, None))(jax.random.split(key, rollouts), state, action).mean()

    return jax.jit(jax.vmap(q))


def mc_q_host(env, cfg: CollectConfig, rollouts: int):
    """`mc_q` with the physics of `env.step_host`, one rollout at a time (tabletop tasks on a CPU)."""
    policy = jax.jit(behavior_policy(env, cfg.behavior, cfg.eps))
    scale, gamma, horizon = reward_scale(env), cfg.gamma, env.params.horizon

    def q(keys, states, actions):
        out = []
        for i, key in enumerate(keys):
            state = jax.tree.map(lambda x: x[i], states)
            total = 0.0
            for k in jax.random.split(key, rollouts):
                s, r, d, _ = env.step_host(state, actions[i])
                g, disc = float(r) * scale, gamma
                for kt in jax.random.split(k, horizon):
                    if bool(d):
                        break
                    s, r, d, _ = env.step_host(s, policy(kt, s))
                    g, disc = g + disc * float(r) * scale, disc * gamma
                total += g
            out.append(total / rollouts)
        return np.asarray(out, np.float32)

    return q


def held_out_states(env, cfg: CollectConfig, key, n: int):
    """`n` live states visited by the behaviour policy (fresh episodes, random time steps)."""
    make = make_collect_host if use_host_physics(env) else make_collect
    run = make(env, dataclasses.replace(cfg, explore=0.0), with_states=True)
    k_run, k_pick = jax.random.split(key)
    episodes = max(1, n)
    out = run(k_run, episodes)
    valid, states = out[4], out[7]
    valid = np.asarray(valid)
    rng = np.random.default_rng(int(jax.random.randint(k_pick, (), 0, 2 ** 30)))
    t = np.array([rng.choice(np.flatnonzero(v)) for v in valid])
    return jax.tree.map(lambda x: x[np.arange(episodes), t], states)


def sign_agreement(critic, cfg: CollectConfig, key, n_states: int = 512, rollouts: int = 32,
                   tol: float = 0.01) -> dict:
    env = critic.env
    k_states, k_act, k_mc = jax.random.split(key, 3)
    states = held_out_states(env, cfg, k_states, n_states)
    n_actions = jnp.array([len(env.action_names(i)) for i in range(env.n_agents)])
    actions = jnp.floor(jax.random.uniform(k_act, (n_states, env.n_agents)) * n_actions).astype(jnp.int32)
    waits = jnp.broadcast_to(critic.wait, actions.shape)
    q = (mc_q_host if use_host_physics(env) else mc_q)(env, cfg, rollouts)
    q_a = q(jax.random.split(k_mc, n_states), states, actions)
    q_w = q(jax.random.split(k_mc, n_states), states, waits)   # common random numbers: same rollout keys
    mc = np.asarray(q_a - q_w / cfg.gamma)
    pred = np.asarray(jax.jit(jax.vmap(lambda s, a: critic.joint_advantages(s, a[None])[0]))(states, actions))
    signed = np.abs(mc) > tol
    agree = np.sign(pred[signed]) == np.sign(mc[signed])
    return {"sign_agreement": float(agree.mean()) if signed.any() else None,
            "pairs": int(n_states), "pairs_with_sign": int(signed.sum()), "tol": tol, "rollouts": rollouts,
            "mc_advantage_abs_mean": float(np.abs(mc).mean()),
            "critic_vs_mc_correlation": float(np.corrcoef(pred, mc)[0, 1]) if mc.std() > 0 else None}

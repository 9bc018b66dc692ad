"""Differential test: readjax's Overcooked against the reference overcooked_ai, step for step.

For both layouts, under the paper's settings (2 onions, cook time 2) and overcooked_ai's
defaults (3 onions, cook time 20): random action sequences biased towards `interact`, from
the standard start and from `reset_random` states, plus the expert's episodes. After every
joint step the full state and both rewards must agree.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from overcooked_reference import from_reference, reference_mdp, step_reference, to_reference
from readjax.envs.overcooked import core

SETTINGS = {"paper": {}, "overcooked_ai_defaults": dict(onions_per_soup=3, cook_time=20)}
EPISODES, LENGTH = 96, 64  # 6,144 random joint steps per layout and setting
SEED = int(os.environ.get("READJAX_TEST_SEED", "0"))
FIELDS = ("pos", "dir", "held", "objects", "cook_tick", "time")


def _rollout_fn(env):
    """All states along an action sequence, one jitted scan for a batch of episodes."""
    def rollout(state, actions):
        def body(s, a):
            s, _, _, info = env.step(s, a)
            return s, (s, info["sparse_reward"], info["shaped_reward"], env.verify(s, a))
        return jax.lax.scan(body, state, actions)[1]
    return jax.jit(jax.vmap(rollout))


def _compare_episode(env, mdp, start, actions, states, sparse, shaped, where):
    ref = to_reference(env, mdp, start)
    for t, a in enumerate(actions):
        ref, ref_sparse, ref_shaped = step_reference(mdp, ref, a)
        want = from_reference(env, ref)
        for f in FIELDS:
            got = np.asarray(getattr(states, f)[t])
            assert np.array_equal(got, want[f]), f"{where} step {t} action {a}: {f} {got} != reference {want[f]}"
        assert np.allclose(sparse[t], ref_sparse), f"{where} step {t}: sparse {sparse[t]} != {ref_sparse}"
        assert np.allclose(shaped[t], ref_shaped), f"{where} step {t}: shaped {shaped[t]} != {ref_shaped}"


@pytest.mark.slow       # 7-8 s each alone on the 2-core CPU: the full suite only (the expert episodes stay fast)
@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("task", ["overcooked/cramped_room", "overcooked/forced_coordination"])
def test_random_play_matches_reference(task, setting):
    env = readjax.envs.make(task, stop_on_delivery=False, **SETTINGS[setting])
    mdp = reference_mdp(env)
    rng = np.random.default_rng(SEED + len(task) + 10 * len(setting))
    actions = rng.choice(6, size=(EPISODES, LENGTH, env.n_agents), p=[.11, .11, .11, .11, .11, .45])
    keys = jax.random.split(jax.random.key(SEED), EPISODES)
    random_starts = jax.vmap(env.reset_random)(keys)
    standard = jax.tree.map(lambda x: jnp.broadcast_to(x, (EPISODES,) + x.shape), env.reset())
    use_random = jnp.arange(EPISODES) % 4 != 0   # three in four episodes start from random states
    starts = jax.tree.map(lambda r, s: jnp.where(use_random.reshape((-1,) + (1,) * (r.ndim - 1)), r, s),
                          random_starts, standard)
    states, sparse, shaped, violations = _rollout_fn(env)(starts, jnp.asarray(actions))
    states, sparse, shaped = jax.tree.map(np.asarray, (states, sparse, shaped))
    for e in range(EPISODES):
        pick = lambda x: x[e]  # noqa: E731
        _compare_episode(env, mdp, jax.tree.map(pick, starts), actions[e], jax.tree.map(pick, states),
                         sparse[e], shaped[e], f"{task} {setting} episode {e}")

    # The sequences must have exercised the rules being compared.
    assert (sparse > 0).sum() >= 1, "no rewarded delivery happened"
    assert (shaped == core.SOUP_PICKUP_REWARD).sum() >= 1, "no soup pickup happened"
    assert (shaped == core.PLACEMENT_IN_POT_REW).sum() >= 10, "too few ingredients potted / dishes taken"
    assert (np.asarray(violations) == core.COLLISION).sum() >= 1 or task.endswith("forced_coordination")
    held = np.asarray(states.held)
    assert (held == core.DISH).any() and (held == core.ONION).any() and core.is_soup(held).any()


@pytest.mark.parametrize("task", ["overcooked/cramped_room", "overcooked/forced_coordination"])
def test_expert_episode_matches_reference(task):
    env = readjax.envs.make(task)
    mdp = reference_mdp(env)
    state = env.reset()
    ref = to_reference(env, mdp, state)
    expert, step = jax.jit(env.expert), jax.jit(env.step)
    for t in range(env.params.horizon):
        a = np.asarray(expert(state))
        state, reward, done, info = step(state, a)
        ref, ref_sparse, ref_shaped = step_reference(mdp, ref, a)
        want = from_reference(env, ref)
        for f in FIELDS:
            assert np.array_equal(np.asarray(getattr(state, f)), want[f]), f"step {t}: {f}"
        assert np.allclose(info["sparse_reward"], ref_sparse) and np.allclose(info["shaped_reward"], ref_shaped)
        if done:
            break
    assert bool(info["success"]) and ref_sparse.sum() > 0, "the expert's soup was not delivered in the reference"


def test_reference_bridge_roundtrip():
    env = readjax.envs.make("overcooked/cramped_room")
    mdp = reference_mdp(env)
    for k in range(20):
        s = env.reset_random(jax.random.key(k))
        back = from_reference(env, to_reference(env, mdp, s))
        for f in FIELDS:
            assert np.array_equal(np.asarray(getattr(s, f)), back[f]), f

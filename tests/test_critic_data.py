"""A critic is data: the scores are module-level jitted functions of the critic's arrays, so a second
critic of a task compiles nothing, and no compiled program keeps a critic alive."""

import contextlib
import gc
import weakref

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.critic
import readjax.envs
from readjax.critic import model, score, text_encoder

TASK, GAMMA = "overcooked/cramped_room", 0.8
SCORES = (score.joint_advantages, score.local_advantages, score.values, score.first_layer_kernel)


@contextlib.contextmanager
def compiles():
    """JAX's compile events while the block runs (tracing, lowering, XLA compiling: a program found in
    the persistent compilation cache is still traced and lowered), as a list."""
    seen = []

    def listen(event, duration, **_):
        if event.startswith("/jax/core/compile/"):
            seen.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def test_the_compile_counter_sees_a_new_program():
    with compiles() as seen:
        jax.jit(lambda x: x * 3 + 1)(np.float32(2))
    assert "/jax/core/compile/jaxpr_trace_duration" in seen and "/jax/core/compile/jaxpr_to_mlir_module_duration" in seen


def scores(critic, state, cands):
    """Every score the planners and checks ask of a critic, as numpy."""
    return {"joint": np.asarray(critic.joint_advantages(state, cands)),
            "one": critic.joint_advantage(state, cands[0]),
            "first": np.asarray(critic.local_advantages(state, [], cands[:, 0])),
            "second": np.asarray(critic.local_advantages(state, [3], cands[:, 1])),
            "reversed": np.asarray(critic.local_advantages(state, [2], cands[:, 0], order=(1, 0))),
            "values": critic.values(state, cands[0])}


def literal(params, table, features, cands, wait):
    """The same scores from the paper's literal form of the heads (`model.reference_apply`)."""
    n = cands.shape[1]
    masks = model.subset_masks(n)

    def q(actions):                                        # (2**n, B) every head
        f = jnp.broadcast_to(features, (len(actions),) + features.shape)
        return np.asarray(model.reference_apply(params, f, jnp.asarray(actions), jnp.asarray(table), masks))

    joint = q(cands)[-1] - q(np.full((1, n), wait))[-1, 0] / GAMMA
    first = q(np.stack([cands[:, 0], np.zeros(len(cands), int)], 1))
    second = q(np.stack([np.full(len(cands), 3), cands[:, 1]], 1))
    rev = q(np.stack([cands[:, 0], np.full(len(cands), 2)], 1))
    return {"joint": joint, "one": joint[0], "first": first[1] - first[0], "second": second[3] - second[1],
            "reversed": rev[3] - rev[2], "values": q(cands[:1])[:, 0]}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """Two critics of the task with different params, written as train_critic writes them."""
    env = readjax.envs.make(TASK)
    table = text_encoder.action_table(env)
    feature_dim = score.feature_dim(env)
    dirs = []
    for seed in (1, 2):
        params = model.init_params(env.n_agents, feature_dim, table.shape[-1], model.ModelConfig(hidden=32), seed=seed)
        d = tmp_path_factory.mktemp(f"critic{seed}")
        score.save(d, params, table, dict(score.task_config(env), gamma=GAMMA, feature_dim=feature_dim,
                                          model={"hidden": 32, "depth": 1}))
        dirs.append(d)
    return env, dirs


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_a_second_critic_of_a_task_compiles_nothing_and_scores_its_own_params(saved):
    env, (d1, d2) = saved
    state = env.reset(jax.random.key(0))
    cands = np.random.default_rng(0).integers(0, len(env.action_names(0)), (7, env.n_agents)).astype(np.int32)
    first = readjax.critic.load(d1, env)
    got1 = scores(first, state, cands)
    sizes = [f._cache_size() for f in SCORES]
    with compiles() as seen:
        second = readjax.critic.load(d2, env)
        got2 = scores(second, state, cands)
    assert seen == [] and [f._cache_size() for f in SCORES] == sizes
    features = np.asarray(env.features(state))
    for critic, got in ((first, got1), (second, got2)):
        want = literal(critic.params, critic.table, features, cands, env.wait_action)
        for name in want:
            np.testing.assert_allclose(got[name], want[name], rtol=1e-5, atol=1e-5, err_msg=name)
    for name in got1:
        assert not np.allclose(got1[name], got2[name]), name


def test_a_critic_of_a_new_task_object_shares_the_compiled_scores(saved):
    """A critic loaded without a task makes its own task object: that object compiles its features,
    the scores are the ones already compiled."""
    env, (d1, _) = saved
    state = env.reset(jax.random.key(0))
    cands = np.array([[0, 0], [4, 4], [5, 1]], np.int32)
    want = scores(readjax.critic.load(d1, env), state, cands)
    sizes = [f._cache_size() for f in SCORES]
    alone = readjax.critic.load(d1)
    assert alone.env is not env
    got = scores(alone, state, cands)
    assert [f._cache_size() for f in SCORES] == sizes
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])


def test_no_compiled_program_keeps_a_critic_alive(saved):
    env, (d1, _) = saved
    critic = readjax.critic.load(d1, env)
    critic.joint_advantages(env.reset(jax.random.key(0)), [[0, 0]])
    alive = weakref.ref(critic)
    arrays = weakref.ref(critic.arrays.kernel)
    del critic
    gc.collect()
    assert alive() is None and arrays() is None


def test_critic_arrays_are_a_pytree_with_the_static_facts_as_aux_data(saved):
    env, (d1, d2) = saved
    a, b = readjax.critic.load(d1, env).arrays, readjax.critic.load(d2, env).arrays
    assert jax.tree.structure(a) == jax.tree.structure(b)
    assert [x.shape for x in jax.tree.leaves(a)] == [x.shape for x in jax.tree.leaves(b)]
    assert (a.n_agents, a.wait_action, a.gamma) == (env.n_agents, env.wait_action, GAMMA)
    doubled = jax.tree.map(lambda x: 2 * x, a)
    assert isinstance(doubled, score.CriticArrays) and doubled.gamma == a.gamma
    np.testing.assert_array_equal(doubled.table, 2 * a.table)


def test_the_scores_trace_inside_a_callers_jit(saved):
    """The planner's and the checks' programs call the scores inside jits of their own
    (`score.pair_advantages`, a vmapped rollout): the scores must be plain nested jits there, the
    same numbers as called alone (JAX refuses compiler_options on a nested jit)."""
    env, (d1, _) = saved
    critic = readjax.critic.load(d1, env)
    f = jnp.asarray(env.features(env.reset(jax.random.key(0))))
    cands = jnp.array([[0, 0], [4, 4], [5, 1]], jnp.int32)
    a = critic.arrays
    outer = jax.jit(lambda a, f, c: (score.joint_advantages(a, f, c),
                                     score.local_advantages(a, f, c[0, :1], c[:, 1], order=(0, 1)),
                                     score.values(a, f, c[0]), score.pair_advantages(a, jnp.stack([f, f, f]), c)))
    joint, local, values, pairs = outer(a, f, cands)
    np.testing.assert_allclose(joint, score.joint_advantages(a, f, cands), rtol=1e-6)
    np.testing.assert_allclose(local, score.local_advantages(a, f, cands[0, :1], cands[:, 1], order=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(values, score.values(a, f, cands[0]), rtol=1e-6)
    np.testing.assert_allclose(pairs, joint, rtol=1e-5, atol=1e-6)

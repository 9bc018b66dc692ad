"""Every registered task against the task interface (readjax/envs/base.py), one parameterised test
(MuJoCo Playground's pattern): reset, reset_random, expert and step under jit + vmap, WAIT earns
nothing, the expert's action text parses back to its ids, describe and render."""

import dataclasses
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.envs
from readjax.envs.base import (HostSteppedTask, MotionCheckedTask, Task, TaskProfile, checks_motion, missing_members,
                               protocol_members)
from readjax.envs.compiled import host_stepping

BATCH = 2
# The fast tier checks the Overcooked tasks (a tabletop task's MJX programs compile for a minute or
# more on a 2-core CPU: sort/sort1 127 s, sandwich/recipe1 142 s under load); `make test` checks every
# registered task.
FAST = ("overcooked/cramped_room", "overcooked/forced_coordination")
EVERY_TASK = [name if name in FAST else pytest.param(name, marks=pytest.mark.slow) for name in readjax.envs.names()]


def _tree_shapes(tree):
    return jax.tree.map(lambda x: (x.shape, x.dtype), tree)


@pytest.mark.parametrize("name", EVERY_TASK)
def test_task_offers_the_interface(name):
    env = readjax.envs.make(name)
    assert isinstance(env, Task), missing_members(env)
    assert env.name == name and env.profile is readjax.envs.profile(name)
    assert isinstance(env.profile, TaskProfile) and env.profile.family == name.split("/")[0]
    assert dataclasses.is_dataclass(env.params) and env.params.horizon >= 1
    assert len(env.agents) == env.n_agents >= 1
    assert all(0 <= env.wait_action < len(env.action_names(i)) for i in range(env.n_agents))
    assert env.profile.rules.format(agents="A and B", **dataclasses.asdict(env.params))

    keys = jax.random.split(jax.random.key(0), BATCH)
    starts = jax.jit(jax.vmap(env.reset))(keys)
    unusual = jax.jit(jax.vmap(env.reset_random))(keys)
    assert _tree_shapes(starts) == _tree_shapes(unusual)
    expert = jax.jit(jax.vmap(env.expert))(starts)
    assert expert.shape == (BATCH, env.n_agents) and jnp.issubdtype(expert.dtype, jnp.integer)
    waits = jnp.full((BATCH, env.n_agents), env.wait_action, jnp.int32)
    step = jax.jit(jax.vmap(env.step))
    s2, reward, done, info = step(starts, jnp.concatenate([expert[:1], waits[1:]]))
    assert _tree_shapes(s2) == _tree_shapes(starts)
    assert reward.shape == done.shape == info["success"].shape == (BATCH,)
    assert float(reward[1]) == 0.0 and not bool(info["success"][1])        # WAIT earns nothing
    features = jax.jit(jax.vmap(env.features))(s2)
    assert features.ndim == 2 and features.shape[0] == BATCH and bool(jnp.isfinite(features).all())
    violations = jax.jit(jax.vmap(env.verify))(starts, expert)
    assert violations.shape == (BATCH, env.n_agents)

    # The expert's action as an LLM would write it parses back to the same ids, jointly and per agent.
    state = jax.tree.map(lambda x: x[0], starts)
    joint = np.asarray(expert[0])
    text = "\n".join(f"NAME {who} ACTION {env.action_names(i)[int(a)]}" for i, (who, a) in
                     enumerate(zip(env.agents, joint)))
    assert np.asarray(env.parse(text)).tolist() == joint.tolist()
    assert int(env.parse(text.splitlines()[-1], agent=env.n_agents - 1)) == int(joint[-1])
    assert env.violation_text(np.zeros(env.n_agents, np.int32), joint) == []

    text = env.describe(state)
    assert isinstance(text, str) and text.strip()
    assert env.agents[0] in env.describe(state, agent=0)


@pytest.mark.parametrize("name", readjax.envs.names())
def test_task_renders(name):
    env = readjax.envs.make(name)
    try:
        from readjax.envs.rocobench.render import RenderUnavailable
    except ImportError:           # pragma: no cover
        RenderUnavailable = RuntimeError
    state = env.reset(jax.random.key(1))
    try:
        img = env.render(state)
    except RenderUnavailable as e:
        pytest.skip(str(e))
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.std() > 0


@pytest.mark.parametrize("arms", [False, True])
def test_interface_members_are_found_statically(arms):
    """Python 3.12's isinstance on a runtime protocol looks members up with inspect.getattr_static
    (no __getattr__): every member of the interfaces a task implements is found that way, the
    armed wrapper's included, and the checks built on isinstance see what it is."""
    env = readjax.envs.make("sweep/Y1_G1", arms=arms)
    protocols = (Task, HostSteppedTask) + ((MotionCheckedTask,) if arms else ())
    for protocol in protocols:
        for member in protocol_members(protocol):
            inspect.getattr_static(env, member)          # raises AttributeError where it is missing
    assert checks_motion(env) is arms and host_stepping(env)


def test_host_stepped_tasks_are_the_mujoco_ones():
    host = {n for n in readjax.envs.names() if isinstance(readjax.envs.make(n), HostSteppedTask)}
    assert host == {n for n in readjax.envs.names() if not n.startswith("overcooked/")}


def test_an_episode_steps_a_host_simulated_task_on_the_host_on_every_backend(monkeypatch):
    """On a GPU the rollouts of a tabletop task without arms run batched (MJX), its episodes' one
    environment C MuJoCo, as on a CPU; Overcooked has no host simulator and steps jitted."""
    from readjax.envs.compiled import CompiledTask, episode_host_stepping
    sweep, cramped = readjax.envs.make("sweep/Y1_G1"), readjax.envs.make("overcooked/cramped_room")
    monkeypatch.setattr("jax.default_backend", lambda: "gpu")
    assert not host_stepping(sweep) and episode_host_stepping(sweep) and CompiledTask(sweep).host
    assert not episode_host_stepping(cramped) and not CompiledTask(cramped).host
    assert host_stepping(readjax.envs.make("sweep/Y1_G1", arms=True))


def test_registration_needs_a_profile_and_a_task():
    with pytest.raises(TypeError, match="TaskProfile"):
        readjax.envs.register("nofamily/x", lambda: None, None)
    profile = readjax.envs.profile("overcooked/cramped_room")
    with pytest.raises(ValueError, match="family"):
        readjax.envs.register("other/x", lambda: None, profile)
    with pytest.raises(ValueError, match="threshold"):
        dataclasses.replace(profile, threshold=float("nan"))
    readjax.envs.register("overcooked/not_a_task", type("NotATask", (), {"name": "x"}), profile)
    try:
        with pytest.raises(TypeError, match="missing: .*step"):
            readjax.envs.make("overcooked/not_a_task")
    finally:
        readjax.envs._REGISTRY.pop("overcooked/not_a_task")

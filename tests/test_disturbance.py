"""The paper's disturbance test (Table 1, sandwich/recipe3): the runner puts the episode's own
initial state back at step n without a hint (the step counter keeps counting), only RoCo-P is told
in true words, and n = 0 is no reset at all. SIMULATED noisy-oracle LLM; C MuJoCo on the CPU."""

import jax
import numpy as np
import pytest

import readjax.envs
from readjax.planning import episode, methods
from readjax.planning.llm import make as make_llm

TASK = "sandwich/recipe3"
NOTICE = "[Notice]: at step 2 the environment was reset to the state it started the episode in."


class Recording:
    """The backend, recording the messages of every request with the step they were asked at."""

    def __init__(self, llm):
        self.llm, self.asked = llm, []

    def __getattr__(self, name):
        return getattr(self.llm, name)

    def complete(self, messages, output=None, context=None):
        self.asked.append((context.step if context is not None else None, messages))
        return self.llm.complete(messages, output, context)


@pytest.fixture(scope="module")
def env():
    return readjax.envs.make(TASK)


@pytest.fixture(scope="module")
def oracle():
    return make_llm("noisy-oracle:eps=0.3")


def _features(env, state):
    return np.asarray(jax.jit(env.features)(state)).round(6).tolist()


def _moved_seed(env) -> int:
    """A seed whose layout differs from the one the old runner reset to (seed + 1_000_003)."""
    for seed in range(20):
        a = _features(env, env.reset(jax.random.key(seed)))
        b = _features(env, env.reset(jax.random.key(seed + 1_000_003)))
        if a[:-1] != b[:-1]:
            return seed
    pytest.fail("every seed's layout equals its old reset layout: this test would prove nothing")


@pytest.mark.parametrize("method", ["central", "roco-p"])
def test_reset_puts_the_episodes_own_start_back_with_the_clock_running(env, oracle, method):
    seed = _moved_seed(env)
    initial = env.reset(jax.random.key(seed))
    start = _features(env, initial)
    llm = Recording(oracle)
    planner = methods.make(method, env, llm)
    ep = episode.run_episode(env, planner, seed=seed, disturb_at=2, limit=4)
    assert ep["disturb_at"] == 2 and ep["reset_at"] == 2
    assert len(ep["steps"]) >= 3, "the episode ended before the reset"
    after = ep["steps"][2]["features"]
    assert after[:-1] == start[:-1]                                   # the same objects, same places
    assert after[-1] == pytest.approx(2 / env.params.horizon, abs=1e-6)   # time still counting
    # What the planner saw at step 2: the initial layout, labelled "Time step: 2".
    shown = [m["content"] for step, msgs in llm.asked if step == 2 for m in msgs if m["role"] == "user"]
    assert shown and all(f"Time step: 2 of {env.params.horizon}" in text for text in shown)
    assert not any("Time step: 0 " in text.split("[Current State]:")[-1] for text in shown)   # history: its own times
    expected = episode.reset_to_start(initial, 2)
    views = [env.describe(expected, v) for v in (None, *range(env.n_agents))]
    assert all(any(v in text for v in views) for text in shown)
    if method == "roco-p":
        assert planner.notes == [NOTICE] and all(NOTICE in text for text in shown)
    else:
        assert not any("reset" in n.lower() for n in planner.notes)
        assert not any("reset" in text.lower() for text in shown)


def test_the_reset_layout_is_not_another_seeds(env, oracle):
    """Fails on the runner that reset with a new key: on recipe3 the food changed sides."""
    seed = _moved_seed(env)
    start = _features(env, env.reset(jax.random.key(seed)))
    other = _features(env, env.reset(jax.random.key(seed + 1_000_003)))
    ep = episode.run_episode(env, methods.make("central", env, oracle), seed=seed, disturb_at=1, limit=2)
    after = ep["steps"][1]["features"]
    assert after[:-1] == start[:-1] and after[:-1] != other[:-1]


def test_disturb_at_0_is_no_reset_and_no_notice(env, oracle):
    plain = episode.run_episode(env, methods.make("roco-p", env, oracle), seed=0, limit=2)
    planner = methods.make("roco-p", env, oracle)
    ep = episode.run_episode(env, planner, seed=0, disturb_at=0, limit=2)
    assert ep["disturb_at"] == 0 and ep["reset_at"] is None and plain["reset_at"] is None
    assert planner.notes == []
    assert [s["features"] for s in ep["steps"]] == [s["features"] for s in plain["steps"]]
    assert [s["joint_action"] for s in ep["steps"]] == [s["joint_action"] for s in plain["steps"]]

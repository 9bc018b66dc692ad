"""Every jitted function of a task is traced once per task object, however many episodes, planners
and scores use it (JAX's compile log counts the traces)."""

import collections
import contextlib
import logging
import re

import jax
import numpy as np
import pytest

import readjax.envs
from readjax.critic import model, text_encoder
from readjax.critic.score import Critic
from readjax.envs.compiled import compiled
from readjax.planning import episode, methods
from readjax.planning.llm import make as make_llm

TRACED = re.compile(r"^Finished tracing (?:\+ transforming )?(\S+) for ")


@contextlib.contextmanager
def traces():
    """Counts of traced function names while the block runs."""
    counts: collections.Counter = collections.Counter()

    class Handler(logging.Handler):
        def emit(self, record):
            m = TRACED.match(record.getMessage())
            if m:
                counts[m.group(1)] += 1

    logger, handler = logging.getLogger("jax"), Handler(logging.DEBUG)
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    jax.config.update("jax_log_compiles", True)
    try:
        yield counts
    finally:
        jax.config.update("jax_log_compiles", False)
        logger.removeHandler(handler)
        logger.setLevel(old_level)


@pytest.mark.parametrize("task", ["overcooked/cramped_room",
                                  pytest.param("sort/sort1", marks=pytest.mark.slow)])   # 9 s alone on the 2-core CPU
def test_three_episodes_trace_each_function_once(task):
    env = readjax.envs.make(task)          # a fresh task object: nothing traced yet
    table = text_encoder.action_table(env)
    params = model.init_params(env.n_agents, int(env.features(env.reset(jax.random.key(0))).shape[0]),
                               table.shape[-1], model.ModelConfig(hidden=24))
    critic = Critic(env, params, table, 0.8)
    llm = make_llm("noisy-oracle:eps=0.3")
    with traces() as counts:
        for seed in range(3):
            for method in ("read-j", "read-s", "central"):
                episode.run_episode(env, methods.make(method, env, llm, critic), seed, limit=4)
    fns = compiled(env)
    assert counts["features"] == 1 and counts["verify"] == 1 and counts["expert"] == 1, counts
    if fns.host:                           # C MuJoCo steps: the plan and the finish are jitted once
        assert counts["prepare_step"] == 1 and counts["finish_step"] == 1 and counts["step"] == 0, counts
    else:
        assert counts["step"] == 1, counts
    # The scores are shared by every critic of a shape in the process: hidden=24 is this test's own.
    assert counts["joint_advantages"] == 1, counts   # one candidate per call
    assert counts["local_advantages"] == env.n_agents, counts   # once per prefix length


@pytest.mark.slow       # 7 s alone on the 2-core CPU: the full suite only
def test_sign_checks_of_one_task_compile_their_rollouts_once():
    """The checks of a run's K seeds (critics of one task object, one `agreement.Programs`) reuse the
    held-out rollouts, the Monte-Carlo rollouts and the legal-action draw, and the second critic's
    scores compile nothing; a new task object with its own programs gives the same results."""
    from readjax.critic import agreement, collect
    from tiny_mdp import GAMMA, TinyGame
    env, table = TinyGame(), np.random.default_rng(0).normal(size=(2, 4, 8)).astype(np.float32)
    a, b = (Critic(env, model.init_params(2, 3, 8, model.ModelConfig(hidden=16), seed=s), table, GAMMA) for s in (1, 2))
    cfg = collect.CollectConfig(behavior="random", random_start=0.0, explore=0.0, gamma=GAMMA)
    made = agreement.programs(env, cfg)
    with traces() as first:
        agreement.sign_agreement(a, cfg, jax.random.key(3), 16, 4, progress=False, made=made)
    with traces() as second:
        got = agreement.sign_agreement(b, cfg, jax.random.key(3), 16, 4, progress=False, made=made)
    assert first["pair_starts"] == 1 and first["pair_advantages"] == 1, first
    assert sum(second.values()) == 0, second
    fresh = Critic(TinyGame(), b.params, table, GAMMA)
    assert agreement.sign_agreement(fresh, cfg, jax.random.key(3), 16, 4, progress=False) == got


def test_threads_asking_at_once_get_one_compiled_task():
    """`compiled(env)` is kept on the task object; threads that ask for it at the same moment all get
    the one stored there (and so one host lock and one set of traces)."""
    import threading
    env = readjax.envs.make_task("overcooked/cramped_room")
    start, got = threading.Barrier(8), []

    def ask():
        start.wait()
        got.append(compiled(env))

    threads = [threading.Thread(target=ask) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 8 and all(c is got[0] for c in got) and compiled(env) is got[0]
    assert compiled(readjax.envs.make_task("overcooked/cramped_room")) is not got[0]     # per task object

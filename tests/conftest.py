"""Shared fixtures: envs and their jitted functions are built once per session (compiles are
the slow part of this suite)."""

import jax
import pytest

import readjax.envs

TASKS = ("overcooked/cramped_room", "overcooked/forced_coordination")


class Compiled:
    def __init__(self, env):
        self.env = env
        self.step = jax.jit(env.step)
        self.verify = jax.jit(env.verify)
        self.expert = jax.jit(env.expert)
        self.reset_random = jax.jit(env.reset_random)


@pytest.fixture(scope="session", params=TASKS)
def compiled(request):
    return Compiled(readjax.envs.make(request.param))


@pytest.fixture(scope="session")
def cramped():
    return Compiled(readjax.envs.make("overcooked/cramped_room"))

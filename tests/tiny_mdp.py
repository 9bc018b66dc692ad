"""A two-agent matrix game with a state, small enough that Q^mu is known exactly (tests only).

State: a colour k in {0, 1, 2}. Each agent picks 0 (WAIT) or 1..3; the team earns 1 when both
pick k + 1, and k becomes (k + a0 + a1) mod 3, so two WAITs change nothing and earn 0. There is
no time in the state and the discount is 0.5, so the values are stationary and an episode of 24
steps truncates a return by at most 0.5**12 for the steps the tests use.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.envs.base import TaskProfile

GAMMA, HORIZON, USED_STEPS = 0.5, 24, 12


@struct.dataclass
class TinyState:
    k: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class TinyParams:
    horizon: int = HORIZON


class TinyGame:
    name = "tiny/colour_match"
    agents = ("A", "B")
    n_agents = 2
    wait_action = 0
    params = TinyParams()
    profile = TaskProfile(family="tiny", rules="Match the colour, {agents}.", action_help="", threshold=0.0)

    def action_names(self, agent=0):
        return ("wait", "pick red", "pick green", "pick blue")

    def reset(self, key=None):
        k = jnp.zeros((), jnp.int32) if key is None else jax.random.randint(key, (), 0, 3)
        return TinyState(k=k, t=jnp.zeros((), jnp.int32))

    reset_random = reset

    def step(self, s, a):
        a = jnp.asarray(a, jnp.int32)
        reward = jnp.where((a[0] == s.k + 1) & (a[1] == s.k + 1), 1.0, 0.0)
        s2 = TinyState(k=(s.k + a[0] + a[1]) % 3, t=s.t + 1)
        done = s2.t >= HORIZON
        return s2, reward, done, {"success": reward > 0}

    def verify(self, s, a):
        return jnp.zeros((2,), jnp.int32)          # every action runs

    def features(self, s):
        return jax.nn.one_hot(s.k, 3)

    def expert(self, s):
        return jnp.stack([s.k + 1, s.k + 1])


def exact_q(gamma: float = GAMMA) -> np.ndarray:
    """Q^mu[k, a0, a1] under the uniform random behaviour mu, by value iteration."""
    a = np.arange(4)
    q = np.zeros((3, 4, 4))
    for _ in range(200):
        v = q.mean(axis=(1, 2))
        r = ((a[:, None] == np.arange(3)[:, None, None] + 1) & (a[None, :] == np.arange(3)[:, None, None] + 1))
        nxt = (np.arange(3)[:, None, None] + a[:, None] + a[None, :]) % 3
        q = r + gamma * v[nxt]
    return q


EXACT_HIDDEN = 48      # one hidden unit per (k, a0, a1) of the joint head


def exact_params(gamma: float = GAMMA) -> tuple[dict, np.ndarray]:
    """(params, table) of a critic (one hidden layer of EXACT_HIDDEN, 8-d embeddings) whose heads return
    the exact Q^mu of their subset (bit i: agent i fixed, the other agent averaged over mu's uniform
    actions) at every (k, a0, a1): each head has one unit per value of what it reads (k, and the
    actions of its agents), on exactly when the input is that value (relu(sum of its ones - (m - 1))
    is 1 there and at most 0 elsewhere), with that value's Q as its output weight. The table holds
    one-hot embeddings, so each agent's projected table rows are its kernel rows exactly."""
    from readjax.critic import model
    q = exact_q(gamma)
    by_head = {0: q.mean(axis=(1, 2))[:, None, None], 1: q.mean(axis=2)[:, :, None], 2: q.mean(axis=1)[:, None, :],
               3: q}
    state = np.zeros((4, 3, EXACT_HIDDEN), np.float32)
    action = np.zeros((4, 2, 8, EXACT_HIDDEN), np.float32)      # (head, agent, embedding, unit)
    bias, out = np.zeros((4, EXACT_HIDDEN), np.float32), np.zeros((4, EXACT_HIDDEN, 1), np.float32)
    for h, value in by_head.items():
        agents = [i for i in range(2) if h >> i & 1]
        for u, (k, a0, a1) in enumerate(np.ndindex(*value.shape)):
            state[h, k, u] = 1.0
            for i in agents:
                action[h, i, (a0, a1)[i], u] = 1.0
            bias[h, u] = -float(len(agents))
            out[h, u, 0] = value[k, a0, a1]
    head, agent = model.pairs(2)
    params = {"state_kernel": state, "action_kernel": action[head, agent], "bias": bias,
              "out": {"kernel": out, "bias": np.zeros((4, 1), np.float32)}}
    table = np.zeros((2, 4, 8), np.float32)
    table[:, np.arange(4), np.arange(4)] = 1.0
    return params, table

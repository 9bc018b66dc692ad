"""The ReAd critic: one MLP head per agent subset S, all heads in one NNX module under `nnx.vmap`.

Head ``h`` is the subset whose bit ``i`` is set when agent ``i`` is in S: head 0 (the empty set)
is V(s), the last head (every agent) the joint Q(s, a). A head sees the state features and, for
each agent slot, that agent's action embedding when the agent is in S and zeros otherwise (the
paper's n*768+SS input, with 384-d MiniLM embeddings).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    hidden: int = 256   # the paper's one hidden layer of 256
    depth: int = 1


def subset_masks(n_agents: int) -> np.ndarray:
    """(2**n, n) float32: row h marks the agents of subset h (bit i = agent i)."""
    h = np.arange(2 ** n_agents)[:, None]
    return ((h >> np.arange(n_agents)[None, :]) & 1).astype(np.float32)


def subset_index(agents) -> int:
    return int(sum(1 << int(i) for i in agents))


class Head(nnx.Module):
    def __init__(self, din: int, cfg: ModelConfig, rngs: nnx.Rngs):
        sizes = [din] + [cfg.hidden] * cfg.depth
        self.hidden = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:])])
        self.out = nnx.Linear(sizes[-1], 1, rngs=rngs)

    def __call__(self, x):
        for layer in self.hidden:
            x = nnx.relu(layer(x))
        return self.out(x)[..., 0]


def create(n_agents: int, feature_dim: int, embed_dim: int, cfg: ModelConfig, seed: int = 0) -> nnx.Module:
    """All 2**n heads, stacked along a leading axis."""
    din = feature_dim + n_agents * embed_dim

    @nnx.split_rngs(splits=2 ** n_agents)
    @nnx.vmap(in_axes=(0,), out_axes=0)
    def make(rngs):
        return Head(din, cfg, rngs)

    return make(nnx.Rngs(seed))


@nnx.vmap(in_axes=(0, 0), out_axes=0)
def _forward(heads, x):
    return heads(x)


def head_inputs(features, action_emb, masks):
    """(H, B, F + n*d): features plus each agent's embedding masked by each head's subset.

    features (B, F); action_emb (B, n, d); masks (H, n)."""
    masked = action_emb[None] * masks[:, None, :, None]
    b = features.shape[0]
    return jnp.concatenate([jnp.broadcast_to(features[None], (masks.shape[0],) + features.shape),
                            masked.reshape(masks.shape[0], b, -1)], -1)


def apply(graphdef, params, features, action_emb, masks):
    """(H, B) values of every head in `masks`' order; `params` may hold a subset of the heads."""
    heads = nnx.merge(graphdef, params)
    return _forward(heads, head_inputs(features, action_emb, masks))


def embed_actions(table, actions):
    """(B, n, d) embeddings of joint actions (B, n) from the (n, A, d) table."""
    n = table.shape[0]
    return table[jnp.arange(n)[None, :], actions]

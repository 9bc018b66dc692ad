"""The ReAd critic: one MLP head per agent subset S, all heads stacked in one NNX module.

Head ``h`` is the subset whose bit ``i`` is set when agent ``i`` is in S: head 0 (the empty set)
is V(s), the last head (every agent) the joint Q(s, a). A head sees the state features and, for
each agent slot, that agent's action embedding when the agent is in S and zeros otherwise (the
paper's n*768+SS input, with 384-d MiniLM embeddings).

The first layer's kernel over that input is stored in two parts, the rows that read the state
features (``state_kernel``, F x hidden) and those that read each agent's embedding
(``action_kernel``, n x d x hidden), so that `apply` never builds the masked input: it projects
the small action-embedding table once per call instead of every sample (docs/critic.md).
`reference_apply` is the paper's literal form and the tests hold the two equal.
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
    depth: int = 1      # hidden layers

    def __post_init__(self):
        if self.hidden < 1 or self.depth < 1:
            raise ValueError(f"a head needs depth >= 1 and hidden >= 1, got depth={self.depth} hidden={self.hidden}")


def subset_masks(n_agents: int) -> np.ndarray:
    """(2**n, n) float32: row h marks the agents of subset h (bit i = agent i)."""
    h = np.arange(2 ** n_agents)[:, None]
    return ((h >> np.arange(n_agents)[None, :]) & 1).astype(np.float32)


def subset_index(agents) -> int:
    return int(sum(1 << int(i) for i in agents))


class Head(nnx.Module):
    """One subset's MLP. Initialised exactly as nnx.Linear over the full F + n*d input would be."""

    def __init__(self, feature_dim: int, n_agents: int, embed_dim: int, cfg: ModelConfig, rngs: nnx.Rngs):
        kernel = nnx.initializers.lecun_normal()(rngs.params(), (feature_dim + n_agents * embed_dim, cfg.hidden))
        self.state_kernel = nnx.Param(kernel[:feature_dim])
        self.action_kernel = nnx.Param(kernel[feature_dim:].reshape(n_agents, embed_dim, cfg.hidden))
        self.bias = nnx.Param(jnp.zeros((cfg.hidden,)))
        self.hidden = nnx.List([nnx.Linear(cfg.hidden, cfg.hidden, rngs=rngs) for _ in range(cfg.depth - 1)])
        self.out = nnx.Linear(cfg.hidden, 1, rngs=rngs)


def create(n_agents: int, feature_dim: int, embed_dim: int, cfg: ModelConfig, seed: int = 0) -> nnx.Module:
    """All 2**n heads, stacked along a leading axis."""

    @nnx.split_rngs(splits=2 ** n_agents)
    @nnx.vmap(in_axes=(0,), out_axes=0)
    def make(rngs):
        return Head(feature_dim, n_agents, embed_dim, cfg, rngs)

    return make(nnx.Rngs(seed))


def init_params(n_agents: int, feature_dim: int, embed_dim: int, cfg: ModelConfig, seed: int = 0) -> dict:
    """The stacked heads' parameters as a pure dict (what `apply`, training and checkpoints use)."""
    return nnx.to_pure_dict(nnx.state(create(n_agents, feature_dim, embed_dim, cfg, seed)))


def _rest(params, x):
    """Hidden layers after the first, then the scalar output: (H, B, hidden) -> (H, B)."""
    hidden = params.get("hidden", {})      # an empty layer list leaves no entry
    for k in sorted(hidden):
        layer = hidden[k]
        x = jax.nn.relu(jnp.einsum("hbj,hjk->hbk", x, layer["kernel"]) + layer["bias"][:, None])
    out = params["out"]
    return jnp.einsum("hbk,hko->hbo", x, out["kernel"])[..., 0] + out["bias"]


def apply(params, features, actions, table, masks):
    """(H, B) values of every head in `masks`' order; `params` (a pure dict of stacked heads) may hold
    a subset of the heads, matching `masks`' rows.

    features (B, F); actions (B, n) action ids; table (n, A, d) action embeddings. Agent i's part of
    the first layer is row a_i of table_i @ W_i, picked by a one-hot matmul and masked by the head's
    subset: n*A projected rows per call instead of B*n*d inputs per head."""
    h = masks.shape[0]
    tables = jnp.broadcast_to(table[None], (h,) + table.shape)                    # (H, n, A, d)
    proj = jnp.einsum("hnad,hndk->hnak", tables, params["action_kernel"])         # (H, n, A, hidden)
    picks = jax.nn.one_hot(actions, table.shape[1], dtype=proj.dtype)[None] * masks[:, None, :, None]
    x = (jnp.einsum("bf,hfk->hbk", features, params["state_kernel"]) + params["bias"][:, None]
         + jnp.einsum("hbna,hnak->hbk", picks, proj))
    return _rest(params, jax.nn.relu(x))


def reference_apply(params, features, actions, table, masks):
    """The paper's literal form: each head's first layer on [features, masked embeddings]."""
    h, b = masks.shape[0], features.shape[0]
    emb = embed_actions(table, actions)[None] * masks[:, None, :, None]           # (H, B, n, d)
    x = jnp.concatenate([jnp.broadcast_to(features[None], (h,) + features.shape), emb.reshape(h, b, -1)], -1)
    kernel = jnp.concatenate([params["state_kernel"], params["action_kernel"].reshape(h, -1, params["bias"].shape[-1])], 1)
    return _rest(params, jax.nn.relu(jnp.einsum("hbi,hik->hbk", x, kernel) + params["bias"][:, None]))


def embed_actions(table, actions):
    """(B, n, d) embeddings of joint actions (B, n) from the (n, A, d) table."""
    n = table.shape[0]
    return table[jnp.arange(n)[None, :], actions]

"""The ReAd critic: one MLP head per agent subset S, all heads stacked in one NNX module.

Head ``h`` is the subset whose bit ``i`` is set when agent ``i`` is in S: head 0 (the empty set)
is V(s), the last head (every agent) the joint Q(s, a). A head sees the state features and, for
each agent slot, that agent's action embedding when the agent is in S and zeros otherwise (the
paper's n*768+SS input, with 384-d MiniLM embeddings).

The first layer's kernel over that input is stored in two parts, the rows that read the state
features (``state_kernel``, F x hidden per head) and those that read an agent's embedding
(``action_kernel``, d x hidden) for each (head, agent in that head's subset) pair only: the
rows of agents outside S always multiply zeros, so they never change an output and are not
stored, trained or checkpointed (half of the first layer: n * 2**(n-1) pairs instead of n * 2**n).
`apply` never builds the masked input: it projects the small action-embedding table once per
call instead of every sample, and runs all heads' first layers as one matmul (docs/critic.md).
`reference_apply` is the paper's literal form and the tests hold the two equal.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx


# XLA options of every program that runs the critic's network (training, the held-out and ranking
# measures): deterministic GPU kernels. XLA's GPU autotuner otherwise picks kernels by
# timing, so two cold runs (empty compilation caches) of one training on one dataset gave different
# parameters (one H100, 1e5 steps: largest difference 2.35, ranking accuracy 0.798 against 0.867);
# with this option they are equal bit for bit (three cold runs of the paper's schedule too). It
# costs training speed there: 19,704-21,459 steps/s against 24,510-25,773 in earlier calls
# (benchmarks/critic_repeat.sh; docs/critic.md, "Reproducible on a GPU"). READJAX_DETERMINISTIC=0
# turns it off. A CPU ignores it.
COMPILER_OPTIONS = {} if os.environ.get("READJAX_DETERMINISTIC") == "0" else {"xla_gpu_deterministic_ops": True}
jit = functools.partial(jax.jit, compiler_options=COMPILER_OPTIONS)    # jax.jit with COMPILER_OPTIONS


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


def pairs(n_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """(head, agent) of every stored action kernel: each head's own agents, heads in order."""
    masks = subset_masks(n_agents)
    head, agent = np.nonzero(masks)
    return head.astype(np.int32), agent.astype(np.int32)


def init_params(n_agents: int, feature_dim: int, embed_dim: int, cfg: ModelConfig, seed: int = 0) -> dict:
    """The stacked heads' parameters as a pure dict (what `apply`, training and checkpoints use),
    with ``action_kernel`` (P, d, hidden) kept for the `pairs` only."""
    params = nnx.to_pure_dict(nnx.state(create(n_agents, feature_dim, embed_dim, cfg, seed)))
    head, agent = pairs(n_agents)
    params["action_kernel"] = params["action_kernel"][head, agent]
    return params


def _rest(params, x):
    """Hidden layers after the first, then the scalar output: (H, B, hidden) -> (H, B)."""
    hidden = params.get("hidden", {})      # an empty layer list leaves no entry
    for k in sorted(hidden):
        layer = hidden[k]
        x = jax.nn.relu(jnp.einsum("hbj,hjk->hbk", x, layer["kernel"]) + layer["bias"][:, None])
    out = params["out"]
    return jnp.einsum("hbk,hko->hbo", x, out["kernel"])[..., 0] + out["bias"]


def select(params, heads) -> dict:
    """The parameters of some heads (a static tuple of head ids, in that order), for `apply`."""
    heads = np.asarray(heads, np.int32)
    n_agents = int(np.log2(params["state_kernel"].shape[0]))
    ph, _ = pairs(n_agents)
    keep = np.concatenate([np.flatnonzero(ph == h) for h in heads]).astype(np.int32)
    out = jax.tree.map(lambda x: x[heads], {k: v for k, v in params.items() if k != "action_kernel"})
    out["action_kernel"] = params["action_kernel"][keep]
    return out


def apply(params, features, actions, table, masks):
    """(H, B) values of the heads whose subsets are `masks`' rows (all heads, or `select`ed ones).

    features (B, F); actions (B, n) action ids; table (n, A, d) action embeddings. The first layer
    of every head is one matmul: [features, one-hot actions] (B, F + n*A) times a (F + n*A, H*hidden)
    kernel assembled from the state kernels and each pair's projected table rows table_i @ W_pair
    (zeros where agent i is not in the head's subset): P*A projected rows per call instead of
    B*n*d inputs per head, and one GEMM instead of one per head (docs/critic.md)."""
    return heads_forward(params, first_layer_kernel(params, table, masks), first_layer_input(features, actions, table))


def heads_forward(params, kernel, x):
    """(H, B) values from the first-layer input x (B, F + n*A) and `first_layer_kernel` (F + n*A, H*hidden)
    of the same heads; a scorer whose parameters do not change computes that kernel once."""
    h, k = params["bias"].shape
    hid = jax.nn.relu(x @ kernel + params["bias"].reshape(-1)).reshape(-1, h, k)      # (B, H, hidden)
    if params.get("hidden"):
        return _rest(params, jnp.transpose(hid, (1, 0, 2)))
    out = params["out"]
    return jnp.einsum("bhk,hk->hb", hid, out["kernel"][..., 0]) + out["bias"]


def first_layer_input(features, actions, table):
    """(B, F + n*A): the state features, then each agent's one-hot action."""
    n, a = table.shape[:2]
    return jnp.concatenate([features, jax.nn.one_hot(actions, a, dtype=features.dtype).reshape(-1, n * a)], 1)


def first_layer_kernel(params, table, masks):
    """(F + n*A, H*hidden): rows of the state features, then of each agent's one-hot action;
    column block h is head h's first layer (an agent outside the subset reads zeros)."""
    head, agent = _pair_index(masks)
    h, (n, a, _), k = masks.shape[0], table.shape, params["bias"].shape[-1]
    proj = jnp.einsum("pad,pdk->pak", table[jnp.asarray(agent)], params["action_kernel"])   # (P, A, hidden)
    pair = {(int(hh), int(i)): p for p, (hh, i) in enumerate(zip(head, agent))}
    zeros = jnp.zeros((a, k), proj.dtype)
    rows = jnp.stack([jnp.stack([proj[pair[hh, i]] if (hh, i) in pair else zeros for hh in range(h)], 1)
                      for i in range(n)])                                                   # (n, A, H, hidden)
    state = jnp.transpose(params["state_kernel"], (1, 0, 2)).reshape(-1, h * k)
    return jnp.concatenate([state, rows.reshape(n * a, h * k)], 0)


def _pair_index(masks):
    """(row in masks, agent) of the stored pairs of the heads in `masks`, which must be concrete
    (numpy, or a jax array made outside the jitted function): the pairs fix the shapes."""
    m = np.asarray(masks) > 0
    head, agent = np.nonzero(m)
    return head.astype(np.int32), agent.astype(np.int32)


def reference_apply(params, features, actions, table, masks):
    """The paper's literal form: each head's first layer on [features, masked embeddings]."""
    h, b = masks.shape[0], features.shape[0]
    n, d, hidden = table.shape[0], table.shape[-1], params["bias"].shape[-1]
    head, agent = _pair_index(masks)
    dense = jnp.zeros((h, n, d, hidden)).at[head, agent].set(params["action_kernel"])
    emb = embed_actions(table, actions)[None] * masks[:, None, :, None]           # (H, B, n, d)
    x = jnp.concatenate([jnp.broadcast_to(features[None], (h,) + features.shape), emb.reshape(h, b, -1)], -1)
    kernel = jnp.concatenate([params["state_kernel"], dense.reshape(h, -1, hidden)], 1)
    return _rest(params, jax.nn.relu(jnp.einsum("hbi,hik->hbk", x, kernel) + params["bias"][:, None]))


def embed_actions(table, actions):
    """(B, n, d) embeddings of joint actions (B, n) from the (n, A, d) table."""
    n = table.shape[0]
    return table[jnp.arange(n)[None, :], actions]

"""All heads' forward and backward for one batch in a single Pallas (Triton) kernel, for GPUs.

A training step of the critic is a chain of ~20 tiny kernels, each ~2 us, whatever its size
(docs/benchmarks.md). One program per head computes, from the batch input x = [features, one-hot
actions] and the one-GEMM first-layer kernel (`model.first_layer_kernel`): the hidden layer, the
prediction, the squared error against the returns, and the gradients of the head's loss with
respect to its first-layer kernel columns, bias, output weights and output bias. The chain rule
back to `state_kernel` / `action_kernel` stays in XLA (`jax.vjp` of the kernel assembly).

Only one hidden layer (the paper's head) and power-of-two batch / hidden sizes >= 16; `supported`
says when. `interpret=True` runs the same kernel on the CPU (the tests hold it to `jax.grad`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

_STATS = 16   # per-head scalars (loss, d out-bias) travel in a padded row: blocks are powers of two


def _pow2(n: int) -> bool:
    return n >= 16 and n & (n - 1) == 0


def padded(n: int) -> int:
    """The input width rounded up to the power of two the kernel's blocks need."""
    return max(16, 1 << (int(n) - 1).bit_length())


def supported(params, batch: int) -> bool:
    return not params.get("hidden") and _pow2(batch) and _pow2(int(params["bias"].shape[-1]))


def _kernel(x_ref, k_ref, b_ref, wo_ref, bo_ref, y_ref, dk_ref, db_ref, dwo_ref, stats_ref, *, dot):
    x, y = x_ref[...], y_ref[...]                                    # (B, D), (B,)
    pre = dot(x, k_ref[...]) + b_ref[...][None, :]                    # (B, hidden)
    hid = jnp.maximum(pre, 0.0)
    wo = wo_ref[...]
    err = jnp.sum(hid * wo[None, :], axis=1) + jnp.sum(bo_ref[...]) - y
    inv_b = 1.0 / x.shape[0]
    dpred = 2.0 * inv_b * err                                         # d mean(err^2) / d pred
    dpre = jnp.where(pre > 0.0, dpred[:, None] * wo[None, :], 0.0)
    dk_ref[...] = dot(x, dpre, trans_a=True)                          # (D, hidden)
    db_ref[...] = jnp.sum(dpre, axis=0)
    dwo_ref[...] = jnp.sum(hid * dpred[:, None], axis=0)
    lane = jax.lax.broadcasted_iota(jnp.int32, (_STATS,), 0)
    stats_ref[...] = jnp.where(lane == 0, inv_b * jnp.sum(err * err), jnp.where(lane == 1, jnp.sum(dpred), 0.0))


@functools.partial(jax.jit, static_argnames=("interpret",))
def heads_loss_grads(x, kernel, bias, out_kernel, out_bias, y, interpret: bool = False):
    """Per-head MSE (H,) and its gradients for the first layer kernel (D, H*hidden), bias (H, hidden),
    output kernel (H, hidden, 1) and output bias (H, 1). x (B, D) with D = `padded` width (pad x with
    zero columns and the kernel with zero rows)."""
    b, d = x.shape
    h, k = bias.shape
    bo = jnp.zeros((h, _STATS), x.dtype).at[:, 0].set(out_bias.reshape(h))
    if interpret:
        def dot(a, c, trans_a=False):
            return jnp.dot(a.T if trans_a else a, c, preferred_element_type=jnp.float32)
        kw = {}
    else:
        from jax.experimental.pallas import triton as plt
        dot, kw = plt.dot, dict(compiler_params=plt.CompilerParams(num_warps=8, num_stages=1))
    row = lambda i: (i, 0)            # noqa: E731  (block i of an (H, ...) array)
    col = lambda i: (0, i)            # noqa: E731  (column block i of a (D, H*hidden) array)
    dk, db, dwo, stats = pl.pallas_call(
        functools.partial(_kernel, dot=dot),
        grid=(h,),
        in_specs=[pl.BlockSpec((b, d), lambda i: (0, 0)), pl.BlockSpec((d, k), col),
                  pl.BlockSpec((None, k), row), pl.BlockSpec((None, k), row),
                  pl.BlockSpec((None, _STATS), row), pl.BlockSpec((b,), lambda i: (0,))],
        out_specs=[pl.BlockSpec((d, k), col), pl.BlockSpec((None, k), row),
                   pl.BlockSpec((None, k), row), pl.BlockSpec((None, _STATS), row)],
        out_shape=[jax.ShapeDtypeStruct((d, h * k), x.dtype), jax.ShapeDtypeStruct((h, k), x.dtype),
                   jax.ShapeDtypeStruct((h, k), x.dtype), jax.ShapeDtypeStruct((h, _STATS), x.dtype)],
        interpret=interpret, name="critic_heads_fwd_bwd", **kw,
    )(x, kernel, bias, out_kernel[..., 0], bo, y)
    return stats[:, 0], (dk, db, dwo.reshape(out_kernel.shape), stats[:, 1].reshape(out_bias.shape))


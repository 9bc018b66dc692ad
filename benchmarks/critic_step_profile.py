"""Where one critic training step's time goes on a GPU, and what shortens it.

Times readjax's training chunk (the `critic_train.py` setup: 3 agents, 8 heads, input 3*384+64,
hidden 256, batch 32, Adam) in variants that change how the step is computed but not what it
computes, then traces a short chunk of the default and of the fastest variant with the JAX
profiler and prints each one's GPU kernels (count and microseconds per training step).

A variant is "default" (readjax.critic.train as configured for the backend) or parts joined by "+":
  input-per-step each batch's [features, one-hot actions] built inside the step (readjax before the
                 rows were built once per dataset)
  per-head       the first layer as one matmul per head (readjax's forward before the one-GEMM layer)
  fused-grad     (with per-head) the action kernels' gradient written as an elementwise sum over the
                 few actions (custom VJP), which XLA can fuse into Adam's update
  flat-params    parameters kept as one flat vector while training (Adam over one leaf); the forward
                 reads them through static slices
  flat-adam      Adam on one flattened vector (optax.flatten; readjax's GPU default before)
  fused          loss and gradients from the one-kernel Pallas forward + backward (fused_heads)
  sgd            plain SGD instead of Adam: the floor that the forward and backward alone set
docs/benchmarks.md has what each measured.

Usage: python3 benchmarks/critic_step_profile.py [--steps 20000] [--trace-steps 200] [--rows N] [--out DIR]
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import glob
import gzip
import json
import sys

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from critic_train import (  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
    BATCH, EMBED, FEATURES, HIDDEN, N_AGENTS, ROWS, _per_head_apply, chunk_with_forward, random_data, time_chunks)
from readjax.critic import model
from readjax.critic import train
from readjax.config import guard, parse

PARTS = ("input-per-step", "per-head", "fused-grad", "flat-params", "flat-adam", "fused", "sgd")


def build(variant: str, steps_total: int = 900_000, rows: int = ROWS):
    """(run, state) for a variant; run(state, steps) -> (state, losses)."""
    parts = set(variant.split("+")) - {"default"}
    unknown = parts - set(PARTS)
    if unknown:
        raise SystemExit(f"unknown variant part(s) {sorted(unknown)}; choose from {', '.join(PARTS)}")
    data, table = random_data(rows)
    cfg = train.TrainConfig(batch=BATCH, steps=steps_total)
    tx, state = train.init(N_AGENTS, FEATURES, EMBED, model.ModelConfig(hidden=HIDDEN), cfg)
    apply = model.apply if "input-per-step" in parts else None
    if "per-head" in parts:
        apply = functools.partial(_per_head_apply, project=_project) if "fused-grad" in parts else _per_head_apply
    lr = optax.cosine_decay_schedule(cfg.lr, cfg.steps)
    if "sgd" in parts:
        tx = optax.sgd(lr)
        state = state.replace(opt_state=tx.init(state.params))
    if "flat-params" in parts:
        flat, unravel = ravel_pytree(state.params)
        inner = apply or model.apply
        apply = lambda p, f, a, t, m: inner(unravel(p), f, a, t, m)     # noqa: E731
        tx = optax.adam(lr)
        state = state.replace(params=flat, opt_state=tx.init(flat))
    elif "flat-adam" in parts:
        tx = optax.flatten(optax.adam(lr))
        state = state.replace(opt_state=tx.init(state.params))
    masks = model.subset_masks(N_AGENTS)
    if apply is None:
        return train.make_train_chunk(tx, masks, table, data, cfg, fused="fused" in parts,
                                      interpret="fused" in parts and not train.on_gpu()), state
    if "fused" in parts:
        raise ValueError("the fused kernel computes readjax's own forward; it combines with no other forward")
    return chunk_with_forward(tx, masks, table, data, cfg, apply), state


@jax.custom_vjp
def _project(tables, kernels):
    return jnp.einsum("pad,pdk->pak", tables, kernels)


def _project_fwd(tables, kernels):
    return _project(tables, kernels), (tables, kernels)


def _project_bwd(res, g):
    tables, kernels = res
    # dW[p] = sum_a tables[p, a]^T g[p, a]: a handful of outer products, elementwise for XLA.
    dw = sum(tables[:, a, :, None] * g[:, a, None, :] for a in range(tables.shape[1]))
    return jnp.einsum("pak,pdk->pad", g, kernels), dw


_project.defvjp(_project_fwd, _project_bwd)


def check_fused() -> str:
    """Largest relative error of the fused kernel's loss and gradients against jax.grad of `apply` on
    one batch of the benchmark's shape (compiled for this backend, interpret mode on a CPU)."""
    data, table = random_data()
    params = model.init_params(N_AGENTS, FEATURES, EMBED, model.ModelConfig(hidden=HIDDEN), seed=0)
    f, a, y = (data[k][:BATCH] for k in ("features", "actions", "ret"))
    masks = model.subset_masks(N_AGENTS)

    def loss(p):
        per_head = jnp.mean((model.apply(p, f, a, table, masks) - y[None]) ** 2, axis=1)
        return per_head.sum(), per_head

    (_, want_loss), want = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
    x = model.first_layer_input(f, a, table)
    got_loss, got = jax.jit(lambda p: train.fused_loss_grads(p, x, y, table, masks, interpret=not train.on_gpu()))(params)
    rel = lambda g, w: float(jnp.max(jnp.abs(g - w)) / (jnp.max(jnp.abs(w)) + 1e-12))   # noqa: E731
    errs = [rel(g, w) for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want))]
    return f"loss rel err {rel(got_loss, want_loss):.2e}, gradient rel err max {max(errs):.2e} over {len(errs)} leaves"


def kernel_table(run, state, steps: int, logdir: str, top: int = 25):
    """GPU kernels of `steps` training steps from a profiler trace: name -> (count, us) per step."""
    state, loss = run(state, steps)      # same shape as traced: compiled already
    jax.block_until_ready(loss)
    with jax.profiler.trace(logdir, create_perfetto_trace=True):
        state, loss = run(state, steps)
        jax.block_until_ready(loss)
    files = sorted(glob.glob(f"{logdir}/**/*perfetto_trace.json.gz", recursive=True))
    if not files:
        return None
    with gzip.open(files[-1]) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    pids = {e["pid"]: e.get("args", {}).get("name", "") for e in events if e.get("ph") == "M"
            and e.get("name") == "process_name"}
    gpu = {p for p, n in pids.items() if "/device:GPU" in n}
    agg = collections.defaultdict(lambda: [0, 0.0])
    for e in events:
        if e.get("ph") == "X" and e.get("pid") in gpu:
            a = agg[e["name"]]
            a[0] += 1
            a[1] += e.get("dur", 0.0)
    rows = sorted(agg.items(), key=lambda kv: -kv[1][1])
    total = sum(v[1] for _, v in rows)
    return [(n[:90], c / steps, us / steps) for n, (c, us) in rows[:top]], total / steps, \
        sum(v[0] for _, v in rows) / steps


@dataclasses.dataclass(frozen=True)
class Config:
    """Critic training step profile."""
    steps: int = 20000              # timed training steps per rep
    reps: int = 3                   # timed calls per variant (median)
    trace_steps: int = 320          # GPU: steps in the perfetto trace of the kernel table (0: no trace)
    variants: str = "default,fused,flat-adam,per-head,sgd"   # comma-separated step variants (a+b combines them)
    out: str = "/tmp/critic_profile"   # where the traces go
    rows: int = ROWS                # dataset rows (compile time grew with them when the data was a closed-over constant)


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0])
    print(f"JAX {jax.__version__} on {jax.devices()[0].device_kind}", flush=True)
    results = {}
    if any("fused" in v.split("+") for v in args.variants.split(",")):
        try:
            print(f"fused kernel vs jax.grad (batch {BATCH}, hidden {HIDDEN}): {check_fused()}", flush=True)
        except Exception as e:
            print(f"fused kernel check failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
    for v in args.variants.split(","):
        try:
            run, state = build(v, rows=args.rows)
            sps, c, state, loss = time_chunks(run, state, args.steps, args.reps)
        except Exception as e:     # a Pallas / Triton lowering failure must not lose the other rows
            print(f"| {v} | failed: {type(e).__name__}: {str(e)[:300]} |", flush=True)
            continue
        results[v] = (sps, run, state)
        print(f"| {v} | {sps:,.0f} steps/s | {1e6 / sps:.1f} us/step | compile {c:.1f} s | loss {loss:.4f} |",
              flush=True)
    best = max((k for k in results if "sgd" not in k), key=lambda k: results[k][0])
    for v in dict.fromkeys(["default", best]):
        if v not in results or jax.default_backend() != "gpu" or args.trace_steps < 1:
            continue
        _, run, state = results[v]
        out = kernel_table(run, state, args.trace_steps, f"{args.out}/{v}")
        if out is None:
            print(f"{v}: no perfetto trace written", flush=True)
            continue
        rows, us, count = out
        print(f"\n### {v}: {count:.1f} GPU kernels, {us:.1f} us of kernel time per step")
        print("| kernel | per step | us per step |\n|---|---|---|")
        for name, c, t in rows:
            print(f"| `{name}` | {c:.2f} | {t:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

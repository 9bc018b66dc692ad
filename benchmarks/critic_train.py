"""Critic training steps per second with all heads: readjax (JAX) against two PyTorch versions of
the same critic, in one run; plus data-collection transitions per second.

The critic: a 3-agent task (8 subset heads), input 3*384 + 64 state features, one hidden layer of
256, batch 32, Adam lr 1e-3, MSE to a return; random data resident on the device.
  jax           readjax.critic.train.make_train_chunk: all heads stacked, the factorised first
                layer of all heads as one matmul (readjax.critic.model.apply), one jitted step,
                `chunk` steps per call under lax.scan (--variants times the alternatives)
  torch-loop    how the paper's code would be written: one nn.Module + Adam per head, Python
                loop over steps and heads
  torch-stacked the strongest PyTorch version: heads stacked into batched matmuls, one Adam
                (fused / capturable); on CUDA the whole step is captured in a CUDA graph

Usage: python benchmarks/critic_train.py [--jax-steps 20000] [--torch-steps 300] [--variants]
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from readjax.config import guard, parse

N_AGENTS, EMBED, FEATURES, HIDDEN, BATCH, ROWS, ACTIONS = 3, 384, 64, 256, 32, 65536, 10


def random_data(rows: int = ROWS):
    """(data dict of `rows` random training rows, (n, A, d) action-embedding table) on the device."""
    rng = np.random.default_rng(0)
    data = {"features": jnp.asarray(rng.normal(size=(rows, FEATURES)), jnp.float32),
            "actions": jnp.asarray(rng.integers(0, ACTIONS, size=(rows, N_AGENTS)), jnp.int32),
            "ret": jnp.asarray(rng.normal(size=rows), jnp.float32)}
    return data, jnp.asarray(rng.normal(size=(N_AGENTS, ACTIONS, EMBED)), jnp.float32)


def chunk_with_forward(tx, masks, table, data, cfg, apply):
    """readjax's training chunk (`train.scan_chunk`, one lax.scan of Adam steps) with `apply`
    (params, features, actions, table, masks) -> (H, B) as the forward, autodiffed, on the data's
    columns gathered per step (readjax builds each row's first-layer input once instead)."""
    from readjax.critic import train

    def batch(d, idx):
        return (d["features"][idx], d["actions"][idx]), d["ret"][idx]

    def forward(params, x):
        return apply(params, *x, table, masks)

    loss_grads = train.make_loss_grads(forward, table, masks, cfg.batch)
    return train.scan_chunk(tx, loss_grads, batch, dict(data), data["ret"].shape[0], cfg)


def _per_head_apply(params, features, actions, table, masks, project=None):
    """The factorised forward with one first-layer matmul per head (readjax's `apply` before the
    one-GEMM first layer): the `per_head` variant. `project(tables, kernels)` replaces the table
    projection (critic_step_profile's custom-VJP variant)."""
    from readjax.critic import model
    head, agent = (jnp.asarray(x) for x in model._pair_index(masks))
    proj = (project or (lambda t, w: jnp.einsum("pad,pdk->pak", t, w)))(table[agent], params["action_kernel"])
    picks = jax.nn.one_hot(actions[:, agent], table.shape[1], dtype=proj.dtype)    # (B, P, A)
    seg = jax.nn.one_hot(head, masks.shape[0], dtype=proj.dtype)                  # (P, H)
    x = (jnp.einsum("bf,hfk->hbk", features, params["state_kernel"]) + params["bias"][:, None]
         + jnp.einsum("ph,bpa,pak->hbk", seg, picks, proj))
    return model._rest(params, jax.nn.relu(x))


def _all_slots_apply(params, features, actions, table, masks):
    """The per-head forward with a kernel for every (head, agent) slot, used or not (readjax's
    layout before it kept only each head's own agents): the `all_slots` variant."""
    from readjax.critic import model
    h = masks.shape[0]
    tables = jnp.broadcast_to(table[None], (h,) + table.shape)
    proj = jnp.einsum("hnad,hndk->hnak", tables, params["action_kernel"])
    picks = jax.nn.one_hot(actions, table.shape[1], dtype=proj.dtype)[None] * masks[:, None, :, None]
    x = (jnp.einsum("bf,hfk->hbk", features, params["state_kernel"]) + params["bias"][:, None]
         + jnp.einsum("hbna,hnak->hbk", picks, proj))
    return model._rest(params, jax.nn.relu(x))


def jax_steps_per_second(steps: int, reps: int = 3, unroll: int | None = None, dense: bool = False,
                         flat_adam: bool = False, all_slots: bool = False, per_head: bool = False,
                         fused: bool = False, input_per_step: bool = False) -> tuple[float, float]:
    """readjax's training chunk; `dense` swaps in the paper's literal masked-concatenation forward,
    `per_head` the factorised forward with one first-layer matmul per head, `all_slots` that with a
    first-layer kernel for every (head, agent) slot (as before the pairs); `flat_adam` runs Adam on
    one flattened parameter vector (optax.flatten); `unroll` overrides the per-backend scan unroll;
    `fused` takes the loss and gradients from the one-kernel Pallas forward + backward (GPU);
    `input_per_step` builds each batch's [features, one-hot actions] input inside the step (readjax
    before the rows were built once per dataset)."""
    import optax
    from readjax.critic import model
    from readjax.critic import train

    data, table = random_data()
    cfg = train.TrainConfig(batch=BATCH)
    if unroll is not None:
        cfg = dataclasses.replace(cfg, unroll=unroll)
    tx, state = train.init(N_AGENTS, FEATURES, EMBED, model.ModelConfig(hidden=HIDDEN), cfg)
    apply = model.reference_apply if dense else _per_head_apply if per_head else model.apply if input_per_step else None
    if all_slots:
        head, agent = model.pairs(N_AGENTS)
        full = jnp.zeros((2 ** N_AGENTS, N_AGENTS, EMBED, HIDDEN)).at[head, agent].set(state.params["action_kernel"])
        params = {**state.params, "action_kernel": full}
        state = state.replace(params=params, opt_state=tx.init(params))
        apply = _all_slots_apply
    if flat_adam:
        tx = optax.flatten(optax.adam(optax.cosine_decay_schedule(cfg.lr, cfg.steps)))
        state = state.replace(opt_state=tx.init(state.params))
    masks = model.subset_masks(N_AGENTS)
    run = (train.make_train_chunk(tx, masks, table, data, cfg, fused=fused) if apply is None
           else chunk_with_forward(tx, masks, table, data, cfg, apply))
    sps, compile_s, _, _ = time_chunks(run, state, steps, reps)
    return sps, compile_s


def time_chunks(run, state, steps: int, reps: int):
    """(steps/s of the median of `reps` calls, compile s, final state, mean loss of the last 100 steps)."""
    t0 = time.perf_counter()
    state, loss = run(state, steps)
    jax.block_until_ready(loss)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state, loss = run(state, steps)
        jax.block_until_ready(loss)
        times.append(time.perf_counter() - t0)
    return steps / statistics.median(times), compile_s, state, float(jnp.mean(loss[-100:]))


def _torch_data(torch, device):
    g = torch.Generator(device="cpu").manual_seed(0)
    x = torch.randn(ROWS, FEATURES + N_AGENTS * EMBED, generator=g).to(device)
    y = torch.randn(ROWS, generator=g).to(device)
    masks = torch.tensor([[(h >> i) & 1 for i in range(N_AGENTS)] for h in range(2 ** N_AGENTS)],
                         dtype=torch.float32, device=device)
    # Per-head input mask over the action part (features always visible).
    col = torch.ones(2 ** N_AGENTS, FEATURES + N_AGENTS * EMBED, device=device)
    col[:, FEATURES:] = masks.repeat_interleave(EMBED, dim=1)
    return x, y, col


def torch_loop_steps_per_second(steps: int, device: str) -> float:
    import torch
    x, y, col = _torch_data(torch, device)
    heads = [torch.nn.Sequential(torch.nn.Linear(x.shape[1], HIDDEN), torch.nn.ReLU(),
                                 torch.nn.Linear(HIDDEN, 1)).to(device) for _ in range(2 ** N_AGENTS)]
    opts = [torch.optim.Adam(h.parameters(), lr=1e-3) for h in heads]

    def step():
        idx = torch.randint(0, ROWS, (BATCH,), device=device)
        xb, yb = x[idx], y[idx]
        for h, (head, opt) in enumerate(zip(heads, opts)):
            opt.zero_grad(set_to_none=True)
            loss = ((head(xb * col[h]).squeeze(-1) - yb) ** 2).mean()
            loss.backward()
            opt.step()

    for _ in range(10):
        step()
    _sync(torch, device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    _sync(torch, device)
    return steps / (time.perf_counter() - t0)


def torch_stacked_steps_per_second(steps: int, device: str) -> tuple[float, str]:
    import torch
    x, y, col = _torch_data(torch, device)
    h, din = 2 ** N_AGENTS, x.shape[1]
    w1 = (torch.randn(h, din, HIDDEN, device=device) / din ** 0.5).requires_grad_()
    b1 = torch.zeros(h, 1, HIDDEN, device=device, requires_grad=True)
    w2 = (torch.randn(h, HIDDEN, 1, device=device) / HIDDEN ** 0.5).requires_grad_()
    b2 = torch.zeros(h, 1, 1, device=device, requires_grad=True)
    params = [w1, b1, w2, b2]
    cuda = device.startswith("cuda")
    opt = torch.optim.Adam(params, lr=1e-3, capturable=cuda, foreach=True)
    static_idx = torch.randint(0, ROWS, (BATCH,), device=device)

    def step():
        xb = x[static_idx].unsqueeze(0) * col[:, None, :]          # (H, B, din)
        pred = torch.baddbmm(b2, torch.relu(torch.baddbmm(b1, xb, w1)), w2).squeeze(-1)
        loss = ((pred - y[static_idx][None]) ** 2).mean(1).sum()
        opt.zero_grad(set_to_none=False)
        loss.backward()
        opt.step()
        static_idx.copy_(torch.randint(0, ROWS, (BATCH,), device=device))

    mode = "eager"
    if cuda:
        s = torch.cuda.Stream()
        s.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(s):
            for _ in range(5):
                step()
        torch.cuda.current_stream().wait_stream(s)
        graph = torch.cuda.CUDAGraph()
        opt.zero_grad(set_to_none=False)
        with torch.cuda.graph(graph):
            step()
        run, mode = graph.replay, "cuda-graph"
    else:
        for _ in range(5):
            step()
        run = step
    _sync(torch, device)
    t0 = time.perf_counter()
    for _ in range(steps):
        run()
    _sync(torch, device)
    return steps / (time.perf_counter() - t0), mode


def _sync(torch, device):
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def collection_transitions_per_second(batch: int = 4096, reps: int = 3) -> float:
    import readjax.envs
    from readjax.critic.collect import CollectConfig, behavior_rollouts

    env = readjax.envs.make("overcooked/cramped_room")
    run = behavior_rollouts(env, CollectConfig())
    jax.block_until_ready(run(jax.random.key(0), batch))
    times = []
    for r in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(r + 1), batch))
        times.append(time.perf_counter() - t0)
    return batch * env.params.horizon / statistics.median(times)


@dataclasses.dataclass(frozen=True)
class Config:
    """Critic training steps per second."""
    jax_steps: int = 20000          # timed readjax training steps
    torch_steps: int = 300          # timed PyTorch per-head-loop steps (the stacked version runs 10x as many)
    collect_batch: int = 4096       # envs of the timed data collection
    variants: bool = False          # also time readjax's design choices: dense / per-head / all-slots forward, scan unroll 1/16, flat Adam
    sweep_unroll: tuple[int, ...] = ()   # only time readjax at these scan unrolls, plain and with flat Adam, and exit


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0], bool_values=False)
    if args.sweep_unroll:
        for u in args.sweep_unroll:
            for flat in (False, True):
                v, c = jax_steps_per_second(args.jax_steps, unroll=u, flat_adam=flat)
                print(f"| unroll {u}{', flat Adam' if flat else ''} | {v:,.0f} | compile {c:.1f}s |", flush=True)
        return 0
    import torch
    device = "cuda" if torch.cuda.is_available() else "cpu"
    jx, compile_s = jax_steps_per_second(args.jax_steps)
    print(f"jax: {jx:,.0f} steps/s (compile {compile_s:.1f}s)", flush=True)
    variants = []
    if args.variants:
        gpu = jax.default_backend() == "gpu"
        choices = [("dense masked-concatenation forward (the paper's literal input)", dict(dense=True)),
                   ("one first-layer matmul per head", dict(per_head=True)),
                   ("per head, kernels for all n*2^n (head, agent) slots", dict(all_slots=True)),
                   ("scan unroll 1", dict(unroll=1)), ("scan unroll 16", dict(unroll=16)),
                   ("Adam on one flat vector", dict(flat_adam=True)),
                   ("first-layer input built per step", dict(input_per_step=True))]
        if gpu:
            choices.append(("forward + backward in one Pallas kernel", dict(fused=True)))
        for name, kw in choices:
            try:
                v, c = jax_steps_per_second(args.jax_steps, **kw)
            except Exception as e:          # a Pallas / Triton lowering failure must not lose the table
                print(f"jax variant {name}: failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
                continue
            print(f"jax variant {name}: {v:,.0f} steps/s (compile {c:.1f}s)", flush=True)
            variants.append((name, v))
    loop = torch_loop_steps_per_second(args.torch_steps, device)
    print(f"torch-loop: {loop:,.0f} steps/s", flush=True)
    stacked, mode = torch_stacked_steps_per_second(args.torch_steps * 10, device)
    print(f"torch-stacked ({mode}): {stacked:,.0f} steps/s", flush=True)
    coll = collection_transitions_per_second(args.collect_batch)
    print(f"\n## Critic training, 3 agents / 8 heads, input {N_AGENTS}*{EMBED}+{FEATURES}, hidden {HIDDEN}, "
          f"batch {BATCH}; JAX device {jax.devices()[0].device_kind}, torch device {device} "
          f"(torch {torch.__version__}, jax {jax.__version__})")
    print("| implementation | steps/s | readjax speed-up |")
    print("|---|---|---|")
    for name, v in [("readjax (JAX, lax.scan)", jx)] + [(f"readjax variant: {n}", v) for n, v in variants] + [
            ("PyTorch per-head loop", loop), (f"PyTorch stacked bmm ({mode})", stacked)]:
        print(f"| {name} | {v:,.0f} | {jx / v:,.2f}x |")
    print(f"\n9e5 iterations with readjax: {9e5 / jx:,.1f} s")
    print(f"eps-expert collection, overcooked/cramped_room, batch {args.collect_batch}: {coll:,.0f} transitions/s")


if __name__ == "__main__":
    sys.exit(guard(main))

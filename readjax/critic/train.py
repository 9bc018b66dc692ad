"""Monte-Carlo return regression for every subset head at once, PureJaxRL style.

`make_train_chunk` returns a pure, jitted function that runs `steps` Adam steps under one
`lax.scan`: each step samples one batch and every head regresses the same returns on its own
masked input. The host loop (`fit`) calls it chunk by chunk for the progress bar, logging and
orbax checkpoints, and resumes from the newest checkpoint of a stopped run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from readjax import jsonio, sharding
from readjax.critic import fused_heads, model
from readjax.critic.checkpoint import TrainCheckpoints
from readjax.critic.dataset import Dataset, DatasetError
from readjax.errors import UserError
from readjax.progress import bar as progress_bar

save_json = jsonio.save_json     # strict JSON (NaN and inf as null), replaced atomically


class TrainingDiverged(UserError, ArithmeticError):
    """The training loss or the parameters became NaN or infinite; nothing of the diverged state is
    saved (the last finite checkpoint stays)."""


class CheckpointError(UserError, ValueError):
    """A training checkpoint of a stopped run that cannot be read."""


PROGRESS = "train_loss.json"    # beside the checkpoints: the loss at the newest checkpoint's step


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    lr: float = 1e-3          # the paper's Adam settings
    lr_schedule: str = "cosine"     # Adam at 1e-3 decayed to 0 over `steps`, or "constant" (docs/critic.md)
    batch: int = 32
    steps: int = 900_000      # the paper's 9e5 iterations
    chunk: int = 10_000       # steps per jitted call (progress and logging granularity)
    checkpoint_seconds: float = 60.0   # wall seconds between checkpoints (also at the end and when stopped); 0: every chunk
    held_out: float = 0.1     # fraction of episodes kept out for MSE / R^2
    unroll: int = 0           # steps per scan-loop iteration; 0: by backend (GPU_UNROLL, CPU_UNROLL); same results
    fused: bool = False       # loss and gradients from one Pallas kernel (fused_heads); GPUs (interpreted on CPUs)
    seed: int = 0


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    key: jax.Array
    step: jax.Array


# On GPUs, unrolling 16 steps per scan-loop iteration is faster; on the CPU it is slower. Adam runs
# per parameter leaf on both (with the one-GEMM first layer, Adam on one flattened vector was mostly
# slower on the GPU too). Measurements: docs/benchmarks.md, "Critic training and collection".
GPU_UNROLL, CPU_UNROLL = 16, 1


def on_gpu() -> bool:
    return jax.default_backend() == "gpu"


def make_train_chunk(tx, masks, table, data: dict[str, jax.Array], cfg: TrainConfig,
                     apply: Callable | None = None, fused: bool = False, interpret: bool = False,
                     mesh=None) -> Callable:
    """jit(fn(state, steps)) -> (state, per-step mean loss over heads).

    By default every row's first-layer input and return, [features, one-hot actions, return], is
    built once here, so a step gathers one array and runs `model.heads_forward` on it. `apply`
    (params, features, actions, table, masks) -> (H, B) replaces that forward (benchmarks compare
    alternatives). `fused` computes the loss and gradients with the one-kernel forward + backward
    of `fused_heads` instead of autodiff (GPUs; `interpret` runs that kernel on the CPU). With a
    `mesh` (`readjax.sharding.mesh()`: several local devices) the rows are replicated and each
    batch's rows are split over the devices (data parallel; the state should be replicated)."""
    n = data["ret"].shape[0]
    if apply is None:
        arrays = jnp.concatenate([model.first_layer_input(data["features"], data["actions"], table),
                                  data["ret"][:, None]], 1)

        def batch(rows, idx):
            r = sharding.constrain_rows(rows[idx], None if fused else mesh)   # a Pallas call is not split
            return r[:, :-1], r[:, -1]

        def forward(params, x):
            return model.heads_forward(params, model.first_layer_kernel(params, table, masks), x)
    else:
        if fused:
            raise ValueError("the fused kernel computes readjax's own forward; it takes no `apply`")
        arrays = dict(data)

        def batch(d, idx):
            return (d["features"][idx], d["actions"][idx]), d["ret"][idx]

        def forward(params, x):
            return apply(params, *x, table, masks)

    def loss_fn(params, x, ret):
        per_head = jnp.mean((forward(params, x) - ret[None]) ** 2, axis=1)     # (H,)
        return per_head.sum(), per_head

    def loss_grads(params, x, ret):
        if fused:
            if not fused_heads.supported(params, cfg.batch):
                raise ValueError("the fused kernel needs one hidden layer and power-of-two batch and hidden "
                                 f"sizes >= 16; got batch {cfg.batch}, hidden {params['bias'].shape[-1]}")
            return fused_loss_grads(params, x, ret, table, masks, interpret)
        (_, per_head), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x, ret)
        return per_head, grads

    def chunk(state, arrays, steps):
        def one_step(state: TrainState, idx):
            per_head, grads = loss_grads(state.params, *batch(arrays, idx))
            updates, opt_state = tx.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
            return TrainState(params, opt_state, state.key, state.step + 1), per_head.mean()

        # The whole chunk's batch indices are drawn up front: one RNG call instead of one per step.
        key, k = jax.random.split(state.key)
        idx = jax.random.randint(k, (steps, cfg.batch), 0, n)
        unroll = cfg.unroll or (GPU_UNROLL if on_gpu() else CPU_UNROLL)
        state, losses = jax.lax.scan(one_step, state.replace(key=key), idx, unroll=unroll)
        return state, losses

    # The data is an argument, not a closed-over constant: XLA would fold a constant into the program,
    # and the compile time grows with the dataset (docs/benchmarks.md: "The H100, the one-GEMM first
    # layer and the fused kernel").
    jitted = jax.jit(chunk, static_argnums=2, donate_argnums=0)
    if mesh is not None:
        arrays = sharding.replicate(arrays, mesh)
    return lambda state, steps: jitted(state, arrays, steps)


def fused_loss_grads(params, x, ret, table, masks, interpret: bool = False):
    """(per-head MSE, gradients) of one batch with first-layer input x (`model.first_layer_input`):
    the heads' MLPs forward and backward in one Pallas kernel (`fused_heads`), the chain rule through
    `model.first_layer_kernel` by `jax.vjp`."""
    pad = fused_heads.padded(x.shape[1]) - x.shape[1]
    x = jnp.pad(x, ((0, 0), (0, pad)))

    def kernel(state_kernel, action_kernel):
        p = {**params, "state_kernel": state_kernel, "action_kernel": action_kernel}
        return jnp.pad(model.first_layer_kernel(p, table, masks), ((0, pad), (0, 0)))

    k, back = jax.vjp(kernel, params["state_kernel"], params["action_kernel"])
    per_head, (dk, db, dwo, dbo) = fused_heads.heads_loss_grads(x, k, params["bias"], params["out"]["kernel"],
                                                       params["out"]["bias"], ret, interpret=interpret)
    d_state, d_action = back(dk)
    return per_head, {**params, "state_kernel": d_state, "action_kernel": d_action, "bias": db,
                      "out": {"kernel": dwo, "bias": dbo}}


def init(n_agents: int, feature_dim: int, embed_dim: int, model_cfg: model.ModelConfig, cfg: TrainConfig):
    params = model.init_params(n_agents, feature_dim, embed_dim, model_cfg, seed=cfg.seed)
    if cfg.lr_schedule not in ("constant", "cosine"):
        raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {cfg.lr_schedule!r}")
    lr = optax.cosine_decay_schedule(cfg.lr, cfg.steps) if cfg.lr_schedule == "cosine" else cfg.lr
    tx = optax.adam(lr)
    return tx, TrainState(params, tx.init(params), jax.random.key(cfg.seed + 1), jnp.zeros((), jnp.int32))


def evaluate(params, masks, table, data: Dataset, chunk: int = 4096) -> dict[str, list[float]]:
    """Per-head MSE and R^2 of the returns on `data`."""
    @jax.jit
    def predict(params, f, a):       # params as an argument: closed over, XLA would constant-fold them
        return model.apply(params, f, a, table, masks)

    preds = np.concatenate([np.asarray(predict(params, data.features[i:i + chunk], data.actions[i:i + chunk]))
                            for i in range(0, len(data), chunk)], axis=1)
    err = preds - data.ret[None]
    mse = (err ** 2).mean(1)
    var = max(float(data.ret.var()), 1e-12)
    return {"mse": mse.tolist(), "r2": (1.0 - mse / var).tolist()}


@jax.jit
def all_finite(tree) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def _diverged(losses: np.ndarray, params, first_step: int, cfg: TrainConfig, data: Dataset, saved_step: int,
              out) -> TrainingDiverged | None:
    """The error to raise when a chunk that started at `first_step` left a non-finite loss or
    parameters, else None."""
    bad = ~np.isfinite(losses)
    if not bad.any() and bool(all_finite(params)):
        return None
    i = int(np.flatnonzero(bad)[0]) if bad.any() else len(losses) - 1
    what = f"the loss is {losses[i]}" if bad.any() else "the parameters became NaN or infinite"
    biggest = float(np.max(np.abs(data.ret))) if len(data) else float("nan")
    kept = (f"the last finite checkpoint (step {saved_step}) in {out}/checkpoints is kept" if saved_step
            else "no checkpoint was written")
    return TrainingDiverged(
        f"critic training diverged at step {first_step + i + 1}: {what} (lr {cfg.lr:g}, batch {cfg.batch}; the "
        f"largest |return| in the data is {biggest:.3g}); nothing of it was saved as a critic, {kept}. Check the "
        f"data's rewards and returns or lower --lr, and train into a fresh --out")


def _read_progress(out: Path, step: int) -> float | None:
    try:
        p = json.loads((out / PROGRESS).read_text())
        return float(p["loss"]) if int(p["step"]) == step and p["loss"] is not None else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def resume(ckpt: TrainCheckpoints, state, out: Path):
    """`state` from the newest checkpoint in OUT/checkpoints when there is one (else as given); a
    checkpoint that cannot be read or holds non-finite parameters is a clear error."""
    if ckpt.latest() is None:
        return state
    where = out / "checkpoints" / str(ckpt.latest())
    try:
        state = ckpt.restore(state)
    except Exception as e:
        ckpt.close()
        raise CheckpointError(f"{where} cannot be restored ({type(e).__name__}: {' '.join(str(e).split())[:300]}); "
                              f"delete it to resume from an earlier one, or train into a fresh --out") from e
    if not bool(all_finite(state.params)):
        ckpt.close()
        raise TrainingDiverged(f"{where} holds NaN or infinite parameters; train into a fresh --out")
    return state


def fit(data: Dataset, table: np.ndarray, model_cfg: model.ModelConfig, cfg: TrainConfig, out: str | os.PathLike,
        log: Callable[[dict], None] | None = None, progress: bool = True):
    """Train on `data` (split by episode), checkpointing into `out`; resumes a stopped run.

    The data is checked first (`Dataset.validate`, against the embedding table's agents and actions).
    A loss or parameters that become NaN or infinite stop training with TrainingDiverged (naming the
    step and the loss) before anything of that state is checkpointed.

    Returns (params, metrics) where metrics hold the held-out per-head MSE / R^2."""
    out = Path(out)
    n_agents = data.actions.shape[1] if np.ndim(data.actions) == 2 else -1
    if n_agents != table.shape[0]:
        raise DatasetError(f"{data.source or 'the dataset'}: actions of {n_agents} agents per row, the action "
                           f"table has {table.shape[0]} agents")
    data.validate(n_actions=[table.shape[1]] * n_agents).check_split(cfg.held_out)
    train_set, test_set = data.split(cfg.held_out, seed=cfg.seed)
    masks = model.subset_masks(n_agents)
    tx, state = init(n_agents, data.features.shape[1], table.shape[-1], model_cfg, cfg)
    ckpt = TrainCheckpoints(out)
    state = resume(ckpt, state, out)
    start = int(state.step)
    mesh = sharding.mesh()       # None on one device: the program is the one-device one
    state = sharding.replicate(state, mesh)
    # Not kept in a local: the chunk keeps only the rows it builds from these columns.
    run = make_train_chunk(tx, masks, jnp.asarray(table),
                           {k: jnp.asarray(getattr(train_set, k)) for k in ("features", "actions", "ret")}, cfg,
                           fused=cfg.fused, interpret=not on_gpu(), mesh=mesh)
    bar = progress_bar("critic training", cfg.steps, unit="step", initial=start, enabled=progress)
    t0, losses = time.perf_counter(), []
    saved_step, saved_at = start, t0
    diverged = False

    def save(state):
        ckpt.save(state)
        save_json(out / PROGRESS, {"step": int(state.step), "loss": losses[-1] if losses else None})

    try:
        while int(state.step) < cfg.steps:
            first = int(state.step)
            steps = min(cfg.chunk, cfg.steps - first)
            state, chunk_losses = run(state, steps)
            chunk_losses = np.asarray(chunk_losses)
            error = _diverged(chunk_losses, state.params, first, cfg, data, saved_step, out)
            if error is not None:
                diverged = True
                raise error
            loss = float(np.mean(chunk_losses[-min(steps, 1000):]))
            losses.append(loss)
            # A synchronous save costs several chunks' worth on a GPU (docs/benchmarks.md): save on a
            # wall-clock interval.
            if time.perf_counter() - saved_at >= cfg.checkpoint_seconds or int(state.step) >= cfg.steps:
                save(state)
                saved_step, saved_at = int(state.step), time.perf_counter()
            bar.update(steps)
            bar.set_postfix(loss=f"{loss:.4g}")
            if log:
                log({"train/loss": loss, "train/step": int(state.step)})
    finally:   # a stopped run keeps its last finished chunk; a killed one its last interval's checkpoint
        try:
            if not diverged and int(state.step) > saved_step:
                save(state)
        except Exception as e:     # the state's buffers were donated to a chunk that did not finish
            print(f"critic: could not checkpoint step {saved_step}+ on stopping ({type(e).__name__}); "
                  f"the run resumes from step {saved_step}")
        bar.close()
        ckpt.close()
    train_seconds = time.perf_counter() - t0
    metrics = evaluate(state.params, masks, jnp.asarray(table), test_set)
    metrics.update(train_steps=int(state.step), resumed_from=start, train_seconds=train_seconds,
                   steps_per_second=(int(state.step) - start) / train_seconds if train_seconds > 0 else None,
                   final_loss=losses[-1] if losses else _read_progress(out, int(state.step)),
                   train_size=len(train_set), held_out_size=len(test_set))
    return state.params, metrics


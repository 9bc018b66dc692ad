"""Monte-Carlo return regression for every subset head at once, PureJaxRL style.

`make_train_chunk` returns a `TrainChunk`, whose pure, jitted step runs `steps` Adam steps under
one `lax.scan`: each step samples one batch and every head regresses the same returns on its own
masked input. The host loop (`train_chunks`, shared by `fit` and `seeds.fit_seeds`) calls it
chunk by chunk for the progress bar, logging and orbax checkpoints, and resumes from the newest
checkpoint of a stopped run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from readjax import jsonio, sharding, wandb_log
from readjax.critic import fused_heads, model, selection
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
LOSS_WINDOW = 1000              # a chunk's loss (and each head's) is the mean over its last LOSS_WINDOW steps


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    lr: float = 1e-3          # the paper's Adam settings
    lr_schedule: str = "cosine"     # Adam at 1e-3 decayed to 0 over `steps`, or "constant" (docs/critic.md)
    batch: int = 32
    steps: int = 900_000      # the paper's 9e5 iterations
    chunk: int | None = None  # steps per jitted call (progress, logging, selection); None: `chunk_size`
    checkpoint_seconds: float = 60.0   # wall seconds between checkpoints (also at the end and when stopped); 0: every chunk
    held_out: float = 0.1     # fraction of episodes kept out for MSE / R^2
    unroll: int = 0           # steps per scan-loop iteration; 0: by backend (GPU_UNROLL, CPU_UNROLL); same results
    fused: bool = False       # loss and gradients from one Pallas kernel (fused_heads); GPUs (interpreted on CPUs)
    seed: int = 0
    select: bool = True       # keep the params of the chunk with the lowest held-out MSE (readjax.critic.selection)
    patience: int = 0         # with select: stop once every seed's held-out MSE has not improved for this many chunks; 0: run every step

    def chunk_size(self) -> int:
        """`chunk`, else min(10,000, max(100, steps // 20)): a short schedule is still measured (and
        its best step chosen) about 20 times; 9e5 steps run in chunks of 10,000."""
        return self.chunk if self.chunk is not None else min(10_000, max(100, self.steps // 20))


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


def _as_given(state):
    return state


@dataclasses.dataclass(frozen=True)
class TrainChunk:
    """A jitted chunk of training steps bound to its data (`make_train_chunk`,
    `seeds.make_seeds_chunk`): `step(state, steps)` runs `steps` Adam steps (calling the chunk
    does the same), `place(state)` puts a state where the program expects it (replicated or split
    over a mesh; as given on one device). `mode`: how a stacked program's seeds share it ("vmap" or
    "map"; None for one seed)."""
    step: Callable
    place: Callable = _as_given
    mode: str | None = None

    def __call__(self, state, steps):
        return self.step(state, steps)


def make_train_chunk(tx, masks, table, data: dict[str, jax.Array], cfg: TrainConfig, fused: bool = False,
                     interpret: bool = False, mesh=None, heads: bool = False) -> TrainChunk:
    """TrainChunk whose step is jit(fn(state, steps)) -> (state, per-step mean loss over heads);
    with `heads`, also each head's mean loss over the chunk's last LOSS_WINDOW steps, (H,), reduced
    inside the program so that only H numbers come back for the per-head curves.

    Every row's first-layer input and return, [features, one-hot actions, return], is built once
    here, so a step gathers one array and runs `model.heads_forward` on it. `fused` computes the
    loss and gradients with the one-kernel forward + backward of `fused_heads` instead of autodiff
    (GPUs; `interpret` runs that kernel on the CPU). With a `mesh` (`readjax.sharding.mesh()`:
    several local devices) the rows are replicated and each batch's rows are split over the
    devices (data parallel; the chunk's `place(state)` replicates the state)."""
    arrays = jnp.concatenate([model.first_layer_input(data["features"], data["actions"], table),
                              data["ret"][:, None]], 1)

    def batch(rows, idx):
        r = sharding.constrain_rows(rows[idx], None if fused else mesh)   # a Pallas call is not split
        return r[:, :-1], r[:, -1]

    loss_grads = make_loss_grads(heads_forward(table, masks), table, masks, cfg.batch, fused, interpret)
    return scan_chunk(tx, loss_grads, batch, arrays, data["ret"].shape[0], cfg, mesh, heads)


def scan_chunk(tx, loss_grads: Callable, batch: Callable, arrays, n: int, cfg: TrainConfig, mesh=None,
               heads: bool = False) -> TrainChunk:
    """The TrainChunk of `make_train_chunk` for any rows and loss: a step draws cfg.batch of the
    `n` rows, `batch(arrays, idx)` -> (x, ret) gathers them and `adam_step` takes one step with
    `loss_grads(params, x, ret)` (`make_loss_grads`). Benchmarks build theirs on it to time other
    forwards (benchmarks/critic_train.py)."""
    def chunk(state, arrays, steps):
        def one_step(state: TrainState, idx):
            return adam_step(tx, loss_grads, state, *batch(arrays, idx))

        # The whole chunk's batch indices are drawn up front: one RNG call instead of one per step.
        key, k = jax.random.split(state.key)
        idx = jax.random.randint(k, (steps, cfg.batch), 0, n)
        unroll = cfg.unroll or (GPU_UNROLL if on_gpu() else CPU_UNROLL)
        state, (losses, curves) = jax.lax.scan(one_step, state.replace(key=key), idx, unroll=unroll)
        return (state, losses, window_mean(curves)) if heads else (state, losses)

    # The data is an argument, not a closed-over constant: XLA would fold a constant into the program,
    # and the compile time grows with the dataset (docs/benchmarks.md: "Where the critic step's time
    # goes (GPU), and the one-GEMM first layer").
    jitted = model.jit(chunk, static_argnums=2, donate_argnums=0)
    if mesh is not None:
        arrays = sharding.replicate(arrays, mesh)

    def step(state, steps):
        return jitted(state, arrays, steps)

    return TrainChunk(step) if mesh is None else TrainChunk(step, functools.partial(sharding.replicate, m=mesh))


def heads_forward(table, masks) -> Callable:
    """forward(params, x) -> (H, B): every head on first-layer inputs x (`model.first_layer_input`)."""
    def forward(params, x):
        return model.heads_forward(params, model.first_layer_kernel(params, table, masks), x)
    return forward


def make_loss_grads(forward: Callable, table, masks, batch: int, fused: bool = False,
                    interpret: bool = False) -> Callable:
    """loss_grads(params, x, ret) -> ((each head's MSE, the same for the curves: `head_mse`), the
    gradients of their sum), by autodiff of `forward`, or with `fused` from the one-kernel forward +
    backward (`fused_loss_grads`, readjax's own forward only). The step of `make_train_chunk` and
    of `seeds.make_seeds_chunk`."""
    def loss_fn(params, x, ret):
        per_head, curve = head_mse((forward(params, x) - ret[None]) ** 2)
        return per_head.sum(), (per_head, curve)

    def loss_grads(params, x, ret):
        if fused:
            if not fused_heads.supported(params, batch):
                raise ValueError("the fused kernel needs one hidden layer and power-of-two batch and hidden "
                                 f"sizes >= 16; got batch {batch}, hidden {params['bias'].shape[-1]}")
            per_head, grads = fused_loss_grads(params, x, ret, table, masks, interpret)
            return (per_head, per_head), grads
        (_, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x, ret)
        return mse, grads
    return loss_grads


def adam_step(tx, loss_grads: Callable, state: TrainState, x, ret):
    """One optimizer step on a batch -> (state, (the step's loss: the mean over heads, each head's
    MSE for the curves))."""
    (per_head, curve), grads = loss_grads(state.params, x, ret)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    return TrainState(params, opt_state, state.key, state.step + 1), (per_head.mean(), curve)


def head_mse(errors: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(H, B) squared errors -> (each head's MSE, for the gradient and the step's loss; the same
    MSE again, for the per-head curves). The second is reduced from its own copy behind an
    optimization barrier: given a second use of the first, XLA would sum the step's mean loss over
    the heads in another order, and every logged loss would change in its last bits."""
    return jnp.mean(errors, axis=1), jnp.mean(jax.lax.optimization_barrier(errors), axis=1)


def window_mean(per_head: jax.Array) -> jax.Array:
    """(steps, H) per-step losses -> (H,): the mean over the last LOSS_WINDOW steps, the window of
    the host's chunk loss (`train_chunks`)."""
    return per_head[-min(per_head.shape[0], LOSS_WINDOW):].mean(0)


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


def make_evaluate(masks, table, data: Dataset, chunk: int = 4096,
                  resident: bool = False) -> Callable[[Any], dict[str, list[float]]]:
    """fn(params) -> per-head MSE and R^2 of the returns on `data`, compiled once: `train_chunks`
    measures the held-out split with it after every chunk. With `resident` the rows are put on the
    device once (the selection's sample, measured ~90 times a run), not copied there on every call;
    the chunks and their predictions are the same."""
    @model.jit
    def predict(params, f, a):       # params as an argument: closed over, XLA would constant-fold them
        return model.apply(params, f, a, table, masks)

    var = max(float(data.ret.var()), 1e-12)
    parts = [(data.features[i:i + chunk], data.actions[i:i + chunk]) for i in range(0, len(data), chunk)]
    if resident:
        parts = jax.device_put(parts)

    def fn(params) -> dict[str, list[float]]:
        preds = np.concatenate([np.asarray(p) for p in [predict(params, f, a) for f, a in parts]], axis=1)
        err = preds - data.ret[None]
        mse = (err ** 2).mean(1)
        return {"mse": mse.tolist(), "r2": (1.0 - mse / var).tolist()}
    return fn


def evaluate(params, masks, table, data: Dataset, chunk: int = 4096) -> dict[str, list[float]]:
    """Per-head MSE and R^2 of the returns on `data`."""
    return make_evaluate(masks, table, data, chunk)(params)


TRAIN_SAMPLE = 1 << 16     # training rows `train_fit` measures on (a cost bound)


def train_fit(params, data: Dataset, table, held_out: float, seed: int) -> dict[str, list[float]]:
    """Per-head MSE and R^2 on (at most TRAIN_SAMPLE rows of) the training split that `fit` trained
    on: `data.split(held_out, seed)`'s first part."""
    train_set, _ = data.split(held_out, seed=seed)
    idx = np.sort(np.random.default_rng(seed).permutation(len(train_set))[:TRAIN_SAMPLE])
    sample = Dataset(*(getattr(train_set, f)[idx] for f in ("features", "actions", "reward", "done", "ret", "episode")),
                     train_set.meta)
    return evaluate(params, model.subset_masks(data.actions.shape[1]), jnp.asarray(table), sample)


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


def _read_progress(out: Path, step: int, seeds: int | None = None):
    """The loss in train_loss.json when it is that of `step`: a float, or a list of `seeds` floats
    (a stacked run's); else None."""
    try:
        p = json.loads((out / PROGRESS).read_text())
        loss = p["loss"]
        if int(p["step"]) != step or loss is None:
            return None
        if seeds is None:
            return float(loss)
        return [float(x) for x in loss] if isinstance(loss, list) and len(loss) == seeds else None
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


def unstack(tree, i: int):
    """Seed i's leaves of a state or params stacked on a leading seed axis."""
    return jax.tree.map(lambda x: x[i], tree)


def check_data(data: Dataset, table: np.ndarray, cfg: TrainConfig) -> int:
    """The number of agents of `data`'s rows, once the data has passed `Dataset.validate` against
    the action table's agents and actions and leaves episodes to train on after the held-out split."""
    n_agents = data.actions.shape[1] if np.ndim(data.actions) == 2 else -1
    if n_agents != table.shape[0]:
        raise DatasetError(f"{data.source or 'the dataset'}: actions of {n_agents} agents per row, the action "
                           f"table has {table.shape[0]} agents")
    data.validate(n_actions=[table.shape[1]] * n_agents).check_split(cfg.held_out)
    return n_agents


@dataclasses.dataclass
class _Chunks:
    """The host state of one `train_chunks` call: what it checkpoints, measures and logs between
    chunks (the chunks' losses, the step and wall time of the newest checkpoint)."""
    run: TrainChunk
    cfg: TrainConfig
    out: Path
    data: Dataset
    heldout: Sequence[Callable]
    seeds: list[int] | None
    log: Callable[[dict], None] | None
    ckpt: TrainCheckpoints
    sel: selection.Selection | None
    state: Any                  # the newest state (a chunk's as soon as it returns)
    saved_step: int
    saved_at: float
    losses: list = dataclasses.field(default_factory=list)

    @property
    def stacked(self) -> bool:
        return self.seeds is not None

    @property
    def names(self) -> list[int]:
        return self.seeds if self.stacked else [self.cfg.seed]

    def params_of(self, params, i: int):
        return unstack(params, i) if self.stacked else params

    def save(self, state) -> None:
        """The checkpoint of `state`, the selection made up to it in the same orbax step; every
        process joins (orbax's saves are collective)."""
        kept = self.sel is not None and self.sel.ready()
        self.ckpt.save(state, (self.sel.record(), self.sel.tree(self.stacked)) if kept else None)
        if sharding.is_main():           # one writes the progress file
            save_json(self.out / PROGRESS, {"step": int(state.step), "loss": self.losses[-1] if self.losses else None})

    def stalled(self) -> bool:
        """Early stopping, decided from the held-out curve (saved with the checkpoints, so a resumed
        run decides as the uninterrupted one); process 0's decision binds every process."""
        return self.sel is not None and self.cfg.patience > 0 and sharding.agree(self.sel.stalled(self.cfg.patience))

    def check(self, chunk_losses: np.ndarray, params, first: int) -> None:
        """TrainingDiverged when a chunk that started at `first` left a non-finite loss or params:
        one check of every seed's params, each seed's own only when something is not finite."""
        if np.isfinite(chunk_losses).all() and bool(all_finite(params)):
            return
        for i, s in enumerate(self.names):
            error = _diverged(chunk_losses[i], self.params_of(params, i), first, self.cfg, self.data,
                              self.saved_step, self.out)
            if error is not None:
                raise TrainingDiverged(f"seed {s}: {error}") if self.stacked else error

    def measure(self, state) -> list | None:
        """Each seed's held-out numbers on the chunk's params (when selecting or logging), the
        Selection updated. On one device the params are measured where they are; over a mesh in
        this process (a host copy), whatever the sharding. Only a seed that improved is copied to
        the host."""
        if self.sel is None and not self.log:
            return None
        where = state.params if self.run.place is _as_given else jax.device_get(state.params)
        held = [h(self.params_of(where, i)) for i, h in enumerate(self.heldout)]
        if self.sel is not None:
            self.sel.update(int(state.step), lambda i, p=where: jax.device_get(self.params_of(p, i)), held)
        return held

    def chunk(self, bar) -> None:
        """One chunk of training from `self.state`: checked, recorded, measured, checkpointed when
        due and logged."""
        first = int(self.state.step)
        steps = min(self.cfg.chunk_size(), self.cfg.steps - first)
        state, chunk_losses, head_losses = self.run(self.state, steps)
        self.state = state
        chunk_losses = np.asarray(chunk_losses).reshape(len(self.names), steps)      # a row per seed
        self.check(chunk_losses, state.params, first)
        loss = [float(np.mean(c[-min(steps, LOSS_WINDOW):])) for c in chunk_losses]
        self.losses.append(loss if self.stacked else loss[0])
        held = self.measure(state)
        # A synchronous save costs several chunks' worth on a GPU (docs/benchmarks.md): save on a
        # wall-clock interval.
        due = time.perf_counter() - self.saved_at >= self.cfg.checkpoint_seconds or int(state.step) >= self.cfg.steps
        if sharding.agree(due):          # one decision, process 0's clock: a save needs every process
            self.save(state)
            self.saved_step, self.saved_at = int(state.step), time.perf_counter()
        bar.update(steps)
        bar.set_postfix(loss=f"{np.mean(loss):.4g}")
        if self.log:
            self.log(wandb_log.train_chunk(int(state.step), loss, np.asarray(head_losses).reshape(len(self.names), -1),
                                           held, self.seeds))

    def stop(self) -> None:
        """On leaving (finished, or stopped, but not diverged): the last finished chunk is kept when
        the newest checkpoint is older; a killed run keeps its last interval's checkpoint."""
        try:
            if int(self.state.step) > self.saved_step:
                self.save(self.state)
        except Exception as e:     # the state's buffers were donated to a chunk that did not finish
            print(f"critic: could not checkpoint step {self.saved_step}+ on stopping ({type(e).__name__}); "
                  f"the run resumes from step {self.saved_step}")


def train_chunks(run: TrainChunk, state, cfg: TrainConfig, out: Path, data: Dataset, heldout: Sequence[Callable],
                 seeds: list[int] | None = None, log: Callable[[dict], None] | None = None, progress: bool = True,
                 select_by: str = "mse"):
    """The host loop of `fit` (one state) and of `seeds.fit_seeds` (the states of `seeds` stacked
    on a leading axis): resume from the newest checkpoint in `out` (`run.place` puts the state on
    the devices), then `run(state, steps)` -> (state, per-step losses, per-head losses) chunk by
    chunk up to cfg.steps. A non-finite loss or parameters raise TrainingDiverged before that state
    is saved; the state is checkpointed every cfg.checkpoint_seconds, at the end and when stopped.
    With `log` (wandb), each chunk's `wandb_log.train_chunk`: the loss, and per head the train loss
    and the held-out MSE / R^2 measured by `heldout` (one evaluator per seed) on the chunk's params.

    With cfg.select, `heldout` is measured after every chunk and the params of the best chunk by
    `select_by` are kept ("mse", or "ranking" when `heldout` measures a ranking set too:
    `selection.Selection`, saved and resumed in the checkpoints); with cfg.patience > 0 too,
    training stops before cfg.steps once every seed has gone cfg.patience chunks without improving
    on that criterion (`stopped_early` in the numbers). The decision reads only
    the saved curve, so a resumed run stops where the uninterrupted one does; the saved params are
    the best chunk's either way, so they are those of the whole schedule unless a later chunk would
    have beaten them.

    Returns (state, the run's numbers for metrics.json: train_steps, resumed_from, train_seconds,
    steps_per_second, stopped_early and final_loss, the last chunk's loss: one per seed when `seeds`, from
    train_loss.json when no chunk ran; the Selection, None without cfg.select)."""
    stacked = seeds is not None
    n = len(seeds) if stacked else 1
    ckpt = TrainCheckpoints(out)
    state = run.place(resume(ckpt, state, out))
    start = int(state.step)
    sel = selection.Selection.resume(ckpt, out, n, select_by, state.params, stacked, start) if cfg.select else None
    bar = progress_bar(f"critic training ({n} seeds)" if stacked else "critic training", cfg.steps,
                       unit="step", initial=start, enabled=progress)
    t0 = time.perf_counter()
    loop = _Chunks(run, cfg, out, data, heldout, seeds, log, ckpt, sel, state, saved_step=start, saved_at=t0)
    stopped = diverged = False
    try:
        while int(loop.state.step) < cfg.steps:
            if loop.stalled():
                stopped = True
                break
            loop.chunk(bar)
    except TrainingDiverged:     # nothing of the diverged state is saved
        diverged = True
        raise
    finally:
        if not diverged:
            loop.stop()
        bar.close()
        ckpt.close()
    state = loop.state
    seconds, step = time.perf_counter() - t0, int(state.step)
    final = loop.losses[-1] if loop.losses else _read_progress(out, step, n if stacked else None)
    return state, dict(train_steps=step, resumed_from=start, train_seconds=seconds,
                       steps_per_second=(step - start) / seconds if seconds > 0 else None, final_loss=final,
                       stopped_early=stopped), sel


def fit(data: Dataset, table: np.ndarray, model_cfg: model.ModelConfig, cfg: TrainConfig, out: str | os.PathLike,
        log: Callable[[dict], None] | None = None, progress: bool = True, ranking=None):
    """Train on `data` (split by episode), checkpointing into `out`; resumes a stopped run.
    Returns (the kept params, metrics): `fit_all`'s, the params its selection keeps."""
    params, metrics = fit_all(data, table, model_cfg, cfg, out, log, progress, ranking)
    return params[metrics["selected_by"] or "final"], metrics


def fit_all(data: Dataset, table: np.ndarray, model_cfg: model.ModelConfig, cfg: TrainConfig,
            out: str | os.PathLike, log: Callable[[dict], None] | None = None, progress: bool = True, ranking=None):
    """Train on `data` (split by episode), checkpointing into `out`; resumes a stopped run.

    The data is checked first (`check_data`). A loss or parameters that become NaN or infinite stop
    training with TrainingDiverged (naming the step and the loss) before anything of that state is
    checkpointed. `log` gets each chunk's curves (`train_chunks`). With cfg.select, each chunk is
    measured on the selection half of the held-out episodes (`selection.halves`) and, given
    `ranking` (fn(params) -> the ranking numbers of the selection states: `ranking.make_measure`),
    on those: the kept params are the best by ranking accuracy (ties: held-out MSE), else by MSE.

    Returns ({criterion: params} with "final", the last step's, and each selection criterion's
    best, metrics) where metrics hold the per-head MSE / R^2 of the kept params on the gate half of
    the held-out episodes (used neither for training nor for selection) and `selected_by`."""
    n_agents = check_data(data, table, cfg)
    train_set, test_set = data.split(cfg.held_out, seed=cfg.seed)
    select_set, gate_set = selection.halves(test_set, cfg.seed)
    masks = model.subset_masks(n_agents)
    tx, state = init(n_agents, data.features.shape[1], table.shape[-1], model_cfg, cfg)
    # Not kept in a local: the chunk keeps only the rows it builds from these columns. The mesh is
    # None on one device: the program is the one-device one.
    run = make_train_chunk(tx, masks, jnp.asarray(table),
                           {k: jnp.asarray(getattr(train_set, k)) for k in ("features", "actions", "ret")}, cfg,
                           fused=cfg.fused, interpret=not on_gpu(), mesh=sharding.mesh(), heads=True)
    gate_eval = make_evaluate(masks, jnp.asarray(table), gate_set)
    chunks = selection.measured(make_evaluate(masks, jnp.asarray(table), select_set.sample(selection.ROWS, cfg.seed),
                                              resident=True), ranking)
    state, numbers, sel = train_chunks(run, state, cfg, Path(out), data, [chunks], log=log, progress=progress,
                                       select_by="mse" if ranking is None else "ranking")
    last = jax.device_get(state.params)
    params = {"final": last, **({c: sel.chosen(0, last, c) for c in sel.criteria} if sel is not None else {})}
    metrics = gate_eval(params[sel.kept] if sel is not None else last)
    metrics.update(numbers, train_size=len(train_set), held_out_size=len(test_set),
                   **selection.split_sizes(select_set, gate_set, test_set),
                   **(sel.metrics(0) if sel is not None else {"best_step": None, "selected_by": None}))
    return params, metrics

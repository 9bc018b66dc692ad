"""K critics in one jitted program, vmapped over the seed axis the way PureJaxRL vmaps `train`
over seeds (`train_critic --seeds K`). On the CPU the seeds run one after
another inside the program by `lax.map` instead (`default_mode`: measured faster there); both
are the same computation per seed.

Seed i of a run with `--seed S` is the single-seed run with seed S + i on the same dataset: its
own initialisation (`model.init_params(seed=S+i)`), its own batch order (`key(S+i+1)`) and its
own held-out split (`Dataset.split(seed=S+i)`). The dataset's rows ([features, one-hot actions,
return], as in `train.make_train_chunk`) are built once and shared by every seed; each seed
holds the indices of its training rows (padded to the longest split) and its count, so a step
draws `randint(0, n_i)` exactly as the single-seed program does over its own training rows and
gathers the same rows. The train states are stacked along a leading seed axis (the step counter
is shared), checkpointed as one state in OUT/checkpoints, and resume like a single run.

`fit_seeds` returns every seed's params and metrics; readjax.critic.training_run writes them to
OUT/seed_i/ and the spread over seeds to OUT/seeds.json.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from readjax import sharding
from readjax.critic import model, selection, train
from readjax.critic.dataset import Dataset
from readjax.critic.train import TrainConfig, TrainState, unstack
from readjax.errors import UserError

SUMMARY = "seeds.json"


def default_mode() -> str:
    """How the seeds share the program: "vmap" (batched; GPUs, where a step is bound by kernel count)
    or "map" (`lax.map`: one seed after another inside the program; the CPU, where XLA's batched
    matmuls ran the seeds 1.7x slower than one at a time: docs/train-critic.md). $READJAX_SEEDS_MODE
    (vmap or map) overrides it, for benchmarks/critic_seeds.sh."""
    mode = os.environ.get("READJAX_SEEDS_MODE", "")
    if mode:
        if mode not in ("vmap", "map"):
            raise UserError(f"READJAX_SEEDS_MODE is {mode!r}; it is vmap or map (or unset: by backend)")
        return mode
    return "vmap" if train.on_gpu() else "map"
# Vmap axes of a stacked TrainState: every leaf per seed but the shared step counter.
STATE_AXES = TrainState(params=0, opt_state=0, key=0, step=None)


def seed_dir(out, i: int) -> Path:
    return Path(out) / f"seed_{i}"


def seed_values(seed: int, k: int) -> list[int]:
    """The seeds of a `--seed seed --seeds k` run: seed, seed + 1, ..., seed + k - 1."""
    return [seed + i for i in range(k)]


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def init(n_agents: int, feature_dim: int, embed_dim: int, model_cfg: model.ModelConfig, cfg: TrainConfig,
         seeds: list[int]):
    """(tx, the stacked TrainState of `train.init` for every seed)."""
    states = [train.init(n_agents, feature_dim, embed_dim, model_cfg, _with_seed(cfg, s)) for s in seeds]
    tx = states[0][0]
    stacked = _stack([s for _, s in states])
    return tx, stacked.replace(step=jnp.zeros((), jnp.int32))


def _with_seed(cfg: TrainConfig, seed: int) -> TrainConfig:
    return dataclasses.replace(cfg, seed=seed)


def make_seeds_chunk(tx, masks, table, data: dict[str, jax.Array], train_rows: np.ndarray, n_train: np.ndarray,
                     cfg: TrainConfig, fused: bool = False, interpret: bool = False,
                     mesh=None, mode: str = "vmap") -> train.TrainChunk:
    """`train.TrainChunk` whose step is jit(fn(stacked state, steps)) -> (stacked state, (K, steps)
    per-step mean loss over heads, (K, H) each head's mean loss over the chunk's last
    `train.LOSS_WINDOW` steps); its `mode` is the one the program runs (vmap when the seeds are
    split over a mesh).

    `train_rows` (K, n_max): each seed's training rows of `data` in order (padded); `n_train` (K,):
    how many are real. With a `mesh`, the seed axis is split over its devices when K is a multiple
    of them, else every seed's batch rows are. `mode`: "vmap" or "map" (`default_mode`); the seed
    axis split over a mesh is always vmapped. Both give each seed's single-seed run."""
    if mode not in ("vmap", "map"):
        raise ValueError(f"mode must be 'vmap' or 'map', got {mode!r}")
    arrays = jnp.concatenate([model.first_layer_input(data["features"], data["actions"], table),
                              data["ret"][:, None]], 1)
    k = train_rows.shape[0]
    split_seeds = mesh is not None and k % sharding.size(mesh) == 0
    batch_mesh = None if split_seeds or fused else mesh      # a Pallas call is not split
    mode = "vmap" if split_seeds else mode

    loss_grads = train.make_loss_grads(train.heads_forward(table, masks), table, masks, cfg.batch, fused, interpret)

    def one_seed(state: TrainState, rows, mine, n, steps):
        def one_step(state: TrainState, idx):
            r = sharding.constrain_rows(rows[mine[idx]], batch_mesh)
            return train.adam_step(tx, loss_grads, state, r[:, :-1], r[:, -1])

        key, kk = jax.random.split(state.key)       # as train.make_train_chunk: the chunk's indices up front
        idx = jax.random.randint(kk, (steps, cfg.batch), 0, n)
        unroll = cfg.unroll or (train.GPU_UNROLL if train.on_gpu() else train.CPU_UNROLL)
        state, (losses, curves) = jax.lax.scan(one_step, state.replace(key=key), idx, unroll=unroll)
        return state, (losses, train.window_mean(curves))

    def chunk(state, rows, mine, n, steps):
        per_seed = functools.partial(one_seed, steps=steps)
        if mode == "map":       # the seeds one after another inside the program (lax.map)
            def body(x):
                s, lo = per_seed(TrainState(x[0], x[1], x[2], state.step), rows, x[3], x[4])
                return (s.params, s.opt_state, s.key), lo
            (p, o, k), (losses, heads) = jax.lax.map(body, (state.params, state.opt_state, state.key, mine, n))
            return TrainState(p, o, k, state.step + steps), losses, heads
        state, (losses, heads) = jax.vmap(per_seed, in_axes=(STATE_AXES, None, 0, 0), out_axes=(STATE_AXES, 0))(
            state, rows, mine, n)
        return state, losses, heads

    jitted = model.jit(chunk, static_argnums=4, donate_argnums=0)
    put = sharding.shard_leading if split_seeds else sharding.replicate
    mine = put(jnp.asarray(train_rows, jnp.int32), mesh) if mesh is not None else jnp.asarray(train_rows, jnp.int32)
    n = put(jnp.asarray(n_train, jnp.int32), mesh) if mesh is not None else jnp.asarray(n_train, jnp.int32)
    if mesh is not None:
        arrays = sharding.replicate(arrays, mesh)

    def step(state, steps):
        return jitted(state, arrays, mine, n, steps)

    if mesh is None:
        return train.TrainChunk(step, mode=mode)
    return train.TrainChunk(step, functools.partial(_place, mesh=mesh, split_seeds=split_seeds), mode)


def _place(state: TrainState, mesh, split_seeds: bool) -> TrainState:
    if not split_seeds:
        return sharding.replicate(state, mesh)
    params, opt_state, key = sharding.shard_leading((state.params, state.opt_state, state.key), mesh)
    return TrainState(params, opt_state, key, sharding.replicate(state.step, mesh))


def splits(data: Dataset, held_out: float, seeds: list[int]):
    """[(training rows of `data`, held-out Dataset)] per seed: `Dataset.split(held_out, seed)`'s split."""
    out = []
    for s in seeds:
        _, test = data.split(held_out, seed=s)
        test_eps = np.unique(test.episode)
        out.append((np.flatnonzero(~np.isin(data.episode, test_eps)), test))
    return out


def fit_seeds(data: Dataset, table: np.ndarray, model_cfg: model.ModelConfig, cfg: TrainConfig, seeds: list[int],
              out, log: Callable[[dict], None] | None = None, progress: bool = True, mode: str | None = None,
              ranking=None):
    """([kept params per seed], [metrics per seed]): `fit_seeds_all`'s, the params each seed's
    selection keeps."""
    params, metrics = fit_seeds_all(data, table, model_cfg, cfg, seeds, out, log, progress, mode, ranking)
    return [p[m["selected_by"] or "final"] for p, m in zip(params, metrics)], metrics


def fit_seeds_all(data: Dataset, table: np.ndarray, model_cfg: model.ModelConfig, cfg: TrainConfig,
                  seeds: list[int], out, log: Callable[[dict], None] | None = None, progress: bool = True,
                  mode: str | None = None, ranking=None):
    """`train.fit_all` for every seed in `seeds` at once, in one vmapped program, through the same
    host loop (`train.train_chunks`); checkpoints of the stacked state go to `out`/checkpoints (a
    stopped run resumes from the newest). `ranking`: one measure for every seed (the same
    selection states).

    Returns ([{criterion: params} per seed], [metrics per seed]); seed i's metrics are what
    `train.fit_all` reports for its seed (per-head MSE / R^2 on the gate half of its own held-out
    split, its final loss), plus the program's seed count. Seed i's params equal `train.fit_all`
    with seed `seeds[i]` to float tolerance."""
    n_agents = train.check_data(data, table, cfg)
    parts = splits(data, cfg.held_out, seeds)
    n_train = np.array([len(rows) for rows, _ in parts])
    train_rows = np.zeros((len(seeds), n_train.max()), np.int32)
    for i, (rows, _) in enumerate(parts):
        train_rows[i, :len(rows)] = rows
    masks = model.subset_masks(n_agents)
    tx, state = init(n_agents, data.features.shape[1], table.shape[-1], model_cfg, cfg, seeds)
    run = make_seeds_chunk(tx, masks, jnp.asarray(table),
                           {k: jnp.asarray(getattr(data, k)) for k in ("features", "actions", "ret")},
                           train_rows, n_train, cfg, fused=cfg.fused, interpret=not train.on_gpu(),
                           mesh=sharding.mesh(), mode=mode or default_mode())
    halves = [selection.halves(test, s) for s, (_, test) in zip(seeds, parts)]
    gates = [train.make_evaluate(masks, jnp.asarray(table), g) for _, g in halves]
    chunks = [selection.measured(train.make_evaluate(masks, jnp.asarray(table), sel_set.sample(selection.ROWS, s),
                                                     resident=True), ranking)
              for s, (sel_set, _) in zip(seeds, halves)]
    state, numbers, sel = train.train_chunks(run, state, cfg, Path(out), data, chunks, seeds=seeds, log=log,
                                             progress=progress, select_by="mse" if ranking is None else "ranking")
    final = numbers["final_loss"]
    metrics, params = [], []
    for i, (evaluate, (_, test), (sel_set, gate_set)) in enumerate(zip(gates, parts, halves)):
        last = jax.device_get(unstack(state.params, i))
        p = {"final": last, **({c: sel.chosen(i, last, c) for c in sel.criteria} if sel is not None else {})}
        m = evaluate(p[sel.kept] if sel is not None else last)
        m.update(numbers, final_loss=None if final is None else final[i], train_size=int(n_train[i]),
                 held_out_size=len(test), seed=seeds[i], seeds_in_program=len(seeds), seeds_mode=run.mode,
                 **selection.split_sizes(sel_set, gate_set, test),
                 **(sel.metrics(i) if sel is not None else {"best_step": None, "selected_by": None}))
        metrics.append(m)
        params.append(p)
    return params, metrics


# Metrics summarised over seeds in OUT/seeds.json (lists are per head).
SUMMARISED = ("r2", "mse", "rank_accuracy", "sign_agreement", "critic_vs_mc_correlation", "pairs_with_sign", "sign_agreement_legal",
              "legal_pairs_with_sign", "final_loss", "mc_advantage_abs_mean")


def summary(metrics: list[dict], seeds: list[int]) -> dict:
    """Mean, standard deviation (ddof 0), min and max over seeds of each metric in SUMMARISED (per
    head for the per-head lists); a metric that is None for a seed is summarised over the others."""
    out = {"seeds": list(seeds), "n_seeds": len(seeds), "dirs": [f"seed_{i}" for i in range(len(seeds))]}
    for name in SUMMARISED:
        values = [m.get(name) for m in metrics]
        if all(v is None for v in values):
            continue
        if isinstance(next(v for v in values if v is not None), list):
            arr = np.array([v for v in values if v is not None], float)       # (seeds, heads)
            out[name] = {"mean": arr.mean(0).tolist(), "std": arr.std(0).tolist(), "min": arr.min(0).tolist(),
                         "max": arr.max(0).tolist(), "per_seed": arr.tolist()}
        else:
            arr = np.array([v for v in values if v is not None], float)
            out[name] = {"mean": float(arr.mean()), "std": float(arr.std()), "min": float(arr.min()),
                         "max": float(arr.max()), "per_seed": [None if v is None else float(v) for v in values]}
    for k in ("train_steps", "train_seconds", "steps_per_second", "seeds_mode", "stopped_early"):
        out[k] = metrics[0].get(k)
    return out

"""Collect data (unless --data is given), train the ReAd critic, and write DIR/ with the
checkpoint, config.json and metrics.json.

    python -m experiments.train_critic --task overcooked/cramped_room --out runs/critic_cramped

A stopped run started again with the same --out resumes where it stopped (the collected
dataset is reused and training continues from the newest checkpoint).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Literal, Optional

import jax

import readjax.envs
from readjax import cli, compilation_cache
from readjax.critic import agreement, score, text_encoder
from readjax.critic.collect import Behavior, CollectConfig, collect, reward_scale
from readjax.critic.dataset import Dataset, DatasetError
from readjax.critic.model import ModelConfig
from readjax.critic.train import TrainConfig, fit, save_json
from readjax.errors import UserError

@dataclasses.dataclass(frozen=True)
class TrainCriticConfig:
    """Train a ReAd critic: one head per agent subset, Monte-Carlo return regression."""

    task: str
    out: str
    behavior: Optional[Behavior] = None  # default: the task profile's (expert on Overcooked, else eps-expert)
    eps: float = cli.arg(CollectConfig.eps, lo=0.0, hi=1.0)
    random_start: float = cli.arg(CollectConfig.random_start, lo=0.0, hi=1.0)
    explore: float = cli.arg(CollectConfig.explore, lo=0.0, hi=1.0)
    episodes: Optional[int] = cli.arg(None, lo=1, hi=100_000_000)   # default: the task profile's (300,000 on Overcooked, else 2,000)
    data: tuple[str, ...] = ()          # .npz datasets or episodes.jsonl logs; no collection then
    gamma: float = cli.arg(CollectConfig.gamma, lo=0.0, hi=1.0, lo_open=True)
    steps: int = cli.arg(TrainConfig.steps, lo=1)
    batch: int = cli.arg(TrainConfig.batch, lo=1, hi=1_000_000)
    lr: float = cli.arg(TrainConfig.lr, lo=0.0, lo_open=True, hi=1.0)
    lr_schedule: Literal["constant", "cosine"] = TrainConfig.lr_schedule
    chunk: int = cli.arg(TrainConfig.chunk, lo=1)
    checkpoint_seconds: float = cli.arg(TrainConfig.checkpoint_seconds, lo=0.0)
    hidden: int = cli.arg(ModelConfig.hidden, lo=1, hi=65536)
    depth: int = cli.arg(ModelConfig.depth, lo=1, hi=16)
    held_out: float = cli.arg(TrainConfig.held_out, lo=0.0, hi=0.9, lo_open=True)
    fused: bool = TrainConfig.fused     # GPU: all heads' forward + backward in one Pallas kernel
    seed: int = cli.arg(0, lo=0)
    agreement_states: int = cli.arg(512, lo=1)
    agreement_rollouts: int = cli.arg(32, lo=1)
    wandb_mode: Literal["offline", "online", "disabled"] = "offline"   # $WANDB_MODE wins when set
    wandb_project: str = "readjax"
    progress: bool = True

    def __post_init__(self):
        cli.validate(self)


class ConfigMismatch(UserError, ValueError):
    pass


def _load_data(cfg: TrainCriticConfig, env) -> Dataset:
    parts = []
    for path in cfg.data:
        if str(path).endswith(".jsonl"):
            parts.append(Dataset.from_episodes(path, gamma=cfg.gamma, reward_scale=reward_scale(env), task=cfg.task))
        else:
            part = Dataset.load(path)
            if part.meta.get("task") not in (None, cfg.task):
                raise DatasetError(f"{path} holds data of {part.meta['task']}, not {cfg.task}")
            parts.append(part)
    data = Dataset.concatenate(parts)
    if data.features.shape[1] != env.features(env.reset()).shape[0] or data.actions.shape[1] != env.n_agents:
        raise DatasetError(f"the data's features ({data.features.shape[1]}) or agents ({data.actions.shape[1]}) "
                           f"do not match {cfg.task}")
    return data


def _wandb(cfg: TrainCriticConfig):
    mode = os.environ.get("WANDB_MODE", cfg.wandb_mode)
    if mode == "disabled":
        return None
    try:
        import wandb
    except ImportError:
        print("wandb is not installed; not logging")
        return None
    return wandb.init(project=cfg.wandb_project, mode=mode, dir=cfg.out, config=dataclasses.asdict(cfg),
                      name=f"critic-{cfg.task.replace('/', '-')}", reinit=True)


def main(argv: list[str] | None = None) -> dict:
    cfg = cli.parse(TrainCriticConfig, argv, description=__doc__.split("\n")[0])
    compilation_cache.enable()
    env = readjax.envs.make(cfg.task)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    config = dataclasses.asdict(cfg)
    # A stopped run may be continued for more steps only under a constant learning rate (a cosine
    # schedule is laid over the whole run).
    free = ("progress", "wandb_mode", "chunk", "checkpoint_seconds", "fused")
    free += ("steps",) if cfg.lr_schedule == "constant" else ()
    resumable = {k: v for k, v in config.items() if k not in free}
    if (out / "config.json").exists():
        old = json.loads((out / "config.json").read_text())
        diff = {k: (old.get(k), v) for k, v in resumable.items() if json.loads(json.dumps(v)) != old.get(k)}
        if diff:
            raise ConfigMismatch(f"{out} holds a run with a different configuration {diff}; use another --out")
    save_json(out / "config.json", config)
    t0 = time.perf_counter()

    # Data: given files, the dataset of a stopped run, or a fresh collection.
    behavior = cfg.behavior or env.profile.behavior
    coll = CollectConfig(behavior, cfg.eps, cfg.random_start, cfg.explore, cfg.gamma)
    data_file = out / "dataset.npz"
    if cfg.data:
        data = _load_data(cfg, env)
    elif data_file.exists():
        data = Dataset.load(data_file)
    else:
        episodes = cfg.episodes or env.profile.episodes
        data = collect(env, jax.random.key(cfg.seed), episodes, coll, task=cfg.task)
        data.save(data_file)
    print(f"dataset: {len(data)} steps from {data.meta.get('episodes')} episodes "
          f"({data.meta.get('behavior')}, success rate {data.meta.get('success_rate', float('nan')):.2f})")

    table = text_encoder.action_table(env)
    run = _wandb(cfg)
    log = (lambda d: run.log(d)) if run else None
    train_cfg = TrainConfig(lr=cfg.lr, lr_schedule=cfg.lr_schedule, batch=cfg.batch, steps=cfg.steps, chunk=cfg.chunk,
                            checkpoint_seconds=cfg.checkpoint_seconds, held_out=cfg.held_out, seed=cfg.seed,
                            fused=cfg.fused)
    model_cfg = ModelConfig(hidden=cfg.hidden, depth=cfg.depth)
    params, metrics = fit(data, table, model_cfg, train_cfg, out, log=log, progress=cfg.progress)

    meta = dict(score.task_config(env), gamma=cfg.gamma, model=dataclasses.asdict(model_cfg),
                feature_dim=int(data.features.shape[1]), encoder=text_encoder.MODEL_NAME,
                reward_scale=reward_scale(env), behavior=behavior)
    score.save(out, params, table, meta)
    critic = score.load(out, env)
    check = agreement.sign_agreement(critic, coll, jax.random.key(cfg.seed + 7), cfg.agreement_states,
                                     cfg.agreement_rollouts)
    metrics.update(check, dataset_steps=len(data), dataset_episodes=data.meta.get("episodes"),
                   paper_episodes=env.profile.paper_episodes.get(cfg.task),
                   heads=[f"subset {h:0{env.n_agents}b}" for h in range(2 ** env.n_agents)],
                   wall_seconds=time.perf_counter() - t0, device=jax.devices()[0].device_kind)
    save_json(out / "metrics.json", metrics)
    if run:
        run.summary.update({k: v for k, v in metrics.items() if isinstance(v, (int, float))})
        run.finish()
    print(f"held-out R^2 per head (V ... joint Q): {[round(r, 3) for r in metrics['r2']]}")
    print(f"advantage-sign agreement with Monte-Carlo: {metrics['sign_agreement']} "
          f"({metrics['pairs_with_sign']} of {metrics['pairs']} pairs have a sign)")
    print(f"wrote {out}/ (critic.json, params, checkpoints, config.json, metrics.json)")
    return metrics


if __name__ == "__main__":
    cli.guard(main)

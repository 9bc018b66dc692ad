"""A train_critic run's training and the files it writes: the critic (critic.json, params,
action_embeddings.npy), its advantage-sign check against Monte-Carlo rollouts, its quality record
(readjax.critic.quality), metrics.json, and with --seeds K each seed's OUT/seed_i and OUT/seeds.json.

`train` is called by readjax.critic.pipeline once the data is there; jax-free at import."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from readjax import wandb_log
from readjax.config import lazy_import
from readjax.critic import run_dir
from readjax.jsonio import save_json

jax = lazy_import("jax")
sharding = lazy_import("readjax.sharding")
agreement, score = lazy_import("readjax.critic.agreement"), lazy_import("readjax.critic.score")
seeds_lib, quality = lazy_import("readjax.critic.seeds"), lazy_import("readjax.critic.quality")
text_encoder = lazy_import("readjax.critic.text_encoder")
if TYPE_CHECKING:
    from readjax.critic.collect import CollectConfig
    from readjax.critic.dataset import Dataset
    from readjax.critic.model import ModelConfig
    from readjax.critic.config import TrainCriticConfig
    from readjax.critic.train import TrainConfig

# metrics.json fields that are wall-clock measurements (each run, process or machine its own)
TIMINGS = ("wall_seconds", "train_seconds", "steps_per_second", "data_seconds", "check_seconds")


def train(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, run, coll: CollectConfig,
          behavior: str, t0: float) -> dict:
    """Train, save the critic, check its advantage signs, write metrics."""
    from readjax.critic.model import ModelConfig
    from readjax.critic.train import TrainConfig, fit, train_fit
    rate = data.meta.get("success_rate", data.meta.get("llm_policy", {}).get("success_rate"))
    print(f"dataset: {len(data)} steps from {data.meta.get('episodes')} episodes ({behavior}, success rate "
          f"{'n/a' if rate is None else f'{rate:.2f}'})")

    log = (lambda d: run.log(d)) if run else None
    data_seconds = time.perf_counter() - t0       # the data: collected (compile included) or read
    train_cfg = TrainConfig(lr=cfg.lr, lr_schedule=cfg.lr_schedule, batch=cfg.batch, steps=cfg.steps,
                            chunk=cfg.chunk if cfg.chunk is not None else env.profile.select_every,
                            patience=cfg.patience if cfg.patience is not None else env.profile.patience,
                            checkpoint_seconds=cfg.checkpoint_seconds, held_out=cfg.held_out, seed=cfg.seed,
                            fused=cfg.fused)
    model_cfg = ModelConfig(hidden=cfg.hidden, depth=cfg.depth)
    if cfg.seeds > 1:
        return train_seeds(cfg, env, out, data, table, run, coll, behavior, t0, train_cfg, model_cfg, rate)
    params, metrics = fit(data, table, model_cfg, train_cfg, out, log=log, progress=cfg.progress)

    metrics = save_and_check(cfg, env, out, data, table, params, metrics, coll, behavior, model_cfg, cfg.seed, t0)
    metrics["data_seconds"] = data_seconds
    old = run_dir.previous_metrics(out)
    if metrics.get("final_loss") is None and old.get("train_steps") == metrics["train_steps"]:
        metrics["final_loss"] = old.get("final_loss")    # a rerun that trained no step keeps the run's loss
    if sharding.is_main():
        save_json(out / "metrics.json", metrics)
    if run:
        wandb_log.finish_critic(run, out, data, train_fit(params, data, table, cfg.held_out, cfg.seed), metrics, rate)
    if metrics.get("stopped_early"):
        print(f"stopped early at step {metrics['train_steps']}: no better held-out MSE for {train_cfg.patience} "
              f"chunks after step {metrics['best_step']} (--patience)")
    print(f"held-out R^2 per head (V ... joint Q): {[round(r, 3) for r in metrics['r2']]}")
    print(f"advantage-sign agreement with Monte-Carlo: {metrics['sign_agreement']} "
          f"({metrics['pairs_with_sign']} of {metrics['pairs']} random pairs have a sign); on legal joint actions "
          f"{metrics['sign_agreement_legal']} ({metrics['legal_pairs_with_sign']} of {metrics['legal_pairs']} resolved)")
    if sharding.is_main():     # several processes: the others computed the same, they wrote nothing
        print(f"wrote {out}/ (critic.json, params, checkpoints, config.json, metrics.json)")
    return metrics


def save_and_check(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, params, metrics: dict,
                   coll: CollectConfig, behavior: str, model_cfg: ModelConfig, seed: int, t0: float) -> dict:
    """Save the critic of `seed` into `out`, run its advantage-sign check, complete its metrics."""
    from readjax.critic.collect import reward_scale
    meta = dict(score.task_config(env), gamma=cfg.gamma, model=dataclasses.asdict(model_cfg),
                feature_dim=int(data.features.shape[1]), encoder=text_encoder.MODEL_NAME,
                reward_scale=reward_scale(env), behavior=behavior)
    save_critic(out, params, table, meta)
    critic = score.load(out, env)
    t_check = time.perf_counter()
    check = agreement.sign_agreement(critic, coll, jax.random.key(seed + 7), cfg.agreement_states,
                                     cfg.agreement_rollouts, progress=cfg.progress)
    check["check_seconds"] = time.perf_counter() - t_check      # the sign check's rollouts, compile included
    llm_policy = data.meta.get("parts", {}).get("llm", data.meta).get("llm_policy")
    if llm_policy is not None:     # what the LLM policy's data cost: the paper's "tokens for training Q"
        metrics.update(data_tokens=llm_policy["tokens"], llm_data=llm_policy)
    if "mix" in data.meta:
        metrics["data_mix"] = data.meta["mix"]
    metrics.update(check, agreement_policy=coll.behavior, dataset_steps=len(data),
                   dataset_episodes=data.meta.get("episodes"),
                   paper_episodes=env.profile.paper_episodes.get(cfg.task),
                   heads=[f"subset {h:0{env.n_agents}b}" for h in range(2 ** env.n_agents)],
                   wall_seconds=time.perf_counter() - t0, device=jax.devices()[0].device_kind)
    if sharding.size() > 1:      # written only where several devices ran it (one device: the files as before)
        metrics["devices"] = sharding.size()
    if jax.process_count() > 1:
        metrics["processes"] = jax.process_count()
    metrics["quality"] = gate(env, out, metrics)
    return metrics


def gate(env, out: Path, metrics: dict) -> dict:
    """The critic's quality record (readjax.critic.quality), stored in its critic.json; a WARNING
    line on stderr when it fails."""
    q = quality.record(metrics, env.profile.gate_r2, env.profile.gate_sign_agreement)
    if sharding.is_main():
        quality.store(out, q)
    line = quality.warning(env.name, str(out), q)
    if line:
        print(line, file=sys.stderr)
    return q


def gate_finished(cfg: TrainCriticConfig, env, out: Path, coll: CollectConfig) -> None:
    """A finished run trained before the gate gets its record from its metrics.json; one checked
    before the sign check's legal-action part has its check run again (the same key, `seed + 7`)."""
    values = seeds_lib.seed_values(cfg.seed, cfg.seeds)
    for seed, d in zip(values, [out] if cfg.seeds == 1 else [seeds_lib.seed_dir(out, i) for i in range(cfg.seeds)]):
        q = json.loads((d / "critic.json").read_text()).get("quality")
        metrics = json.loads((d / "metrics.json").read_text())
        if q is not None and "sign_agreement_legal" in q:
            continue
        if "sign_agreement_legal" not in metrics:
            print(f"{d}: checked before the sign check's legal-action part; checking it again")
            check = agreement.sign_agreement(score.load(d, env), coll, jax.random.key(seed + 7), cfg.agreement_states,
                                             cfg.agreement_rollouts, progress=cfg.progress)
            metrics.update(check)
        metrics["quality"] = gate(env, d, metrics)
        if sharding.is_main():
            save_json(d / "metrics.json", metrics)


def save_critic(out: Path, params, table, meta: dict) -> None:
    """`score.save` by process 0. Orbax's save of the params is collective across processes: the
    others join it (writing nothing: host arrays are written by process 0) and then wait until the
    critic is whole, since every process loads it for the sign check."""
    if sharding.is_main():
        score.save(out, params, table, meta)
    else:
        from readjax.critic import checkpoint
        checkpoint.save_params(out / "params", params)
    sharding.barrier("critic saved")


def train_seeds(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, run, coll: CollectConfig,
                behavior: str, t0: float, train_cfg: TrainConfig, model_cfg: ModelConfig, rate) -> dict:
    """--seeds K: the K critics in one program, each saved and checked into OUT/seed_i; OUT/seeds.json."""
    values = seeds_lib.seed_values(cfg.seed, cfg.seeds)
    log = (lambda d: run.log(d)) if run else None
    data_seconds = time.perf_counter() - t0       # the data: collected (compile included) or read
    params, metrics = seeds_lib.fit_seeds(data, table, model_cfg, train_cfg, values, out, log=log,
                                          progress=cfg.progress)
    for i, (p, m) in enumerate(zip(params, metrics)):
        d = seeds_lib.seed_dir(out, i)
        old = run_dir.previous_metrics(d)
        m = save_and_check(cfg, env, d, data, table, p, m, coll, behavior, model_cfg, values[i], t0)
        if m.get("final_loss") is None and old.get("train_steps") == m["train_steps"]:
            m["final_loss"] = old.get("final_loss")
        save_json(d / "metrics.json", m)
        metrics[i] = m
        print(f"seed {values[i]} ({d}): held-out R^2 per head {[round(r, 3) for r in m['r2']]}, advantage-sign "
              f"agreement {m['sign_agreement']} ({m['pairs_with_sign']} of {m['pairs']} pairs have a sign), on legal "
              f"joint actions {m['sign_agreement_legal']}")
    over = seeds_lib.summary(metrics, values)
    over.update(wall_seconds=time.perf_counter() - t0, data_seconds=data_seconds,
                check_seconds=sum(m.get("check_seconds", 0.0) for m in metrics),
                device=jax.devices()[0].device_kind, devices=sharding.size())
    save_json(out / seeds_lib.SUMMARY, over)
    if run:
        run.summary.update({f"seeds/{k}_mean": v["mean"] for k, v in over.items()
                            if isinstance(v, dict) and isinstance(v.get("mean"), float)})
        from readjax.critic.train import train_fit
        wandb_log.finish_critic(run, seeds_lib.seed_dir(out, 0), data,
                                train_fit(params[0], data, table, cfg.held_out, values[0]), metrics[0], rate)
    sa = over.get("sign_agreement")
    print(f"over {cfg.seeds} seeds: joint-head R^2 {over['r2']['mean'][-1]:.3f} +- {over['r2']['std'][-1]:.3f}"
          + (f", sign agreement {sa['mean']:.3f} +- {sa['std']:.3f} (min {sa['min']:.3f})" if sa else ""))
    print(f"wrote {out}/ (seed_0 .. seed_{cfg.seeds - 1}, seeds.json, checkpoints, config.json)")
    return over

"""A train_critic run's training and the files it writes: the critic (critic.json, params,
action_embeddings.npy), its advantage-sign check against Monte-Carlo rollouts, its quality record
(readjax.critic.quality), metrics.json, and with --seeds K each seed's OUT/seed_i and OUT/seeds.json.

`train` is called by readjax.critic.pipeline once the data is there; jax-free at import."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

from readjax import wandb_log
from readjax.config import lazy_import
from readjax.critic import run_dir
from readjax.jsonio import save_json

jax = lazy_import("jax")
sharding, compiled_lib = lazy_import("readjax.sharding"), lazy_import("readjax.envs.compiled")
agreement, score = lazy_import("readjax.critic.agreement"), lazy_import("readjax.critic.score")
ranking, model = lazy_import("readjax.critic.ranking"), lazy_import("readjax.critic.model")
stats = lazy_import("readjax.stats")
seeds_lib, quality = lazy_import("readjax.critic.seeds"), lazy_import("readjax.critic.quality")
text_encoder = lazy_import("readjax.critic.text_encoder")
if TYPE_CHECKING:
    from readjax.critic.collect import CollectConfig
    from readjax.critic.dataset import Dataset
    from readjax.critic.model import ModelConfig
    from readjax.critic.config import TrainCriticConfig
    from readjax.critic.train import TrainConfig

# metrics.json fields that are wall-clock measurements (each run, process or machine its own)
TIMINGS = ("wall_seconds", "train_seconds", "steps_per_second", "data_seconds", "check_seconds", "ranking_seconds")


def train(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, run, coll: CollectConfig,
          behavior: str, t0: float, logged: tuple | None = None, ahead: Future | None = None) -> dict:
    """Train, save the critic, check its advantage signs, write metrics; `logged`: (states, source)
    of the LLM policy's check episodes, the gate's states then (`ranking_sets`); `ahead`: the
    ranking check's labels being made beside the data (`labels_ahead`)."""
    from readjax.critic.model import ModelConfig
    from readjax.critic.train import TrainConfig, fit_all, train_fit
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
    made, (sets, ranking_seconds) = labelled(cfg, env, coll, ahead, logged)
    if cfg.seeds > 1:
        return train_seeds(cfg, env, out, data, table, run, coll, behavior, t0, train_cfg, model_cfg, rate,
                           (sets, ranking_seconds), made, data_seconds, ahead is not None)
    every, metrics = fit_all(data, table, model_cfg, train_cfg, out, log=log, progress=cfg.progress,
                             ranking=select_measure(sets, table, env))
    params = every[metrics["selected_by"] or "final"]
    metrics.update(ranking_report(sets, table, env, every, metrics["selected_by"]), ranking_seconds=ranking_seconds,
                   ranking_beside_data=ahead is not None)
    metrics = save_and_check(cfg, env, out, data, table, params, metrics, coll, behavior, model_cfg, cfg.seed, t0,
                             made)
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
    print(ranking_line(metrics))
    if "sign_agreement" in metrics:
        print(f"advantage-sign agreement with Monte-Carlo (diagnostic): {metrics['sign_agreement']} "
              f"({metrics['pairs_with_sign']} of {metrics['pairs']} random pairs have a sign); on legal joint actions "
              f"{metrics['sign_agreement_legal']} ({metrics['legal_pairs_with_sign']} of {metrics['legal_pairs']} "
              f"resolved)")
    if sharding.is_main():     # several processes: the others computed the same, they wrote nothing
        print(f"wrote {out}/ (critic.json, params, checkpoints, config.json, metrics.json)")
    return metrics


def ranking_line(metrics: dict) -> str:
    """The printout's line of the ranking check (the kept critic on the gate states)."""
    r = metrics.get("ranking")
    if not r:
        return "ranking check: not run (--ranking-states 0)"
    ci = r.get("rank_accuracy_ci")
    where = "the LLM policy's logged states" if str(r.get("gate_states", "")).startswith("the LLM") else "gate states"
    return (f"ranking accuracy on planner-like candidates ({where}): {_num(r['rank_accuracy'])} over "
            f"{r['rank_pairs']} resolved pairs" + (f", 95% interval [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")
            + f"; kept step {metrics.get('best_step')} (selected by {metrics.get('selected_by')})")


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def ranking_sets(cfg: TrainCriticConfig, env, coll: CollectConfig, made=None,
                 logged: tuple | None = None) -> tuple[dict | None, float]:
    """({split: LabelSet} of the ranking check (readjax.critic.ranking; cached on disk), or None with
    --ranking-states 0; the seconds they took (0 when cached, compiles included otherwise)). `made`:
    the checks' `agreement.Programs` of (env, coll), new ones without. `logged`: (states, source) of
    an LLM policy's check episodes (`llm_data.replay_states`): their LOGGED set is added, the gate's."""
    if not cfg.ranking_states:
        return None, 0.0
    t = time.perf_counter()
    made = agreement.programs_of(env, coll, made)
    sets = ranking.label_sets(env, coll, ranking_config(cfg), ranking.SPLITS, score.task_config(env), cfg.progress,
                              made)
    seconds = time.perf_counter() - t
    return add_logged(cfg, env, coll, made, sets, logged, seconds)


def ranking_config(cfg: TrainCriticConfig) -> ranking.RankingConfig:
    return ranking.RankingConfig(states=cfg.ranking_states, candidates=cfg.ranking_candidates,
                                 rollouts=cfg.ranking_rollouts)


def add_logged(cfg: TrainCriticConfig, env, coll: CollectConfig, made, sets: dict, logged: tuple | None,
               seconds: float) -> tuple[dict, float]:
    """(`sets` with the LOGGED set of `logged`'s states added where given, `seconds` plus its own)."""
    if logged is None:
        return sets, seconds
    t = time.perf_counter()
    states, source = logged
    sets[ranking.LOGGED] = ranking.logged_label_set(env, coll, ranking_config(cfg), states, score.task_config(env),
                                                    source, progress=cfg.progress, made=made)
    return sets, seconds + time.perf_counter() - t


def labels_ahead(cfg: TrainCriticConfig, env, coll: CollectConfig) -> Future | None:
    """The ranking check's label sets (`labelled` without an `ahead`: new `agreement.Programs`) made on a
    thread of their own, so that a run that collects its data makes them meanwhile (compiles and
    rollouts of the two overlap; the results are those made one after the other); the future of
    (programs, (sets, seconds)). None (made in turn, by `labelled`) without a ranking check, on
    several devices or processes (their collectives must run in one order everywhere) and for a
    host-stepped task (its Python stepping would only share the interpreter)."""
    if not cfg.ranking_states or sharding.size() > 1 or jax.process_count() > 1 or compiled_lib.host_stepping(env):
        return None
    pool = ThreadPoolExecutor(1, thread_name_prefix="ranking-labels")
    future = pool.submit(labelled, cfg, env, coll, None, None)
    pool.shutdown(wait=False)
    return future


def labelled(cfg: TrainCriticConfig, env, coll: CollectConfig, ahead: Future | None, logged: tuple | None):
    """(the checks' `agreement.Programs`, (label sets, seconds)): those `ahead` made (`labels_ahead`)
    with the LOGGED set of `logged` added, else made now (`ranking_sets`)."""
    if ahead is None:
        made = agreement.programs(env, coll)      # the checks' rollouts, compiled once for the label sets and every seed
        return made, ranking_sets(cfg, env, coll, made, logged)
    made, (sets, seconds) = ahead.result()
    return made, add_logged(cfg, env, coll, made, sets, logged, seconds)


def select_measure(sets: dict | None, table, env):
    """The selection's ranking measure (fn(params) -> numbers), None without a ranking check."""
    if sets is None:
        return None
    return ranking.make_measure(model.subset_masks(env.n_agents), jax.numpy.asarray(table), sets["select"],
                                ranking.RankingConfig.tol)


def ranking_report(sets: dict | None, table, env, every: dict, kept: str | None) -> dict:
    """metrics.json's "ranking" (the kept params on the gate states, with a 95% interval: what the
    gate reads; the LOGGED states where there are, the data policy's gate states then beside them
    as "policy_states") and "selection_comparison" (each criterion's params and the final ones on
    the comparison states, with exact McNemar p's on the same pairs); {} without a ranking check."""
    if sets is None:
        return {}
    masks, tab, tol = model.subset_masks(env.n_agents), jax.numpy.asarray(table), ranking.RankingConfig.tol
    on_gate = ranking.make_measure(masks, tab, sets["gate"], tol, interval=True)(every[kept])
    if ranking.LOGGED in sets:
        gate_numbers = ranking.make_measure(masks, tab, sets[ranking.LOGGED], tol, interval=True)(every[kept])
        gate_numbers.update(gate_states=f"the LLM policy's logged states ({sets[ranking.LOGGED].meta['source']})",
                            policy_states=on_gate)
    else:
        gate_numbers = dict(on_gate, gate_states="the data policy's held-out states")
    pairs = sets["compare"].pairs(tol)
    predict = ranking.make_predict(masks, tab, sets["compare"])
    right = {c: ranking.correct(predict(p), pairs) for c, p in every.items()}
    comparison = {c: {"rank_accuracy": float(r.mean()) if r.size else None, "rank_pairs": int(r.size)}
                  for c, r in right.items()}
    names = sorted(right)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            comparison[f"mcnemar_{a}_vs_{b}"] = stats.mcnemar_p(right[a], right[b])
            comparison[f"discordant_{a}_vs_{b}"] = [int((right[a] & ~right[b]).sum()), int((~right[a] & right[b]).sum())]
    meta = {s: ls.meta for s, ls in sets.items()}
    return {"ranking": dict(gate_numbers, kept=kept, label_sets=meta), "selection_comparison": comparison,
            "rank_accuracy": gate_numbers["rank_accuracy"]}


def save_and_check(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, params, metrics: dict,
                   coll: CollectConfig, behavior: str, model_cfg: ModelConfig, seed: int, t0: float,
                   made=None) -> dict:
    """Save the critic of `seed` into `out`, run its advantage-sign check (with `made`, the checks'
    `agreement.Programs`), complete its metrics."""
    from readjax.critic.collect import reward_scale
    meta = dict(score.task_config(env), gamma=cfg.gamma, model=dataclasses.asdict(model_cfg),
                feature_dim=int(data.features.shape[1]), encoder=text_encoder.MODEL_NAME,
                reward_scale=reward_scale(env), behavior=behavior)
    save_critic(out, params, table, meta)
    critic = score.load(out, env)
    check = sign_check(cfg, critic, coll, seed, made)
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


def sign_check(cfg: TrainCriticConfig, critic, coll: CollectConfig, seed: int, made=None) -> dict:
    """The advantage-sign check's numbers (readjax.critic.agreement; key `seed + 7`; `made`: its
    `agreement.Programs`, new ones without) and its seconds, compile included; {} with
    --agreement-states 0."""
    if not cfg.agreement_states:
        return {}
    t = time.perf_counter()
    check = agreement.sign_agreement(critic, coll, jax.random.key(seed + 7), cfg.agreement_states,
                                     cfg.agreement_rollouts, progress=cfg.progress, made=made)
    return dict(check, check_seconds=time.perf_counter() - t)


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
    """A finished run gated before the ranking check (or before the gate) gets its record again
    from its metrics.json, with the ranking check measured on its saved critic (the gate states;
    no selection comparison: a finished run kept only the selected params) where --ranking-states
    is not 0."""
    values = seeds_lib.seed_values(cfg.seed, cfg.seeds)
    sets = None
    for seed, d in zip(values, [out] if cfg.seeds == 1 else [seeds_lib.seed_dir(out, i) for i in range(cfg.seeds)]):
        q = json.loads((d / "critic.json").read_text()).get("quality")
        metrics = json.loads((d / "metrics.json").read_text())
        if q is not None and "rank_accuracy" in q:
            continue
        if "ranking" not in metrics and cfg.ranking_states:
            print(f"{d}: gated before the ranking check; measuring it on the saved critic")
            sets = sets or ranking_sets(cfg, env, coll)[0]
            critic = score.load(d, env)
            numbers = ranking.make_measure(critic.masks, critic.table, sets["gate"], ranking.RankingConfig.tol,
                                           interval=True)(critic.params)
            metrics["ranking"] = dict(numbers, kept="the finished run's critic", label_sets={"gate": sets["gate"].meta})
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
                behavior: str, t0: float, train_cfg: TrainConfig, model_cfg: ModelConfig, rate,
                ranked: tuple, made, data_seconds: float, beside_data: bool) -> dict:
    """--seeds K: the K critics in one program, each saved and checked into OUT/seed_i; OUT/seeds.json.
    `ranked`: (the ranking check's label sets, shared by the seeds, and their seconds: `ranking_sets`);
    `made`: the checks' `agreement.Programs`, shared by the seeds' sign checks; `data_seconds`: the
    data's (collected, compile included, or read); `beside_data`: the labels were made beside the
    data (`labels_ahead`)."""
    made = agreement.programs_of(env, coll, made)
    sets, ranking_seconds = ranked
    values = seeds_lib.seed_values(cfg.seed, cfg.seeds)
    log = (lambda d: run.log(d)) if run else None
    every, metrics = seeds_lib.fit_seeds_all(data, table, model_cfg, train_cfg, values, out, log=log,
                                             progress=cfg.progress, ranking=select_measure(sets, table, env))
    params = []
    for i, (e, m) in enumerate(zip(every, metrics)):
        d = seeds_lib.seed_dir(out, i)
        old = run_dir.previous_metrics(d)
        p = e[m["selected_by"] or "final"]
        params.append(p)
        m.update(ranking_report(sets, table, env, e, m["selected_by"]))
        m = save_and_check(cfg, env, d, data, table, p, m, coll, behavior, model_cfg, values[i], t0, made)
        if m.get("final_loss") is None and old.get("train_steps") == m["train_steps"]:
            m["final_loss"] = old.get("final_loss")
        save_json(d / "metrics.json", m)
        metrics[i] = m
        print(f"seed {values[i]} ({d}): held-out R^2 per head {[round(r, 3) for r in m['r2']]}; {ranking_line(m)}"
              + (f"; advantage-sign agreement {m['sign_agreement']}, on legal joint actions "
                 f"{m['sign_agreement_legal']}" if "sign_agreement" in m else ""))
    over = seeds_lib.summary(metrics, values)
    over.update(wall_seconds=time.perf_counter() - t0, data_seconds=data_seconds,
                ranking_seconds=ranking_seconds, ranking_beside_data=beside_data,
                check_seconds=sum(m.get("check_seconds", 0.0) for m in metrics),
                device=jax.devices()[0].device_kind, devices=sharding.size())
    save_json(out / seeds_lib.SUMMARY, over)
    if run:
        run.summary.update({f"seeds/{k}_mean": v["mean"] for k, v in over.items()
                            if isinstance(v, dict) and isinstance(v.get("mean"), float)})
        from readjax.critic.train import train_fit
        wandb_log.finish_critic(run, seeds_lib.seed_dir(out, 0), data,
                                train_fit(params[0], data, table, cfg.held_out, values[0]), metrics[0], rate)
    ra = over.get("rank_accuracy")
    print(f"over {cfg.seeds} seeds: joint-head R^2 {over['r2']['mean'][-1]:.3f} +- {over['r2']['std'][-1]:.3f}"
          + (f", ranking accuracy {ra['mean']:.3f} +- {ra['std']:.3f} (min {ra['min']:.3f})" if ra else ""))
    print(f"wrote {out}/ (seed_0 .. seed_{cfg.seeds - 1}, seeds.json, checkpoints, config.json)")
    return over

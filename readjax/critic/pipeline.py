"""Train a ReAd critic from a config: `run(TrainCriticConfig(task=..., out=...))` is what
`python -m experiments.train_critic` does once it has parsed its flags (that module's docstring
describes the data, --seeds, several tasks, several processes and resuming).

Every check that bad input can fail (the config, WANDB_MODE, the task, --data, a different
configuration in --out: readjax.critic.run_dir) runs before config.json is written, so a
corrected command is not refused. Training and the files it writes are readjax.critic.training_run's.

Jax-free at import (the command's config is readjax.critic.config's): what imports jax is
imported at its first use."""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from readjax import task_paths, wandb_log
from readjax.config import lazy_import
from readjax.critic import run_dir, training_run
from readjax.critic.config import Job, TrainCriticConfig
from readjax.errors import UserError
from readjax.jsonio import save_json
from readjax.planning import episode_log, summary
from readjax.planning.llm import make as make_llm

jax = lazy_import("jax")
compilation_cache, sharding = lazy_import("readjax.compilation_cache"), lazy_import("readjax.sharding")
llm_data, score = lazy_import("readjax.critic.llm_data"), lazy_import("readjax.critic.score")
text_encoder = lazy_import("readjax.critic.text_encoder")
episode, methods = lazy_import("readjax.planning.episode"), lazy_import("readjax.planning.methods")
if TYPE_CHECKING:
    from readjax.critic.dataset import Dataset

LLM_EPISODES, LLM_REJECTED, LLM_CACHE = "llm_episodes.jsonl", "llm_episodes.rejected.jsonl", "llm_cache.sqlite"
LLM_CHECK_EPISODES, LLM_CHECK_REJECTED = "llm_check_episodes.jsonl", "llm_check_episodes.rejected.jsonl"


def run(cfg: TrainCriticConfig) -> dict:
    """Train cfg's critic as `python -m experiments.train_critic` does: one critic's metrics
    (--seeds K: the summary over seeds); with several tasks, {task: those}."""
    processes = sharding.initialize(cfg.coordinator, cfg.num_processes, cfg.process_id)   # before any JAX computation
    mode = wandb_log.wandb_mode(cfg.wandb_mode)   # before anything slow: a bad WANDB_MODE would fail after the collection
    compilation_cache.enable()
    if processes > 1 and cfg.seeds > 1:
        raise UserError(f"--seeds {cfg.seeds} runs in one process only for now (each seed's critic is gathered on "
                        f"one process); train the seeds with --seed S one after another, or in one process")
    if processes > 1 and (cfg.shares() or {}).get("llm"):
        raise UserError("LLM-policy episodes are collected in one process: collect them with one process "
                        "(--behavior llm / --mix), then train with --data DIR/llm_episodes.jsonl across processes")
    if not run_dir.several(cfg.task):
        return prepare(cfg, mode)()
    preallocate = parent_environment() if cfg.jobs > 1 else None
    if cfg.data:
        raise UserError(f"--data holds one task's data: pass one --task with it, not {' '.join(run_dir.patterns(cfg.task))}")
    return run_tasks(cfg, mode, preallocate)


def run_tasks(cfg: TrainCriticConfig, mode: str, preallocate: str | None = None) -> dict:
    """A critic per task of --task's names and globs, each in OUT/TASK: one after another, or --jobs
    at once (`preallocate`: the user's XLA_PYTHON_CLIENT_PREALLOCATE, for the workers)."""
    names = run_dir.task_names(cfg.task)
    # Every task's checks first, so that a bad flag or --out is refused before any critic trains.
    # OUT/TASK with a module task's ':' written as task_paths.path_part does (one OS-safe name).
    outs = {t: task_paths.task_path(cfg.out, t) for t in names}
    cfgs = {t: dataclasses.replace(cfg, task=t, out=str(outs[t])) for t in names}
    jobs = {t: prepare(cfgs[t], mode) for t in names}
    print(f"{len(names)} tasks: {', '.join(names)}")
    # --jobs: the unfinished tasks in workers; a finished one is only reported, here
    side = [t for t in names if run_dir.finished(outs[t], cfgs[t]) is None] if cfg.jobs > 1 else []
    results = run_side_by_side(cfg, mode, {t: outs[t] for t in side}, preallocate) if len(side) > 1 else {}
    for i, (t, job) in enumerate(jobs.items()):
        if t not in results:
            print(f"[{i + 1}/{len(names)}] {t} -> {outs[t]}")
            results[t] = job()
    results = {t: results[t] for t in names}
    print(f"{len(names)} critics in {cfg.out}/: " + "; ".join(
        f"{t} ranking accuracy {_summary_value(m.get('rank_accuracy'))}{_gate_text(m)}" for t, m in results.items()))
    return results


WORKER_LOG = "train_critic.log"   # a --jobs worker's output, in its task's OUT/TASK


def run_side_by_side(cfg: TrainCriticConfig, mode: str, outs: dict[str, Path], preallocate: str | None) -> dict:
    """--jobs N: the tasks' runs in N worker processes (spawned: a fresh JAX in each), each worker
    taking the next task when its last one ends; the tasks' metrics by task. A task that
    fails is named with its log; the others run on, and the run fails at the end."""
    import concurrent.futures
    import multiprocessing
    workers = min(cfg.jobs, len(outs))
    fraction = os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION") or f"{0.9 / workers:.3f}"
    start_time, results, failed = time.monotonic(), {}, {}
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=worker_environment,
                                                initargs=(fraction, preallocate)) as pool:
        futures = {pool.submit(run_in_worker, dataclasses.replace(cfg, task=t, out=str(o), jobs=1, progress=False),
                               mode): t for t, o in outs.items()}
        print(f"{workers} workers, each with {fraction} of a GPU's memory; each task's output in OUT/TASK/{WORKER_LOG}")
        for done in concurrent.futures.as_completed(futures):
            t = futures[done]
            try:
                results[t] = done.result()
            except Exception as e:      # a worker's error (or its crash): named, the others go on
                failed[t] = f"{type(e).__name__}: {e}"
                print(f"{t} FAILED after {time.monotonic() - start_time:.0f} s ({failed[t]}); see {outs[t] / WORKER_LOG}")
                continue
            print(f"[{len(results)}/{len(outs)}] {t} done at {time.monotonic() - start_time:.0f} s: ranking accuracy "
                  f"{_summary_value(results[t].get('rank_accuracy'))}{_gate_text(results[t])}")
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(outs)} tasks failed: " + "; ".join(f"{t} ({e})" for t, e in failed.items()))
    return results


def worker_environment(fraction: str, preallocate: str | None) -> None:
    """A --jobs worker's JAX settings, set before its backend starts: its share of the GPU's memory,
    preallocated as the user's environment says (the parent's own is off: `parent_environment`)."""
    os.environ["XLA_PYTHON_CLIENT_MEM_FRACTION"] = fraction
    if preallocate is None:
        os.environ.pop("XLA_PYTHON_CLIENT_PREALLOCATE", None)
    else:
        os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = preallocate


def parent_environment() -> str | None:
    """--jobs N's parent checks every task (building each env) before the workers start: it allocates
    GPU memory as it needs it, not the 75% JAX takes by default, which would leave the workers little.
    Called before its backend starts; the user's setting, which the workers get."""
    given = os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE")
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    return given


def run_in_worker(cfg: TrainCriticConfig, mode: str) -> dict:
    """One task's run in a --jobs worker, its output appended to OUT/TASK/train_critic.log."""
    import contextlib
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    compilation_cache.enable()
    with open(out / WORKER_LOG, "a", buffering=1) as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        print(f"{cfg.task} -> {out} (pid {os.getpid()})")
        return prepare(cfg, mode)()


def _gate_text(m: dict) -> str:
    q = m.get("quality")
    return "" if not isinstance(q, dict) else (" (gate passed)" if q.get("passed") else " (GATE FAILED)")


def _summary_value(v) -> str:
    value = v["mean"] if isinstance(v, dict) else v        # --seeds K: the mean over seeds
    return "n/a" if value is None else f"{value:.3f}"


def prepare(cfg: TrainCriticConfig, mode: str) -> Callable[[], dict]:
    """Every check of one task's run that bad input can fail, before anything is written; returns
    the run (a function: train and write, or say that the run in --out is complete)."""
    import readjax.envs
    from readjax.critic.collect import CollectConfig
    env = readjax.envs.make_task(cfg.task, arms=cfg.arms)    # a task without arms is refused with --arms true
    out = Path(cfg.out)
    # the profile's count for the task where --episodes is left out (0 is refused by its range)
    episodes = cfg.episodes if cfg.episodes is not None else env.profile.episodes_for(env.name)
    config = run_dir.config_record(cfg, episodes)
    run_dir.check_resumable(out, cfg, config)
    shares = cfg.shares()
    behavior = behavior_name(cfg, env, shares)
    as_wait = cfg.refused_as_wait if cfg.refused_as_wait is not None else env.profile.refused_as_wait
    legal = cfg.explore_legal if cfg.explore_legal is not None else env.profile.explore_legal
    coll = CollectConfig(*rollout_policy(cfg, behavior, shares), cfg.random_start, cfg.explore, cfg.gamma, as_wait, legal)
    if run_dir.finished(out, cfg) is not None:
        return functools.partial(keep_finished, cfg, env, coll)
    n_llm = cfg.llm_episodes if cfg.llm_episodes is not None else env.profile.paper_episodes.get(cfg.task)
    job = Job(cfg, env, mode, config, shares, behavior, episodes, n_llm, coll)
    check_job(job)
    return functools.partial(start, job)


def check_job(job: Job) -> None:
    """The episode counts a collection needs (none when the data is given or already collected)
    and --fused's shapes."""
    cfg, shares = job.cfg, job.shares
    if not cfg.data and not (Path(cfg.out) / run_dir.DATASET).exists():
        if shares is None or not shares["llm"]:
            llm_data.check_episodes(job.episodes, cfg.held_out, "--episodes")
        elif job.n_llm is None:
            raise UserError(f"{cfg.task} has no paper trajectory count to default to: pass --llm-episodes N")
        elif not shares["expert"]:
            llm_data.check_episodes(job.n_llm, cfg.held_out, "--llm-episodes")
    if cfg.fused and not (cfg.depth == 1 and all(n >= 16 and n & (n - 1) == 0 for n in (cfg.batch, cfg.hidden))):
        raise UserError(f"--fused true needs --depth 1 and power-of-two --batch and --hidden >= 16; got depth "
                        f"{cfg.depth}, batch {cfg.batch}, hidden {cfg.hidden}")


def keep_finished(cfg: TrainCriticConfig, env, coll) -> dict:
    """A finished run in --out: its quality record completed (the sign check run again where the run
    was checked before its legal-action part), its files kept; its metrics."""
    out = Path(cfg.out)
    training_run.gate_finished(cfg, env, out, coll)
    kept = "critic.json and metrics.json" if cfg.seeds == 1 else f"seed_0 .. seed_{cfg.seeds - 1} and seeds.json"
    done = run_dir.finished(out, cfg)
    steps = (f"stopped early at step {done['train_steps']} of {cfg.steps}" if done.get("stopped_early")
             else f"{cfg.steps} steps")
    print(f"the run in {out} is complete ({steps}; {kept} kept as they are); "
          f"use another --out to train another critic")
    return done


def start(job: Job) -> dict:
    """Load or collect the data, write config.json, train and write the critic."""
    from readjax.critic.dataset import Dataset
    cfg, env, out = job.cfg, job.env, Path(job.cfg.out)
    # Data: given files, the dataset of a stopped run (read here: one task's at a time), or a fresh
    # collection (after config.json, which is written only once the data given has passed its checks).
    t0 = time.perf_counter()
    data = None
    if cfg.data:
        data = load_data(cfg, env).check_split(cfg.held_out)
    elif (out / run_dir.DATASET).exists():
        data = Dataset.load(out / run_dir.DATASET).validate(*vocabulary(env)).check_split(cfg.held_out)
    table = text_encoder.action_table(env)
    main_process = sharding.is_main()       # several processes: process 0 writes, every one computes
    if main_process:
        out.mkdir(parents=True, exist_ok=True)
    llm = None
    needs_llm = data is None or (cfg.ranking_states and cfg.ranking_llm_episodes)     # the data, or the check episodes
    if job.shares is not None and job.shares["llm"] and needs_llm:     # a bad spec is refused before config.json
        llm = make_llm(cfg.llm, base_url=cfg.base_url, cache=out / LLM_CACHE)
    run = wandb_run(cfg, job.mode) if main_process else None
    if main_process:
        save_json(out / "config.json", job.config)       # the run starts here: every check of the input has passed
    saving = None
    try:
        ahead = None
        if data is None:
            ahead = training_run.labels_ahead(cfg, env, job.coll)     # made while the data is collected
            data = collect(job, llm)
            if cfg.arms:
                data.meta["arms"] = True    # dataset.npz says so: --data refuses it for a run without arms
            data.validate(*vocabulary(env)).check_split(cfg.held_out)
            if main_process:
                saving = data.save_in_background(out / run_dir.DATASET)    # written while training runs
        logged = check_states(cfg, env, out, llm) if llm is not None else None
        return training_run.train(cfg, env, out, data, table, run, job.coll, job.behavior, t0, logged, ahead)
    except BaseException:
        wandb_log.fail(run)
        raise
    finally:
        if saving is not None:
            saving.result()         # the run's dataset.npz is whole before the command returns


def wandb_run(cfg: TrainCriticConfig, mode: str):
    """The run's wandb run (readjax.wandb_log.critic_run)."""
    return wandb_log.critic_run(mode, cfg.wandb_project, cfg.out, dataclasses.asdict(cfg), cfg.task)


def vocabulary(env) -> tuple[list[int], int]:
    """(each agent's number of actions, the number of state features) of the task."""
    return [len(env.action_names(i)) for i in range(env.n_agents)], score.feature_dim(env)


def behavior_name(cfg: TrainCriticConfig, env, shares: dict | None) -> str:
    """What the data is, as critic.json and the printout name it: a rollout behaviour, "llm",
    or "mix llm:X,expert:Y"."""
    if shares is None:
        return cfg.behavior if cfg.behavior is not None else env.profile.behavior
    if not shares["expert"]:
        return "llm"
    return "expert" if not shares["llm"] else f"mix llm:{shares['llm']},expert:{shares['expert']}"


def rollout_policy(cfg: TrainCriticConfig, behavior: str, shares: dict | None) -> tuple[str, float]:
    """(policy, eps) of the checks' states and Monte-Carlo rollouts: the data's own behaviour at
    --eps; for LLM data, which JAX cannot roll out, the jitted SIMULATED noisy oracle at its eps when
    --llm is noisy-oracle (the oracle reads only the state: `collect.noisy_oracle_policy`), else
    eps-expert at --eps as a stand-in. metrics.json's `agreement_policy` names it."""
    if shares is None or not shares["llm"]:
        return behavior, cfg.eps
    if cfg.llm and cfg.llm.split(":")[0] == "noisy-oracle":
        return "noisy-oracle", make_llm(cfg.llm).cfg.eps
    return "eps-expert", cfg.eps


def load_data(cfg: TrainCriticConfig, env) -> Dataset:
    """The --data files, each checked against the task (DatasetError names the file and the row)."""
    from readjax.critic.collect import reward_scale
    from readjax.critic.dataset import Dataset, DatasetError
    n_actions, features = vocabulary(env)
    parts = []
    for path in cfg.data:
        if str(path).endswith(".jsonl"):
            parts.append(Dataset.from_episodes(path, gamma=cfg.gamma, reward_scale=reward_scale(env), task=cfg.task,
                                               n_actions=n_actions, feature_dim=features, arms=cfg.arms))
        else:
            part = Dataset.load(path)
            if part.meta.get("task") not in (None, cfg.task):
                raise DatasetError(f"{path} holds data of {part.meta['task']}, not {cfg.task}")
            if bool(part.meta.get("arms", False)) != cfg.arms:      # failed motions are in one and not the other
                had = "with" if part.meta.get("arms") else "without"
                raise DatasetError(f"{path} holds data collected {had} the robot arms; this run has --arms "
                                   f"{str(cfg.arms).lower()}: pass --arms {str(not cfg.arms).lower()} or other data")
            parts.append(part.validate(n_actions, features))
    return Dataset.concatenate(parts).validate(n_actions, features)


def collect(job: Job, llm) -> Dataset:
    """The rollout behaviour's data, or the LLM policy's and the expert's mixed by the job's shares."""
    from readjax.critic.collect import collect as rollouts
    cfg, env, shares = job.cfg, job.env, job.shares
    if shares is None:
        return rollouts(env, jax.random.key(cfg.seed), job.episodes, job.coll, task=cfg.task, progress=cfg.progress)
    parts = {}
    if shares["llm"]:
        parts["llm"] = llm_policy_data(cfg, env, Path(cfg.out), llm, job.n_llm)
    if shares["expert"]:
        parts["expert"] = rollouts(env, jax.random.key(cfg.seed), job.episodes,
                                   dataclasses.replace(job.coll, behavior="expert"), task=cfg.task,
                                   progress=cfg.progress)
    return llm_data.mix(parts, shares, seed=cfg.seed)


def check_states(cfg: TrainCriticConfig, env, out: Path, llm) -> tuple[list, str] | None:
    """(states, source): the states of the LLM policy's check episodes (--ranking-llm-episodes of
    them, `llm_data.CHECK_FIRST` on, logged to OUT/llm_check_episodes.jsonl and resumed like the
    data's: `run_llm_episodes`), replayed (`llm_data.replay_states`); None without a ranking check
    or with 0 episodes."""
    n = cfg.ranking_llm_episodes
    if not cfg.ranking_states or not n:
        return None
    path = out / LLM_CHECK_EPISODES
    run_llm_episodes(cfg, env, path, out / LLM_CHECK_REJECTED, llm, n, llm_data.CHECK_FIRST)
    wanted = {llm_data.episode_seed(cfg.seed, llm_data.CHECK_FIRST + j) for j in range(n)}
    records = sorted((r for r in episode_log.load_episodes(path) if r["task"] == cfg.task and int(r["seed"]) in wanted
                      and summary.is_complete(r)), key=lambda r: int(r["seed"]))
    states = llm_data.replay_states(env, records, jax.random.key(cfg.seed), cfg.random_start, cfg.seed)
    return states, f"{len(states)} states of {n} check episodes, {path.name}"


def run_llm_episodes(cfg: TrainCriticConfig, env, path: Path, rejected: Path, llm, n: int, first: int = 0) -> list[dict]:
    """Run the LLM policy's episodes first..first+n-1 not yet complete in `path` (complete ones are
    kept, incomplete ones run again; `llm_data.collect_episodes`); the complete records without
    their steps, a UserError while any stays incomplete."""
    wanted = {llm_data.episode_seed(cfg.seed, first + i) for i in range(n)}

    def records():
        return [r for r in episode_log.scan_episodes(path, rejected) if r["task"] == cfg.task and int(r["seed"]) in wanted]

    planner = methods.make("llm-policy", env, llm)
    ran = llm_data.collect_episodes(env, path, n, lambda seed, start: episode.run_episode(env, planner, seed, start=start),
                                    jax.random.key(cfg.seed), cfg.random_start, cfg.seed,
                                    done={int(r["seed"]) for r in records() if summary.is_complete(r)},
                                    progress=cfg.progress, first=first)
    what = "LLM-policy episodes" if not first else "LLM-policy check episodes"
    print(f"{what}: {ran} run now, {n - ran} already in {path}")
    found = records()
    complete = [r for r in found if summary.is_complete(r)]
    missing = wanted - {int(r["seed"]) for r in complete}
    if missing:
        error = next((summary.first_error(r) for r in found if not summary.is_complete(r)), None)
        raise UserError(f"{len(missing)} of {n} {what} in {path} are incomplete (queries failed for "
                        f"server reasons: {error}); run the same command again to retry them")
    return complete


def llm_policy_data(cfg: TrainCriticConfig, env, out: Path, llm, n: int) -> Dataset:
    """Run the LLM policy's episodes not yet in OUT/llm_episodes.jsonl (`run_llm_episodes`) and read
    them into a Dataset; a UserError while any stays incomplete."""
    from readjax.critic.collect import reward_scale
    from readjax.critic.dataset import Dataset, DatasetError
    path = out / LLM_EPISODES
    complete = run_llm_episodes(cfg, env, path, out / LLM_REJECTED, llm, n)
    n_actions, features = vocabulary(env)
    data = Dataset.from_episodes(path, gamma=cfg.gamma, reward_scale=reward_scale(env), task=cfg.task,
                                 n_actions=n_actions, feature_dim=features)
    if data.meta["episodes"] != n:
        raise DatasetError(f"{path} holds {data.meta['episodes']} complete episodes of {cfg.task}, this run "
                           f"collects {n}: it was written by another run; use another --out")
    data.meta.update(behavior="llm", method="llm-policy", llm=llm.name, simulated=bool(llm.simulated),
                     random_start=cfg.random_start, llm_policy=llm_data.totals(complete))
    return data

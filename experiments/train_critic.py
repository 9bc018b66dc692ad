"""Collect data (unless --data is given), train the ReAd critic, and write DIR/ with the
checkpoint, config.json and metrics.json.

    python -m experiments.train_critic --task overcooked/cramped_room --out runs/critic_cramped
    python -m experiments.train_critic --task sweep/Y3_G3 --out runs/critic_y3g3 --behavior llm \
        --llm openai:MODEL --base-url URL [--llm-episodes N]
    python -m experiments.train_critic --task sweep/Y3_G3 --out DIR --mix llm:50,expert:50 --llm SPEC

Data: a rollout behaviour (--behavior expert | eps-expert | random; the task profile's by
default), the LLM policy's episodes (--behavior llm: appendix F's data-collection planner
`llm-policy`, run by the episode runner from reset_random starts for a --random-start fraction of
the episodes; logged to DIR/llm_episodes.jsonl as each finishes, answers cached in
DIR/llm_cache.sqlite; metrics.json `data_tokens` is what they cost), or a mix of the LLM
policy's and the expert's by sample count (--mix llm:X,expert:Y, `readjax.critic.llm_data.mix`;
--behavior llm is --mix llm:100,expert:0; the expert part is behaviour "expert", the paper's
"optimal policy", --episodes episodes).

--seeds K trains K critics (seeds --seed .. --seed+K-1: their own initialisation, batch order and
held-out split, on one dataset) in one vmapped program (`readjax.critic.seeds`); each is written
to OUT/seed_i/ as a single run's OUT/ is (critic.json, params, action_embeddings.npy,
metrics.json), the mean and spread over seeds to OUT/seeds.json; `readjax.critic.load(OUT,
seed=i)` loads one. With K=1 the run is the single-critic one. Several local devices are used
through jax.sharding (`readjax.sharding`: episodes and batch rows, or the seeds, split over them).

--task takes several names and fnmatch globs over the registered tasks (`--task 'sweep/*'
sort/sort1`): one critic per matching task, one after another in this process, each in OUT/TASK
(one exact name keeps OUT itself), each resumed or left as it is like a single run.

Several processes (hosts) run the same command with `--coordinator HOST:PORT --num-processes N
--process-id I` (or JAX's environment; `readjax.sharding.initialize`): the episodes are collected
split over every process's devices, training is data parallel over all of them (the gradients
averaged across processes, the parameters the same in each), and process 0 writes the files and
wandb. --out must be one folder that every process sees (orbax's multi-host checkpoints need that).

A stopped run started again with the same --out resumes where it stopped (the collected
dataset is reused and training continues from the newest checkpoint); a finished one is left as
it is. Every check that bad input can fail (flags, WANDB_MODE, the task, --data, a different
configuration in --out) runs before config.json is written, so a corrected command is not refused.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Optional

from readjax import wandb_log
from readjax.config import arg, flag, guard, lazy_import, parse, validate
from readjax.jsonio import plain, save_json
from readjax.errors import UserError
from readjax.names import Behavior
from readjax.planning import episode_log, summary
from readjax.planning.llm import SPEC_HELP, make as make_llm
from readjax.wandb_log import WandbMode

# Imported at their first use (and readjax.envs and readjax.critic's classes in the functions that use
# them): they import jax (seconds), which --help does not need.
jax = lazy_import("jax")
compilation_cache, sharding = lazy_import("readjax.compilation_cache"), lazy_import("readjax.sharding")
agreement, llm_data = lazy_import("readjax.critic.agreement"), lazy_import("readjax.critic.llm_data")
score, seeds_lib = lazy_import("readjax.critic.score"), lazy_import("readjax.critic.seeds")
text_encoder, quality = lazy_import("readjax.critic.text_encoder"), lazy_import("readjax.critic.quality")
episode, methods = lazy_import("readjax.planning.episode"), lazy_import("readjax.planning.methods")
if TYPE_CHECKING:
    from readjax.critic.collect import CollectConfig
    from readjax.critic.dataset import Dataset
    from readjax.critic.model import ModelConfig
    from readjax.critic.train import TrainConfig


@dataclasses.dataclass(frozen=True)
class TrainCriticConfig:
    """Train a ReAd critic: one head per agent subset, Monte-Carlo return regression."""

    task: str | tuple[str, ...]          # the task, e.g. overcooked/cramped_room (readjax.envs.names()), or several names and globs ('sweep/*' sort/sort1): a critic each, in OUT/TASK
    out: str                             # the run's folder: checkpoints, critic.json, config.json, metrics.json
    behavior: Optional[Behavior] = None  # the data's rollout policy; default: the task profile's (expert on Overcooked, else eps-expert); llm: the LLM policy
    mix: Optional[str] = None            # llm:X,expert:Y: percent of the samples from the LLM policy and from the expert
    llm: Optional[str] = arg(None, help=f"the LLM policy's backend: {SPEC_HELP} (needed when the LLM part has a share)")
    base_url: Optional[str] = None       # the LLM's OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1
    llm_episodes: Optional[int] = arg(None, lo=1, hi=1_000_000, help="LLM-policy episodes; default: the paper's trajectory count for the task")
    arms: bool = False                  # the tabletop task with its robot arms (docs/arms.md): every collected joint action is planned by the arms, a failed motion leaves the state as it was; the critic then scores only tasks with arms (evaluate --arms true). Slow: the host planner steps one environment at a time, for the data and the sign check's rollouts (pass small --agreement-states / --agreement-rollouts; its rate: docs/arms.md)
    # The defaults of CollectConfig, TrainConfig and ModelConfig, written out: their modules import jax
    # (tests/test_cli.py checks that they are equal).
    eps: float = arg(0.2, lo=0.0, hi=1.0, help="eps-expert: the chance that an agent acts at random instead")
    random_start: float = arg(0.5, lo=0.0, hi=1.0, help="the fraction of episodes started from reset_random")
    explore: float = arg(1.0, lo=0.0, hi=1.0, help="the fraction of episodes with one uniformly random joint action")
    episodes: Optional[int] = arg(None, lo=1, hi=100_000_000, help="collected episodes; default: the task profile's (300,000 on Overcooked, else 2,000)")
    data: tuple[str, ...] = ()          # .npz datasets or episodes.jsonl logs to train on; no collection then
    gamma: float = arg(0.8, lo=0.0, hi=1.0, lo_open=True, help="the discount of the Monte-Carlo returns")
    steps: int = arg(900_000, lo=1, help="training iterations (the paper's 9e5)")
    batch: int = arg(32, lo=1, hi=1_000_000, help="samples per step (the paper's 32)")
    lr: float = arg(1e-3, lo=0.0, lo_open=True, hi=1.0, help="Adam's learning rate (the paper's 1e-3)")
    lr_schedule: Literal["constant", "cosine"] = "cosine"   # cosine: decayed to 0 over --steps
    chunk: Optional[int] = arg(None, lo=1, help="steps per jitted call (progress, logging and model-selection granularity); default min(10,000, max(100, steps / 20))")
    checkpoint_seconds: float = arg(60.0, lo=0.0, help="wall seconds between checkpoints; 0: every chunk")
    hidden: int = arg(256, lo=1, hi=65536, help="units per hidden layer (the paper's 256)")
    depth: int = arg(1, lo=1, hi=16, help="hidden layers (the paper's 1)")
    held_out: float = arg(0.1, lo=0.0, hi=0.9, lo_open=True, help="the fraction of episodes kept out for MSE / R^2")
    fused: bool = False                 # GPU: all heads' forward + backward in one Pallas kernel
    seed: int = arg(0, lo=0, help="the seed of collection, split and training")
    seeds: int = arg(1, lo=1, hi=4096, help="critics trained in one vmapped program, seeds --seed .. --seed+K-1 on one dataset (OUT/seed_i, OUT/seeds.json)")
    agreement_states: int = arg(512, lo=1, help="states of the advantage-sign check against Monte-Carlo rollouts")
    agreement_rollouts: int = arg(32, lo=1, help="Monte-Carlo rollouts per state and action of that check")
    wandb_mode: WandbMode = "offline"   # $WANDB_MODE wins when set
    wandb_project: str = "readjax"      # the wandb project of the run
    progress: bool = True               # progress bars (false: quiet, e.g. in CI logs)
    coordinator: Optional[str] = None   # several processes: process 0's HOST:PORT, the same in every process (default: $JAX_COORDINATOR_ADDRESS)
    num_processes: Optional[int] = arg(None, lo=1, hi=65_536, help="processes (hosts) running this command together; default: JAX's cluster detection (srun, mpirun), else 1")
    process_id: Optional[int] = arg(None, lo=0, hi=65_535, help="this process's index, 0 .. --num-processes - 1 (process 0 writes the files)")

    def __post_init__(self):
        validate(self)
        if self.process_id is not None and self.num_processes is not None and self.process_id >= self.num_processes:
            raise UserError(f"--process-id {self.process_id} must be below --num-processes {self.num_processes}")
        if self.mix is not None and self.behavior is not None:
            raise UserError("--behavior and --mix both choose the data: pass one (--behavior llm is --mix "
                            "llm:100,expert:0)")
        shares = self.shares()
        if shares is not None and self.data:
            raise UserError("--data trains on the given files, --behavior llm and --mix collect data: pass one or the other")
        if shares is not None and shares["llm"] and not self.llm:
            asked = "--behavior llm" if self.mix is None else f"--mix {self.mix}"
            raise UserError(f"{asked} collects LLM-policy episodes: pass --llm SPEC (e.g. --llm noisy-oracle:eps=0.3, "
                            f"or --llm openai:MODEL --base-url URL)")

    def shares(self) -> dict[str, int] | None:
        """The data's parts by percent of the samples ({"llm": X, "expert": Y}); None: one rollout
        behaviour (--behavior other than llm, or the profile's)."""
        if self.mix is not None:
            return llm_data.parse_mix(self.mix)
        return {"llm": 100, "expert": 0} if self.behavior == "llm" else None


class ConfigMismatch(UserError, ValueError):
    """--out holds a run of another configuration (config.json); the message names the flags."""


def _vocabulary(env) -> tuple[list[int], int]:
    """(each agent's number of actions, the number of state features) of the task."""
    return [len(env.action_names(i)) for i in range(env.n_agents)], score.feature_dim(env)


def _load_data(cfg: TrainCriticConfig, env) -> Dataset:
    """The --data files, each checked against the task (DatasetError names the file and the row)."""
    from readjax.critic.collect import reward_scale
    from readjax.critic.dataset import Dataset, DatasetError
    n_actions, features = _vocabulary(env)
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


def wandb_mode(cfg: TrainCriticConfig) -> str:
    return wandb_log.wandb_mode(cfg.wandb_mode)


MISSING = {"seeds": 1, "arms": False}    # fields a config.json leaves out at their defaults (or that predate them)
PROCESSES = ("coordinator", "num_processes", "process_id")   # where the run is, not what: never in config.json
GLOB = "*?["              # a --task with one of these is an fnmatch pattern
# Where a run is or how it shows itself, not what its critic is; steps too under a constant learning
# rate (a stopped run may go on for more), never under the cosine schedule laid over the whole run.
FREE = ("out", "progress", "wandb_mode", "chunk", "checkpoint_seconds", "fused", "agreement_states",
        "agreement_rollouts")


def _free(lr_schedule: str) -> tuple[str, ...]:
    return FREE + (("steps",) if lr_schedule == "constant" else ())


def identity(config: dict, drop=()) -> dict:
    """What a run's critic is, from its config (config.json, or the flags as a dict): the fields but
    FREE, PROCESSES and `drop`, with the defaults they stand for written out, so that two spellings of
    one configuration are one run (resumable into each other, and found by `find_run`): --llm-episodes
    left out is the task's paper count; --behavior llm is --mix llm:100,expert:0; expert data is the
    expert's with or without --mix llm:0,expert:100 (the mix of one part keeps every row in order);
    --episodes left out is the task profile's; --llm and --base-url do not matter without an LLM share.
    A config of an unknown task or an unreadable --mix is compared as it is."""
    import readjax.envs
    c = {**MISSING, **{k: v for k, v in plain(dict(config)).items() if k not in FREE + PROCESSES + tuple(drop)}}
    task = c.get("task")
    if isinstance(task, list) and len(task) == 1:
        c["task"] = task = task[0]
    try:
        prof = readjax.envs.profile(task)
        mix, behavior = c.get("mix"), c.get("behavior")
        shares = (llm_data.parse_mix(mix) if mix is not None else {"llm": 100, "expert": 0} if behavior == "llm"
                  else {"llm": 0, "expert": 100} if (behavior or prof.behavior) == "expert" else None)
    except (KeyError, TypeError, ValueError):      # UserError is a ValueError
        return c
    if not c.get("data"):                 # --data files: the data is theirs, no behaviour or mix applies
        c.pop("mix", None)
        c["behavior"] = shares if shares is not None else (behavior or prof.behavior)
        if c.get("episodes") is None:
            c["episodes"] = prof.episodes
    if shares is not None and shares["llm"]:
        if c.get("llm_episodes") is None:
            c["llm_episodes"] = prof.paper_episodes.get(task)
    else:
        for k in ("llm", "base_url", "llm_episodes"):
            c.pop(k, None)
    return c


def find_run(root: Path, cfg: TrainCriticConfig) -> Path | None:
    """A finished run of cfg's identity in cfg.out or anywhere under `root` (folders in sorted order,
    checkpoints not searched), else None: how experiments.reproduce reuses the critics of a
    `train_critic --task GLOB` run wherever their folders are and however their flags were spelled."""
    import os
    want = identity(dataclasses.asdict(cfg))
    dirs = [Path(cfg.out)]
    for top, subdirs, files in os.walk(root):
        subdirs[:] = sorted(d for d in subdirs if d != "checkpoints" and not d.startswith("."))
        if "config.json" in files:
            dirs.append(Path(top))
    for d in dict.fromkeys(dirs):
        try:
            old = json.loads((d / "config.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(old, dict) and identity(old) == want and _finished(d, cfg) is not None:
            return d
    return None


def _patterns(task: str | tuple[str, ...]) -> tuple[str, ...]:
    return (task,) if isinstance(task, str) else tuple(task)


def several(task: str | tuple[str, ...]) -> bool:
    """Whether --task names a set of tasks (several names, or a glob): each critic then goes to
    OUT/TASK. One exact name keeps OUT itself, as before --task took several."""
    patterns = _patterns(task)
    return len(patterns) != 1 or any(c in patterns[0] for c in GLOB)


def task_names(task: str | tuple[str, ...]) -> list[str]:
    """The tasks --task names: exact names as given (an unknown one is refused by readjax.envs.make),
    each glob's matches among the registered tasks in their order, each task once. A glob that
    matches nothing is a UserError listing the registered tasks."""
    import readjax.envs
    registered, names = readjax.envs.names(), []
    for pattern in _patterns(task):
        found = readjax.envs.match(pattern) if any(c in pattern for c in GLOB) else [pattern]
        if not found:
            raise UserError(f"--task {pattern!r} matches no registered task; the tasks are {', '.join(registered)}")
        names += [t for t in found if t not in names]
    return names


def _check_config(out: Path, config: dict, resumable: dict) -> None:
    """ConfigMismatch when `out` holds a run of another configuration (a resumable field differs)."""
    path = out / "config.json"
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as e:
        raise ConfigMismatch(f"{path} cannot be read ({type(e).__name__}: {e}); it is not the config.json of a "
                             f"train_critic run: use another --out") from e
    resumable = plain(resumable)
    old = {**MISSING, **old}
    drop = ("steps",) if resumable.get("lr_schedule") == "constant" else ()
    if identity(old, drop) == identity(resumable, drop):     # one configuration, maybe spelled another way
        return
    diff = {k: (old.get(k), v) for k, v in resumable.items() if v != old.get(k)}
    if diff:
        shown = "; ".join(f"{flag(k)} {a!r} there, {b!r} now" for k, (a, b) in diff.items())
        raise ConfigMismatch(f"{path} holds a run with another configuration ({shown}): use another --out, "
                             f"or the same flags to resume that run")


def _finished(out: Path, cfg: TrainCriticConfig) -> dict | None:
    """The metrics (--seeds K: seeds.json) of a finished run in `out` (critic.json and metrics.json
    written, the newest checkpoint at --steps), else None."""
    from readjax.critic.checkpoint import TrainCheckpoints
    if cfg.seeds > 1:     # --seeds K: seeds.json and every seed_i's critic.json and metrics.json
        summary_file = out / seeds_lib.SUMMARY
        files = [summary_file] + [seeds_lib.seed_dir(out, i) / name for i in range(cfg.seeds)
                                  for name in ("metrics.json", "critic.json")]
    else:
        summary_file = out / "metrics.json"
        files = [summary_file, out / "critic.json"]
    if not (all(f.exists() for f in files) and (out / "checkpoints").is_dir()):
        return None
    try:
        metrics = json.loads(summary_file.read_text())
    except (OSError, ValueError):
        return None
    ckpt = TrainCheckpoints(out)
    try:
        latest = ckpt.latest()
    finally:
        ckpt.close()
    if not isinstance(metrics, dict) or latest != cfg.steps or metrics.get("train_steps") != cfg.steps:
        return None
    return metrics


def _previous_metrics(out: Path) -> dict:
    try:
        old = json.loads((out / "metrics.json").read_text())
        return old if isinstance(old, dict) else {}
    except (OSError, ValueError):
        return {}


def _wandb(cfg: TrainCriticConfig, mode: str):
    return wandb_log.critic_run(mode, cfg.wandb_project, cfg.out, dataclasses.asdict(cfg), cfg.task)


def main(argv: list[str] | None = None) -> dict:
    """One critic's metrics (--seeds K: the summary over seeds); with several tasks, {task: those}."""
    cfg = parse(TrainCriticConfig, argv, description=__doc__.split("\n")[0])
    processes = sharding.initialize(cfg.coordinator, cfg.num_processes, cfg.process_id)   # before any JAX computation
    mode = wandb_mode(cfg)      # before anything slow: a bad WANDB_MODE would fail after the collection
    compilation_cache.enable()
    if processes > 1 and cfg.seeds > 1:
        raise UserError(f"--seeds {cfg.seeds} runs in one process only for now (each seed's critic is gathered on "
                        f"one process); train the seeds with --seed S one after another, or in one process")
    if processes > 1 and (cfg.shares() or {}).get("llm"):
        raise UserError("LLM-policy episodes are collected in one process: collect them with one process "
                        "(--behavior llm / --mix), then train with --data DIR/llm_episodes.jsonl across processes")
    if not several(cfg.task):
        return _prepare(cfg, mode)()
    if cfg.data:
        raise UserError(f"--data holds one task's data: pass one --task with it, not {' '.join(_patterns(cfg.task))}")
    names = task_names(cfg.task)
    # Every task's checks first, so that a bad flag or --out is refused before any critic trains.
    runs = {t: _prepare(dataclasses.replace(cfg, task=t, out=str(Path(cfg.out) / t)), mode) for t in names}
    print(f"{len(names)} tasks: {', '.join(names)}")
    results = {}
    for i, (t, run) in enumerate(runs.items()):
        print(f"[{i + 1}/{len(names)}] {t} -> {Path(cfg.out) / t}")
        results[t] = run()
    print(f"{len(names)} critics in {cfg.out}/: " + "; ".join(
        f"{t} sign agreement {_summary_value(m.get('sign_agreement'))}{_gate_text(m)}" for t, m in results.items()))
    return results


def _gate_text(m: dict) -> str:
    q = m.get("quality")
    return "" if not isinstance(q, dict) else (" (gate passed)" if q.get("passed") else " (GATE FAILED)")


def _summary_value(v) -> str:
    value = v["mean"] if isinstance(v, dict) else v        # --seeds K: the mean over seeds
    return "n/a" if value is None else f"{value:.3f}"


def _prepare(cfg: TrainCriticConfig, mode: str):
    """Every check of one task's run that bad input can fail, before anything is written; returns
    the run (a function: train and write, or say that the run in --out is complete)."""
    import readjax.envs
    from readjax.critic.collect import CollectConfig
    from readjax.critic.dataset import Dataset
    env = readjax.envs.make_task(cfg.task, arms=cfg.arms)    # a task without arms is refused with --arms true
    out = Path(cfg.out)
    config = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in PROCESSES}
    for k, v in MISSING.items():      # a config.json is what it was before --seeds and --arms unless they are used
        if config[k] == v:
            del config[k]
    # A stopped run may be continued for more steps only under a constant learning rate (a cosine
    # schedule is laid over the whole run).
    # out: a moved run resumes; the agreement check reads the critic, it does not change it.
    written = dict(config, **{k: getattr(cfg, k) for k in MISSING})       # every field compared, those left out too
    _check_config(out, config, {k: v for k, v in written.items() if k not in _free(cfg.lr_schedule)})
    done = _finished(out, cfg)
    if done is not None:
        def complete() -> dict:
            _gate_finished(env, out, cfg.seeds)
            kept = "critic.json and metrics.json" if cfg.seeds == 1 else f"seed_0 .. seed_{cfg.seeds - 1} and seeds.json"
            print(f"the run in {out} is complete ({cfg.steps} steps; {kept} kept as they are); "
                  f"use another --out to train another critic")
            return _finished(out, cfg)
        return complete

    shares = cfg.shares()
    behavior = _behavior_name(cfg, env, shares)
    episodes = cfg.episodes if cfg.episodes is not None else env.profile.episodes   # 0 is refused by its range
    n_llm = cfg.llm_episodes if cfg.llm_episodes is not None else env.profile.paper_episodes.get(cfg.task)
    coll = CollectConfig(_rollout_behavior(behavior, shares), cfg.eps, cfg.random_start, cfg.explore, cfg.gamma)
    data_file = out / "dataset.npz"
    if not cfg.data and not data_file.exists():
        if shares is None or not shares["llm"]:
            llm_data.check_episodes(episodes, cfg.held_out, "--episodes")
        elif n_llm is None:
            raise UserError(f"{cfg.task} has no paper trajectory count to default to: pass --llm-episodes N")
        elif not shares["expert"]:
            llm_data.check_episodes(n_llm, cfg.held_out, "--llm-episodes")
    if cfg.fused and not (cfg.depth == 1 and all(n >= 16 and n & (n - 1) == 0 for n in (cfg.batch, cfg.hidden))):
        raise UserError(f"--fused true needs --depth 1 and power-of-two --batch and --hidden >= 16; got depth "
                        f"{cfg.depth}, batch {cfg.batch}, hidden {cfg.hidden}")

    def start() -> dict:
        # Data: given files, the dataset of a stopped run (read here: one task's at a time), or a fresh
        # collection (after config.json, which is written only once the data given has passed its checks).
        t0 = time.perf_counter()
        data = None
        if cfg.data:
            data = _load_data(cfg, env).check_split(cfg.held_out)
        elif data_file.exists():
            data = Dataset.load(data_file).validate(*_vocabulary(env)).check_split(cfg.held_out)
        table = text_encoder.action_table(env)
        main_process = sharding.is_main()       # several processes: process 0 writes, every one computes
        if main_process:
            out.mkdir(parents=True, exist_ok=True)
        llm = None
        if data is None and shares is not None and shares["llm"]:     # a bad spec is refused before config.json
            llm = make_llm(cfg.llm, base_url=cfg.base_url, cache=out / LLM_CACHE)
        run = _wandb(cfg, mode) if main_process else None
        if main_process:
            save_json(out / "config.json", config)       # the run starts here: every check of the input has passed
        try:
            if data is None:
                data = _collect(cfg, env, out, coll, episodes, shares, llm, n_llm)
                if cfg.arms:
                    data.meta["arms"] = True    # dataset.npz says so: --data refuses it for a run without arms
                if main_process:
                    data.save(data_file)
                data.validate(*_vocabulary(env)).check_split(cfg.held_out)
            return _train(cfg, env, out, data, table, run, coll, behavior, t0)
        except BaseException:
            wandb_log.fail(run)
            raise

    return start


def _behavior_name(cfg: TrainCriticConfig, env, shares: dict | None) -> str:
    """What the data is, as critic.json and the printout name it: a rollout behaviour, "llm",
    or "mix llm:X,expert:Y"."""
    if shares is None:
        return cfg.behavior if cfg.behavior is not None else env.profile.behavior
    if not shares["expert"]:
        return "llm"
    return "expert" if not shares["llm"] else f"mix llm:{shares['llm']},expert:{shares['expert']}"


def _rollout_behavior(behavior: str, shares: dict | None) -> str:
    """The rollout policy of the sign-agreement check's Monte-Carlo returns: the data's own, else
    (LLM data, which JAX cannot roll out) eps-expert at --eps as its stand-in."""
    return "eps-expert" if shares is not None and shares["llm"] else behavior


def _collect(cfg: TrainCriticConfig, env, out: Path, coll: CollectConfig, episodes: int, shares: dict | None,
             llm, n_llm: int | None) -> Dataset:
    """The rollout behaviour's data, or the LLM policy's and the expert's mixed by `shares`."""
    from readjax.critic.collect import collect
    if shares is None:
        return collect(env, jax.random.key(cfg.seed), episodes, coll, task=cfg.task, progress=cfg.progress)
    parts = {}
    if shares["llm"]:
        parts["llm"] = _llm_policy_data(cfg, env, out, llm, n_llm)
    if shares["expert"]:
        parts["expert"] = collect(env, jax.random.key(cfg.seed), episodes,
                                  dataclasses.replace(coll, behavior="expert"), task=cfg.task, progress=cfg.progress)
    return llm_data.mix(parts, shares, seed=cfg.seed)


LLM_EPISODES, LLM_REJECTED, LLM_CACHE = "llm_episodes.jsonl", "llm_episodes.rejected.jsonl", "llm_cache.sqlite"


def _llm_policy_data(cfg: TrainCriticConfig, env, out: Path, llm, n: int) -> Dataset:
    """Run the LLM policy's episodes not yet in OUT/llm_episodes.jsonl (complete ones are kept,
    incomplete ones run again) and read them into a Dataset; a UserError while any stays incomplete."""
    from readjax.critic.collect import reward_scale
    from readjax.critic.dataset import Dataset, DatasetError
    path, rejected = out / LLM_EPISODES, out / LLM_REJECTED
    wanted = {llm_data.episode_seed(cfg.seed, i) for i in range(n)}

    def records():
        return [r for r in episode_log.scan_episodes(path, rejected) if r["task"] == cfg.task and int(r["seed"]) in wanted]

    planner = methods.make("llm-policy", env, llm)
    ran = llm_data.collect_episodes(env, path, n, lambda seed, start: episode.run_episode(env, planner, seed, start=start),
                              jax.random.key(cfg.seed), cfg.random_start, cfg.seed,
                              done={int(r["seed"]) for r in records() if summary.is_complete(r)}, progress=cfg.progress)
    print(f"LLM-policy episodes: {ran} run now, {n - ran} already in {path}")
    found = records()
    complete = [r for r in found if summary.is_complete(r)]
    missing = wanted - {int(r["seed"]) for r in complete}
    if missing:
        error = next((summary.first_error(r) for r in found if not summary.is_complete(r)), None)
        raise UserError(f"{len(missing)} of {n} LLM-policy episodes in {path} are incomplete (queries failed for "
                        f"server reasons: {error}); run the same command again to retry them")
    n_actions, features = _vocabulary(env)
    data = Dataset.from_episodes(path, gamma=cfg.gamma, reward_scale=reward_scale(env), task=cfg.task,
                                 n_actions=n_actions, feature_dim=features)
    if data.meta["episodes"] != n:
        raise DatasetError(f"{path} holds {data.meta['episodes']} complete episodes of {cfg.task}, this run "
                           f"collects {n}: it was written by another run; use another --out")
    data.meta.update(behavior="llm", method="llm-policy", llm=llm.name, simulated=bool(llm.simulated),
                     random_start=cfg.random_start, llm_policy=llm_data.totals(complete))
    return data


def _train(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, run, coll: CollectConfig,
           behavior: str, t0: float) -> dict:
    """Train, save the critic, check its advantage signs, write metrics."""
    from readjax.critic.model import ModelConfig
    from readjax.critic.train import TrainConfig, fit, train_fit
    rate = data.meta.get("success_rate", data.meta.get("llm_policy", {}).get("success_rate"))
    print(f"dataset: {len(data)} steps from {data.meta.get('episodes')} episodes ({behavior}, success rate "
          f"{'n/a' if rate is None else f'{rate:.2f}'})")

    log = (lambda d: run.log(d)) if run else None
    train_cfg = TrainConfig(lr=cfg.lr, lr_schedule=cfg.lr_schedule, batch=cfg.batch, steps=cfg.steps, chunk=cfg.chunk,
                            checkpoint_seconds=cfg.checkpoint_seconds, held_out=cfg.held_out, seed=cfg.seed,
                            fused=cfg.fused)
    model_cfg = ModelConfig(hidden=cfg.hidden, depth=cfg.depth)
    if cfg.seeds > 1:
        return _train_seeds(cfg, env, out, data, table, run, coll, behavior, t0, train_cfg, model_cfg, rate)
    params, metrics = fit(data, table, model_cfg, train_cfg, out, log=log, progress=cfg.progress)

    metrics = _save_and_check(cfg, env, out, data, table, params, metrics, coll, behavior, model_cfg, cfg.seed, t0)
    old = _previous_metrics(out)
    if metrics.get("final_loss") is None and old.get("train_steps") == metrics["train_steps"]:
        metrics["final_loss"] = old.get("final_loss")    # a rerun that trained no step keeps the run's loss
    if sharding.is_main():
        save_json(out / "metrics.json", metrics)
    if run:
        wandb_log.finish_critic(run, out, data, train_fit(params, data, table, cfg.held_out, cfg.seed), metrics, rate)
    print(f"held-out R^2 per head (V ... joint Q): {[round(r, 3) for r in metrics['r2']]}")
    print(f"advantage-sign agreement with Monte-Carlo: {metrics['sign_agreement']} "
          f"({metrics['pairs_with_sign']} of {metrics['pairs']} pairs have a sign)")
    if sharding.is_main():     # several processes: the others computed the same, they wrote nothing
        print(f"wrote {out}/ (critic.json, params, checkpoints, config.json, metrics.json)")
    return metrics


def _save_and_check(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, params, metrics: dict,
                    coll: CollectConfig, behavior: str, model_cfg: ModelConfig, seed: int, t0: float) -> dict:
    """Save the critic of `seed` into `out`, run its advantage-sign check, complete its metrics."""
    from readjax.critic.collect import reward_scale
    meta = dict(score.task_config(env), gamma=cfg.gamma, model=dataclasses.asdict(model_cfg),
                feature_dim=int(data.features.shape[1]), encoder=text_encoder.MODEL_NAME,
                reward_scale=reward_scale(env), behavior=behavior)
    _save_critic(out, params, table, meta)
    critic = score.load(out, env)
    check = agreement.sign_agreement(critic, coll, jax.random.key(seed + 7), cfg.agreement_states,
                                     cfg.agreement_rollouts, progress=cfg.progress)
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
    metrics["quality"] = _gate(env, out, metrics)
    return metrics


def _gate(env, out: Path, metrics: dict) -> dict:
    """The critic's quality record (readjax.critic.quality), stored in its critic.json; a WARNING
    line on stderr when it fails."""
    q = quality.record(metrics, env.profile.gate_r2, env.profile.gate_sign_agreement)
    if sharding.is_main():
        quality.store(out, q)
    line = quality.warning(env.name, str(out), q)
    if line:
        print(line, file=sys.stderr)
    return q


def _gate_finished(env, out: Path, seeds: int) -> None:
    """A finished run trained before the gate existed gets its record from its metrics.json."""
    for d in [out] if seeds == 1 else [seeds_lib.seed_dir(out, i) for i in range(seeds)]:
        if "quality" not in json.loads((d / "critic.json").read_text()):
            metrics = json.loads((d / "metrics.json").read_text())
            metrics["quality"] = _gate(env, d, metrics)
            save_json(d / "metrics.json", metrics)


def _save_critic(out: Path, params, table, meta: dict) -> None:
    """`score.save` by process 0. Orbax's save of the params is collective across processes: the
    others join it (writing nothing: host arrays are written by process 0) and then wait until the
    critic is whole, since every process loads it for the sign check."""
    if sharding.is_main():
        score.save(out, params, table, meta)
    else:
        from readjax.critic import checkpoint
        checkpoint.save_params(out / "params", params)
    sharding.barrier("critic saved")


def _train_seeds(cfg: TrainCriticConfig, env, out: Path, data: Dataset, table, run, coll: CollectConfig,
                 behavior: str, t0: float, train_cfg: TrainConfig, model_cfg: ModelConfig, rate) -> dict:
    """--seeds K: the K critics in one program, each saved and checked into OUT/seed_i; OUT/seeds.json."""
    values = seeds_lib.seed_values(cfg.seed, cfg.seeds)
    log = (lambda d: run.log(d)) if run else None
    params, metrics = seeds_lib.fit_seeds(data, table, model_cfg, train_cfg, values, out, log=log,
                                          progress=cfg.progress)
    for i, (p, m) in enumerate(zip(params, metrics)):
        d = seeds_lib.seed_dir(out, i)
        old = _previous_metrics(d)
        m = _save_and_check(cfg, env, d, data, table, p, m, coll, behavior, model_cfg, values[i], t0)
        if m.get("final_loss") is None and old.get("train_steps") == m["train_steps"]:
            m["final_loss"] = old.get("final_loss")
        save_json(d / "metrics.json", m)
        metrics[i] = m
        print(f"seed {values[i]} ({d}): held-out R^2 per head {[round(r, 3) for r in m['r2']]}, advantage-sign "
              f"agreement {m['sign_agreement']} ({m['pairs_with_sign']} of {m['pairs']} pairs have a sign)")
    summary = seeds_lib.summary(metrics, values)
    summary.update(wall_seconds=time.perf_counter() - t0, device=jax.devices()[0].device_kind,
                   devices=sharding.size())
    save_json(out / seeds_lib.SUMMARY, summary)
    if run:
        run.summary.update({f"seeds/{k}_mean": v["mean"] for k, v in summary.items()
                            if isinstance(v, dict) and isinstance(v.get("mean"), float)})
        from readjax.critic.train import train_fit
        wandb_log.finish_critic(run, seeds_lib.seed_dir(out, 0), data,
                                train_fit(params[0], data, table, cfg.held_out, values[0]), metrics[0], rate)
    sa = summary.get("sign_agreement")
    print(f"over {cfg.seeds} seeds: joint-head R^2 {summary['r2']['mean'][-1]:.3f} +- {summary['r2']['std'][-1]:.3f}"
          + (f", sign agreement {sa['mean']:.3f} +- {sa['std']:.3f} (min {sa['min']:.3f})" if sa else ""))
    print(f"wrote {out}/ (seed_0 .. seed_{cfg.seeds - 1}, seeds.json, checkpoints, config.json)")
    return summary


if __name__ == "__main__":
    guard(main)

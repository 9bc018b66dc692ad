"""A train_critic run's folder and what it is: the configuration it records (config.json), the
identity two spellings of one configuration share, the check that --out holds no run of another
configuration, a finished run's detection, a run of the same identity found anywhere under a
folder, and the tasks a --task of names and globs stands for.

Jax-free at import (a command's --help imports it); readjax.envs and the checkpoints are imported
by the functions that use them."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from readjax.config import flag, lazy_import
from readjax.errors import UserError
from readjax.jsonio import plain

llm_data, seeds_lib = lazy_import("readjax.critic.llm_data"), lazy_import("readjax.critic.seeds")
dataset = lazy_import("readjax.critic.dataset")
if TYPE_CHECKING:
    from readjax.critic.config import TrainCriticConfig

MISSING = {"seeds": 1, "arms": False, "patience": None, "refused_as_wait": False, "explore_legal": 0.0,
           "ranking_states": 0, "ranking_candidates": 6, "ranking_rollouts": 16, "ranking_llm_episodes": 16}    # fields a config.json leaves out at their defaults (or that predate them)
PROCESSES = ("coordinator", "num_processes", "process_id", "jobs")   # where the run is, not what: never in config.json
DATASET = "dataset.npz"   # a run's collected data, reused when it is started again
GLOB = "*?["              # a --task with one of these is an fnmatch pattern
# Where a run is or how it shows itself, not what its critic is; steps too under a constant learning
# rate (a stopped run may go on for more), never under the cosine schedule laid over the whole run.
# Not --chunk: it is the model selection's granularity (which step can be kept).
FREE = ("out", "progress", "wandb_mode", "checkpoint_seconds", "fused", "agreement_states",
        "agreement_rollouts", "ranking_llm_episodes")


class ConfigMismatch(UserError, ValueError):
    """--out holds a run of another configuration (config.json); the message names the flags."""


def free(lr_schedule: str) -> tuple[str, ...]:
    """The fields a stopped run may change when it is started again (FREE; steps too under a
    constant learning rate)."""
    return FREE + (("steps",) if lr_schedule == "constant" else ())


def identity(config: dict, drop=()) -> dict:
    """What a run's critic is, from its config (config.json, or the flags as a dict): the fields but
    FREE, PROCESSES and `drop`, with the defaults they stand for written out, so that two spellings of
    one configuration are one run (resumable into each other, and found by `find_run`): --llm-episodes
    left out is the task's paper count; --behavior llm is --mix llm:100,expert:0; expert data is the
    expert's with or without --mix llm:0,expert:100 (the mix of one part keeps every row in order);
    --episodes left out is the task profile's count for the task (`episodes_for`; config.json
    records the count since; `recorded` reads an older one's from its dataset), as are --chunk (where the profile sets `select_every`),
    --refused-as-wait and --explore-legal; --episodes and --explore-legal do not matter without an
    expert share, nor --llm and --base-url without an LLM share.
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
    if c.get("chunk") is None and prof.select_every is not None:
        c["chunk"] = prof.select_every
    if not c.get("data"):                 # --data files: the data is theirs, no behaviour or mix applies
        c.pop("mix", None)
        for name in ("refused_as_wait", "explore_legal"):
            if c.get(name) is None:
                c[name] = getattr(prof, name)
        c["behavior"] = shares if shares is not None else (behavior or prof.behavior)
        if shares is not None and not shares["expert"]:
            c.pop("explore_legal", None)      # LLM-policy episodes take no exploring action
            c.pop("episodes", None)           # nor are they the behaviour policy's episodes
        elif c.get("episodes") is None:
            c["episodes"] = prof.episodes_for(task)
    else:                                 # collection's option: no part of given data
        c.pop("refused_as_wait", None)
        c.pop("explore_legal", None)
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
    want = identity(dataclasses.asdict(cfg))
    dirs = [Path(cfg.out)]
    for top, subdirs, files in os.walk(root):
        subdirs[:] = sorted(d for d in subdirs if d != "checkpoints" and not d.startswith("."))
        if "config.json" in files:
            dirs.append(Path(top))
    for d in dict.fromkeys(dirs):
        try:
            old = recorded(d)
        except (OSError, ValueError):
            continue
        if isinstance(old, dict) and identity(old) == want and finished(d, cfg) is not None:
            return d
    return None


def recorded(out: Path):
    """The config.json in `out` (json.loads' value, a dict when it is a run's), a run's with the count of
    episodes it collected written in where --episodes was left out: config.json records the profile's
    count since the profiles' counts could change, an older one leaves it null, and its dataset.npz
    says what null stood for (none there: nothing was collected, null stays the profile's)."""
    old = json.loads((out / "config.json").read_text())
    if isinstance(old, dict) and old.get("episodes") is None and not old.get("data"):
        n = dataset.collected_episodes(out / DATASET)
        if n is not None:
            old["episodes"] = n
    return old


def patterns(task: str | tuple[str, ...]) -> tuple[str, ...]:
    """--task as a tuple of names and globs."""
    return (task,) if isinstance(task, str) else tuple(task)


def several(task: str | tuple[str, ...]) -> bool:
    """Whether --task names a set of tasks (several names, or a glob): each critic then goes to
    OUT/TASK. One exact name keeps OUT itself, as before --task took several."""
    given = patterns(task)
    return len(given) != 1 or any(c in given[0] for c in GLOB)


def task_names(task: str | tuple[str, ...]) -> list[str]:
    """The tasks --task names: exact names as given (an unknown one is refused by readjax.envs.make),
    each glob's matches among the registered tasks in their order, each task once. A glob that
    matches nothing is a UserError listing the registered tasks."""
    import readjax.envs
    registered, names = readjax.envs.names(), []
    for pattern in patterns(task):
        found = readjax.envs.match(pattern) if any(c in pattern for c in GLOB) else [pattern]
        if not found:
            raise UserError(f"--task {pattern!r} matches no registered task; the tasks are {', '.join(registered)}")
        names += [t for t in found if t not in names]
    return names


def config_record(cfg: TrainCriticConfig, episodes: int | None = None) -> dict:
    """What config.json holds: the fields but PROCESSES, and those of MISSING only where they are
    used (a config.json is what it was before --seeds and --arms unless they are used); `episodes`,
    the count the run collects (the profile's where --episodes is left out), where it collects the
    behaviour policy's episodes (no --data, an expert share if a mix)."""
    config = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in PROCESSES}
    shares = cfg.shares()
    if episodes is not None and not cfg.data and (shares is None or shares["expert"]):
        config["episodes"] = episodes
    for k, v in MISSING.items():
        if config[k] == v:
            del config[k]
    return config


def check_resumable(out: Path, cfg: TrainCriticConfig, config: dict) -> None:
    """ConfigMismatch when `out` holds a run of a configuration other than cfg's (`config`: its
    config_record). A stopped run may be continued for more steps only under a constant learning
    rate (a cosine schedule is laid over the whole run); out: a moved run resumes; the agreement
    check reads the critic, it does not change it."""
    written = dict(config, **{k: getattr(cfg, k) for k in MISSING})       # every field compared, those left out too
    check_config(out, config, {k: v for k, v in written.items() if k not in free(cfg.lr_schedule)})


def check_config(out: Path, config: dict, resumable: dict) -> None:
    """ConfigMismatch when `out` holds a run of another configuration (a resumable field differs)."""
    path = out / "config.json"
    if not path.exists():
        return
    try:
        old = recorded(out)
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


def finished(out: Path, cfg: TrainCriticConfig) -> dict | None:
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
    # Early stopping (--patience) ends a finished run before --steps: at the step its metrics name.
    end = metrics.get("train_steps") if isinstance(metrics, dict) and metrics.get("stopped_early") else cfg.steps
    if not isinstance(metrics, dict) or latest != end or metrics.get("train_steps") != end:
        return None
    return metrics


def previous_metrics(out: Path) -> dict:
    """The metrics.json already in `out` ({} when there is none, or it cannot be read)."""
    try:
        old = json.loads((out / "metrics.json").read_text())
        return old if isinstance(old, dict) else {}
    except (OSError, ValueError):
        return {}

"""wandb for the commands: what train_critic's and evaluate's dashboards log, and critics as
artifacts (`train_critic` logs each critic as one, `evaluate --critic wandb:...` consumes it, so
wandb shows the lineage critic -> evaluation).

Host-only; wandb is imported only when a run is made or an artifact fetched, so readjax works
without it. What each dashboard shows and how to open an offline run: docs/wandb.md.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import tempfile
import typing
from pathlib import Path
from typing import Literal

import numpy as np

from readjax.errors import UserError

PREFIX = "wandb:"
_ARTIFACT = re.compile(r"wandb:([^/:\s]+)/([^/:\s]+)/([^/:\s]+):([^/:\s]+)")
CRITIC_FILES = ("critic.json", "metrics.json", "action_embeddings.npy", "params")   # a critic artifact's content
EPISODE_COLUMNS = ("task", "method", "seed", "llm", "simulated", "disturb_at", "complete", "success", "es", "nq",
                   "prompt_tokens", "completion_tokens", "failed_queries")
RESULT_KEYS = ("sr", "sr_se", "es", "es_se", "nq", "nq_se", "prompt_tokens", "completion_tokens", "failed_queries",
               "seeds", "incomplete")
CHARTS = (("sr", "SR"), ("es", "ES"), ("nq", "NQ"))
WandbMode = Literal["offline", "online", "disabled"]
WANDB_MODES = typing.get_args(WandbMode)


def wandb_mode(flag_value: str, flag_name: str = "--wandb-mode") -> str:
    """$WANDB_MODE when set (it must be one of WANDB_MODES), else the flag's value; checked before
    any work, so a typo does not fail after minutes of collection. An empty WANDB_MODE (a shell
    leftover) is unset: it is removed from os.environ before wandb reads it (wandb refuses "")."""
    if os.environ.get("WANDB_MODE") == "":
        del os.environ["WANDB_MODE"]
    if "WANDB_MODE" not in os.environ:
        return flag_value
    mode = os.environ["WANDB_MODE"]
    if mode not in WANDB_MODES:
        raise UserError(f"the environment variable WANDB_MODE is {mode!r}; readjax runs wandb in one of "
                        f"{', '.join(WANDB_MODES)}: set WANDB_MODE to one of them, or unset it to use "
                        f"{flag_name} ({flag_value})")
    return mode


# ------------------------------------------------------------------ runs
def init(mode: str, **settings):
    """A wandb run, or None when `mode` is "disabled" or wandb is not installed. Online without a
    login runs offline and says so (`wandb sync` uploads it later) instead of failing."""
    if mode == "disabled":
        return None
    try:
        import wandb
    except ImportError:
        print("wandb is not installed; not logging", file=sys.stderr)
        return None
    try:
        return wandb.init(mode=mode, reinit="finish_previous", **settings)
    except wandb.errors.UsageError as e:
        if mode != "online":
            raise
        print(f"wandb: {' '.join(str(e).split())} Logging offline instead; `wandb sync` uploads the run later.",
              file=sys.stderr)
        return wandb.init(mode="offline", reinit="finish_previous", **settings)


def fail(run) -> None:
    """End `run` (if any) as failed: the command stopped with an error."""
    if run is not None:
        run.finish(exit_code=1)


def slug(text: str) -> str:
    """`text` in the characters wandb allows in artifact names."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", text)


# ------------------------------------------------------------------ train_critic
def critic_run(mode: str, project: str, out: str, config: dict, task: str):
    """train_critic's run: the per-chunk curves (`train_chunk`) are plotted against the training step."""
    run = init(mode, project=project, dir=out, config=config, name=f"critic-{slug(task)}", job_type="train_critic",
               tags=[task])
    if run is not None:
        run.define_metric("train/step")
        for curves in ("train/*", "head/*"):
            run.define_metric(curves, step_metric="train/step")
    return run


def head_bits(n_heads: int) -> list[str]:
    """Each head's agent subset as bits, as metrics.json's `heads` names them: "00" is V, "11" the
    joint Q of two agents."""
    n_agents = n_heads.bit_length() - 1
    return [f"{h:0{n_agents}b}" for h in range(n_heads)]


def train_chunk(step: int, loss: list[float], head_loss: np.ndarray, heldout: list[dict],
                seeds: list[int] | None = None) -> dict:
    """One training chunk's points, against train/step: train/loss (each step's batch MSE averaged
    over the heads, over the chunk's last steps), and per head head/BITS/train_loss (that window's
    batch MSE of the head), head/BITS/heldout_mse and head/BITS/heldout_r2 (the selection half of the
    held-out episodes after the chunk: metrics.json's held-out curve), and select/rank_accuracy (the ranking
    check's accuracy on the selection states, when measured).

    `loss` has one value per seed, `head_loss` (seeds, heads) and `heldout` an evaluation per seed.
    With `seeds` (--seeds K) train/loss is the mean over seeds, train/loss_seed_S each seed's, and
    each per-head value is logged as its mean and standard deviation (ddof 0, as seeds.json) over
    the seeds: head/BITS/KEY_mean and head/BITS/KEY_std (seed 0's end-of-run values keep the
    summary keys head/BITS/KEY)."""
    row = {"train/loss": float(np.mean(loss)), "train/step": step}
    if seeds is not None:
        row.update({f"train/loss_seed_{s}": v for s, v in zip(seeds, loss)})
    ranked = [h["rank_accuracy"] for h in heldout if h.get("rank_accuracy") is not None]
    if ranked:               # the selection states' ranking accuracy (the mean over seeds)
        row["select/rank_accuracy"] = float(np.mean(ranked))
    values = {"train_loss": np.asarray(head_loss, float), "heldout_mse": np.array([h["mse"] for h in heldout]),
              "heldout_r2": np.array([h["r2"] for h in heldout])}      # each (seeds, heads)
    for i, bits in enumerate(head_bits(values["train_loss"].shape[1])):
        for key, v in values.items():
            if seeds is None:
                row[f"head/{bits}/{key}"] = float(v[0, i])
            else:
                row[f"head/{bits}/{key}_mean"] = float(v[:, i].mean())
                row[f"head/{bits}/{key}_std"] = float(v[:, i].std())
    return row


def finish_critic(run, out: Path, data, train: dict, metrics: dict, success_rate: float | None) -> None:
    """The critic's dashboard, then the run's end: dataset stats and return histograms, each head's
    train and held-out MSE / R^2 (a table, a bar chart, summary keys head/BITS/...), the
    advantage-sign agreement, and the critic folder as an artifact of type "critic".

    The curves of each chunk are `train_chunk`'s; the final per-head values here are the held-out
    split's (metrics.json's mse / r2) and `train`'s, the per-head "mse" and "r2" on the training
    split (`readjax.critic.train.train_fit`)."""
    import wandb
    bits = [h.split()[-1] for h in metrics["heads"]]
    rows = [[b, train["mse"][i], train["r2"][i], metrics["mse"][i], metrics["r2"][i]] for i, b in enumerate(bits)]
    heads = wandb.Table(columns=["head", "train_mse", "train_r2", "heldout_mse", "heldout_r2"], data=rows)
    _, episode = np.unique(data.episode, return_inverse=True)
    run.log({"data/episode_return": wandb.Histogram(np.bincount(episode, weights=data.reward)),
             "data/return_to_go": wandb.Histogram(np.asarray(data.ret)),
             "critic/heads": heads,
             "critic/heldout_r2": wandb.plot.bar(heads, "head", "heldout_r2", title="held-out R^2 per head"),
             "critic/heldout_mse": wandb.plot.bar(heads, "head", "heldout_mse", title="held-out MSE per head")})
    run.summary.update({k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    for b, *values in rows:
        run.summary.update({f"head/{b}/{k}": v for k, v in zip(("train_mse", "train_r2", "heldout_mse", "heldout_r2"),
                                                                values)})
    run.summary.update({"data/episodes": metrics.get("dataset_episodes"), "data/steps": metrics["dataset_steps"],
                        "data/success_rate": success_rate, "ranking/accuracy": metrics.get("rank_accuracy"),
                        "ranking/selected_by": metrics.get("selected_by")})
    meta = json.loads((Path(out) / "critic.json").read_text())
    art = wandb.Artifact(f"critic-{slug(meta['task'])}", type="critic",
                         description=f"readjax critic of {meta['task']} (experiments.train_critic)",
                         metadata={"task": meta["task"], "behavior": meta.get("behavior"), "gamma": meta["gamma"],
                                   **{k: metrics.get(k) for k in ("train_steps", "rank_accuracy", "sign_agreement", "sign_agreement_legal", "r2", "mse",
                                                                  "dataset_episodes", "dataset_steps")}})
    for name in CRITIC_FILES:
        path = Path(out) / name
        if path.is_dir():
            art.add_dir(str(path), name=name)
        else:
            art.add_file(str(path), name=name)
    run.log_artifact(art)
    run.summary["critic_artifact"] = art.name
    print(f"wandb: logged the critic as artifact {art.name} (type critic); once synced, evaluate it with "
          f"--critic wandb:{run.entity or 'ENTITY'}/{run.project}/{art.name}:latest (or :vN)")
    run.finish()


# ------------------------------------------------------------------ evaluate
def evaluation_run(mode: str, folder: Path, config: dict, group: str, llm_name: str, simulated: bool,
                   critics=()):
    """evaluate's run in `folder`: grouped by sweep, tagged with the LLM and "simulated" / "real".
    Online, each `wandb:` critic is declared as the run's input (the lineage); wandb refuses that
    offline, where the config's "critic" names the artifact instead."""
    folder = Path(folder)
    run = init(mode, project="readjax", job_type="evaluate", dir=str(folder), config=config, group=group,
               name="/".join(folder.parts[-2:]), tags=[llm_name[:64], "simulated" if simulated else "real"])
    if run is None:
        return None
    for spec in critics:
        if not spec.startswith(PREFIX):
            continue
        if run.offline:
            print(f"wandb: offline, so {spec} is named in the run's config, not linked as its input "
                  f"(an online run links it)", file=sys.stderr)
        else:
            run.use_artifact(spec[len(PREFIX):], type="critic")
    return run


def finish_evaluation(run, folder: Path, episodes: list[dict], rows: list[dict], replays=()) -> None:
    """The evaluation's dashboard, then the run's end: the episodes as a table (one row per episode
    key, the record that counts), each (task, method) row's metrics as summary keys
    results/TASK/METHOD[/disturb_at=N]/..., SR / ES / NQ bar charts per method, summary.png and
    the `replays` (GIFs of replayed episodes) as videos."""
    import wandb
    from readjax.planning import summary
    eps = summary.latest(episodes)
    table = wandb.Table(columns=list(EPISODE_COLUMNS), data=[[e.get(c) for c in EPISODE_COLUMNS] for e in eps],
                        allow_mixed_types=True)
    several = len({r["task"] for r in rows}) > 1
    sim = " (SIMULATED LLM)" if any(r["simulated"] for r in rows) else ""
    logged = {"episodes": table}
    for key, name in CHARTS:
        data = [[_bar_label(r, several), r[key]] for r in rows if r[key] is not None]
        logged[f"charts/{name}"] = wandb.plot.bar(wandb.Table(columns=["method", name], data=data), "method", name,
                                                  title=f"{name} per method{sim}")
    figure = Path(folder) / "summary.png"
    if figure.exists():
        logged["charts/summary"] = wandb.Image(str(figure), caption=f"SR / ES / NQ per method{sim}")
    run.log(logged)
    log_replays(run, replays)
    for r in rows:
        prefix = f"results/{r['task']}/{r['method']}" + ("" if r["disturb_at"] is None else f"/disturb_at={r['disturb_at']}")
        run.summary.update({f"{prefix}/{k}": r[k] for k in RESULT_KEYS})
    run.finish()


def _bar_label(row: dict, several_tasks: bool) -> str:
    """A summary row's bar: its method, after its task when the run has several, @N when disturbed."""
    task = f"{row['task'].split('/')[-1]}/" if several_tasks else ""
    return task + row["method"] + ("" if row["disturb_at"] is None else f"@{row['disturb_at']}")


def log_replays(run, gifs, key: str = "replays") -> None:
    """Replayed episodes (GIFs, one per episode, from readjax.planning.replay_animation.write_replays)
    as wandb videos captioned by file name."""
    if run is None or not gifs:
        return
    import wandb
    run.log({key: [wandb.Video(str(p), caption=Path(p).stem, format="gif") for p in gifs]})


# ------------------------------------------------------------------ critic artifacts
def artifact_cache() -> Path:
    """Where downloaded critic artifacts are kept (ENTITY/PROJECT/NAME/VERSION/), so an offline run
    finds them: $READJAX_WANDB_ARTIFACTS, else ~/.cache/readjax/wandb-artifacts."""
    return Path(os.environ.get("READJAX_WANDB_ARTIFACTS") or Path.home() / ".cache" / "readjax" / "wandb-artifacts")


def critic_dir(spec: str, mode: str) -> str:
    """The local folder of `--critic SPEC`: a path as it is; `wandb:ENTITY/PROJECT/NAME:VERSION` the
    artifact's files, from the cache when it holds them (a vN version never changes; an alias such
    as latest is looked up again unless offline), else downloaded into it. Offline (`mode`), wandb
    cannot download: only the cache counts, else a UserError says what to do."""
    if not spec.startswith(PREFIX):
        return spec
    m = _ARTIFACT.fullmatch(spec)
    if not m:
        raise UserError(f"--critic {spec}: a wandb critic is wandb:ENTITY/PROJECT/NAME:VERSION "
                        f"(e.g. wandb:me/readjax/critic-overcooked-cramped_room:v0)")
    entity, project, name, version = m.groups()
    local = artifact_cache() / entity / project / name / version
    if (local / "critic.json").is_file() and (mode == "offline" or re.fullmatch(r"v\d+", version)):
        return str(local)
    if mode == "offline":
        raise UserError(f"--critic {spec}: wandb is offline (WANDB_MODE or --wandb) and cannot download "
                        f"artifacts, and {local} holds no copy of it: run once with wandb online (logged in) to "
                        f"cache it there, copy the critic's folder there, or pass the critic's local folder")
    return _download(spec[len(PREFIX):], local)


def _download(name: str, local: Path) -> str:
    """The artifact `name` (a critic) downloaded to `local`, whole or not at all."""
    import wandb
    local.parent.mkdir(parents=True, exist_ok=True)
    tmp = tempfile.mkdtemp(dir=local.parent, prefix=f".{local.name}-")
    try:
        wandb.Api().artifact(name, type="critic").download(root=tmp)
        if not (Path(tmp) / "critic.json").is_file():
            raise UserError(f"--critic wandb:{name}: the artifact holds no critic.json (not a readjax critic)")
        if local.exists():     # an alias (latest) that now names another version
            shutil.rmtree(local)
        os.replace(tmp, local)
    except UserError:
        raise
    except Exception as e:     # no login, no network, no such artifact: wandb's errors differ by cause
        raise UserError(f"--critic wandb:{name}: cannot fetch the artifact ({type(e).__name__}: "
                        f"{' '.join(str(e).split())[:300]}); log in (wandb login), check the name, or pass the "
                        f"critic's local folder") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return str(local)

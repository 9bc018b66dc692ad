"""The evaluation of LLM planners: the grid of tasks x methods x seeds, one episode per cell,
written as it goes and summarized (SR, ES, NQ).

`EvaluateConfig` is `python -m experiments.evaluate`'s config and `run(cfg)` what the command does
with it (the command's docstring tells the files it writes, resume, run identity, incomplete
episodes and the lock; docs/evaluate-runs.md the reasons). Everything that imports jax is imported at
its first use, so that the config (and --help) does not wait for it.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import sys
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import Iterator, Literal, Optional

from readjax import wandb_log
from readjax.config import arg, lazy_import, validate
from readjax.errors import UserError
from readjax.names import Method
from readjax.planning import calibration, episode_log, run_store, summary
from readjax.planning.llm import SPEC_HELP, make as make_llm
from readjax.planning.llm.openai_client import CONSTRAIN_MODES
from readjax.wandb_log import WandbMode

# Imported at their first use: they import jax (seconds), which --help does not need.
compilation_cache = lazy_import("readjax.compilation_cache")
episode, methods = lazy_import("readjax.planning.episode"), lazy_import("readjax.planning.methods")

Constrain = Literal[CONSTRAIN_MODES]


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate LLM planners (ReAd and the paper's baselines) by SR, ES and NQ."""

    task: tuple[str, ...] = ("overcooked/cramped_room",)   # tasks to evaluate (readjax.envs.names())
    method: tuple[Method, ...] = ("read-j", "central")    # planners: ReAd (read-*: need --critic) and the paper's baselines
    llm: str = arg("smollm2", help=f"the LLM backend: {SPEC_HELP}")
    base_url: Optional[str] = None       # an OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1
    api_key_env: str = "OPENAI_API_KEY"  # the variable holding the key (never logged)
    constrain: Constrain = "none"        # openai: pass the action syntax as vllm guided_regex / llama-cpp grammar
    temperature: Optional[float] = arg(None, lo=0.0, hi=2.0, help="sampling temperature; default: the backend's")
    max_tokens: Optional[int] = arg(None, lo=1, hi=32768, help="tokens per answer; default: the backend's (openai 256, smollm2 160; RoCo 1000)")
    top_p: Optional[float] = arg(None, lo=0.0, hi=1.0, lo_open=True, help="nucleus sampling; default: the backend's (openai: not sent)")
    llm_timeout: float = arg(60.0, lo=0.0, lo_open=True, help="seconds: the deadline of one request attempt")
    llm_retries: int = arg(4, lo=0, hi=20, help="retries (exponential backoff) before a query is recorded as failed")
    critic: tuple[str, ...] = ()         # critic directories (experiments.train_critic --out) or wandb:ENTITY/PROJECT/NAME:VERSION, one per task
    seeds: int = arg(10, lo=1, hi=1_000_000, help="episodes per task and method, seeds first_seed ...")
    first_seed: int = arg(0, lo=0, help="the first episode seed")
    out: str = "outputs/eval"            # the run's folder: episodes.jsonl, summary.{json,md,png}, run.json, config.json
    disturb_at: Optional[int] = arg(None, lo=0, help="reset the env at this step without telling the planner")
    arms: bool = False                   # the tabletop tasks with their robot arms: a joint action runs only when the arms' motion plans (docs/arms.md)
    max_replans: Optional[int] = arg(None, lo=0, hi=1000, help="re-plans per step; default: the task's (15; 10 on Sort Cubes)")
    threshold: Optional[float] = None    # ReAd's alpha; default: the critic's calibrated (experiments.calibrate), else the task's
    fallback: Literal["best", "last"] = "best"   # ReAd when the re-plan budget runs out: execute the best-scoring proposal, or the last
    concurrency: int = arg(1, lo=1, hi=256, help="episodes in flight (server backends)")
    cache: bool = True                   # keep LLM answers in OUT/llm_cache.sqlite (a rerun costs no queries)
    wandb: WandbMode = "disabled"        # the wandb mode; $WANDB_MODE wins when set
    progress: bool = True                # progress bars (false: quiet, e.g. in CI logs)
    max_failed_fraction: float = arg(0.0, lo=0.0, hi=1.0, help="an episode whose failed queries (server errors after the retries) exceed this fraction of its NQ is incomplete: not counted, run again on resume; 0: any failed query, 1: never")
    new_run: bool = False                # --out holds a run of another config: run this one in OUT/run-N
    allow_calibration_overlap: bool = False   # evaluate seeds a critic's thresholds were calibrated on (refused otherwise); every summary then says so

    def __post_init__(self):
        for name in ("task", "method", "critic"):        # duplicates dropped, order kept
            value = getattr(self, name)
            object.__setattr__(self, name, tuple(dict.fromkeys((value,) if isinstance(value, str) else value)))
        validate(self)


# The fields of the config outside the run's identity (`run_store.RUN_IDENTITY`), and why a run may
# continue with another value.
NOT_IDENTITY = {
    "task": "part of an episode's key: a run may add tasks",
    "method": "part of an episode's key: a run may add methods",
    "seeds": "the seed range: a run may add seeds", "first_seed": "the seed range",
    "critic": "in the identity by content: a fingerprint per task (run.json 'critics'), not the path",
    "api_key_env": "names the variable holding the key: changes who pays, not an answer",
    "llm_timeout": "decides whether a query fails, never what an answer says; failures make an episode "
                   "incomplete (run again), so a run may continue with a longer timeout",
    "llm_retries": "as llm_timeout",
    "concurrency": "scheduling", "cache": "a replayed answer is the answer that was given",
    "wandb": "logging", "progress": "display", "out": "where the run is", "new_run": "where the run is",
    "allow_calibration_overlap": "a permission: the overlap itself is in the critics' calibration (run.json "
                                 "'calibration_overlap', summary.md)",
}
_unclassified = {f.name for f in dataclasses.fields(EvaluateConfig)} ^ (set(run_store.RUN_IDENTITY) | set(NOT_IDENTITY))
assert not _unclassified, f"EvaluateConfig fields to classify as RUN_IDENTITY or NOT_IDENTITY: {_unclassified}"


# ------------------------------------------------------------------ the grid, lazily
class Grid:
    """The episodes an invocation asks for: tasks x methods x seeds at its disturb_at and LLM."""

    def __init__(self, cfg: EvaluateConfig, llm_name: str):
        self.tasks, self.methods = cfg.task, cfg.method
        self.seeds = range(cfg.first_seed, cfg.first_seed + cfg.seeds)
        self.disturb_at, self.llm = cfg.disturb_at, llm_name
        self.size = len(self.tasks) * len(self.methods) * len(self.seeds)

    def __contains__(self, ep: dict) -> bool:
        return (ep["task"] in self.tasks and ep["method"] in self.methods and int(ep["seed"]) in self.seeds
                and ep.get("disturb_at") == self.disturb_at and ep["llm"] == self.llm)

    def jobs(self, done=frozenset()) -> Iterator[tuple[str, str, int]]:
        """(task, method, seed) not in `done`, generated one at a time; seed by seed, so that a run
        stopped early has every task and method on the same seeds."""
        for s in self.seeds:
            for t in self.tasks:
                for m in self.methods:
                    if (t, m, s, self.disturb_at, self.llm) not in done:
                        yield t, m, s


def jobs(cfg: EvaluateConfig, llm_name: str, done=frozenset()) -> Iterator[tuple[str, str, int]]:
    return Grid(cfg, llm_name).jobs(done)


def run_jobs(todo, one, concurrency: int, finished) -> None:
    """`one(job)` for every job of the iterator `todo`; with concurrency > 1 at most 2 x
    concurrency futures exist at a time (the jobs are never held in a list)."""
    if concurrency <= 1:
        for job in todo:
            finished(one(job))
        return
    with cf.ThreadPoolExecutor(concurrency) as pool:
        pending: set = set()
        try:
            for job in todo:
                pending.add(pool.submit(one, job))
                if len(pending) >= 2 * concurrency:
                    done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    for f in done:
                        finished(f.result())
            for f in cf.as_completed(pending):
                finished(f.result())
        finally:
            for f in pending:
                f.cancel()


def task_alphas(cfg: EvaluateConfig, envs: dict, critics: dict) -> dict:
    """{task: {"alpha", "source"}} where ReAd runs: --threshold, else the critic's calibrated alpha
    (experiments.calibrate), else the task profile's ("--threshold", "critic", "profile"); with a
    ReAd-S method also "local": {agent: {"alpha", "source"}} (source "critic-local": the agent's own)."""
    if not any(m in methods.NEEDS_CRITIC for m in cfg.method):
        return {}
    from readjax.planning.planner import PlannerConfig
    pcfg = PlannerConfig(max_replans=cfg.max_replans, threshold=cfg.threshold, fallback=cfg.fallback)
    found = {t: pcfg.alpha_and_source(envs[t], critics.get(t)) for t in cfg.task}
    alphas = {t: {"alpha": a, "source": src} for t, (a, src) in found.items()}
    if any(m.startswith("read-s") for m in cfg.method):     # ReAd-S: each agent's start for its local advantage
        for t in cfg.task:
            local = {who: pcfg.alpha_and_source(envs[t], critics.get(t), agent=who) for who in envs[t].agents}
            alphas[t]["local"] = {who: {"alpha": a, "source": src} for who, (a, src) in local.items()}
    return alphas


# ------------------------------------------------------------------ the run
def check_disturb(cfg: EvaluateConfig, envs: dict) -> None:
    """Refuse a --disturb-at that some task's horizon never reaches."""
    if cfg.disturb_at is None:
        return
    for t, env in envs.items():
        h = episode.step_limit(env)
        if cfg.disturb_at >= h:
            raise UserError(f"--disturb-at {cfg.disturb_at} is never reached on {t}: its horizon is {h} steps "
                            f"(steps 0-{h - 1}); pass a step below {h}")


def load_critics(cfg: EvaluateConfig, envs: dict) -> tuple[dict, dict]:
    """The critic of each evaluated task, scoring the evaluated task object itself (its parameters
    and actions are checked against the critic's), and each one's directory and fingerprint."""
    if not any(m in methods.NEEDS_CRITIC for m in cfg.method):
        return {}, {}
    from readjax.critic import score
    found, where = {}, {}
    mode = wandb_log.wandb_mode(cfg.wandb, "--wandb")
    for d in (wandb_log.critic_dir(c, mode) for c in cfg.critic):     # a wandb: artifact as its local copy
        task = score.read_meta(d)["task"]
        if task in where:
            if Path(where[task]).resolve() == Path(d).resolve():
                continue
            raise UserError(f"--critic {where[task]} and {d} are both critics of {task}: pass one per task")
        where[task] = d
        try:
            found[task] = score.load(d, envs[task]) if task in envs else None
        except score.CriticMismatch as e:
            raise SystemExit(f"--critic {d}: {e}") from None
    missing = [t for t in cfg.task if found.get(t) is None]
    if missing:
        raise SystemExit(f"ReAd methods need a critic for {', '.join(missing)}: pass --critic DIR "
                         f"(python -m experiments.train_critic --task {missing[0]} --out DIR); "
                         f"given critics are for: {', '.join(found) or 'none'}")
    prints = {t: run_store.critic_record(where[t]) for t in cfg.task}
    return found, prints


def run(cfg: EvaluateConfig) -> list[dict]:
    """Evaluate `cfg`'s grid into its --out (resuming what is there) and write the summary; the
    summary rows (a row's "incomplete" counts the episodes to run again)."""
    wandb_log.wandb_mode(cfg.wandb, "--wandb")     # a bad $WANDB_MODE fails now, not after the episodes
    import readjax.envs
    compilation_cache.enable()
    for m in cfg.method:
        if m not in methods.METHODS:
            raise SystemExit(f"unknown method {m!r}; the methods are {', '.join(methods.METHODS)}")
    envs = {t: readjax.envs.make_task(t, arms=cfg.arms) for t in cfg.task}   # unknown task names fail here, listing the names
    check_disturb(cfg, envs)
    critics, fingerprints = load_critics(cfg, envs)
    out = Path(cfg.out)
    with ExitStack() as stack:
        run_store.lock(out, stack)
        ident = run_store.run_identity(cfg)
        folder = run_store.choose_run(out, ident, fingerprints, cfg.new_run)
        if folder != out:
            run_store.lock(folder, stack)
            print(f"--out {out} holds a run of another config: this config's run is in {folder}", file=sys.stderr)
        llm = make_llm(cfg.llm, base_url=cfg.base_url, api_key_env=cfg.api_key_env, constrain=cfg.constrain,
                       temperature=cfg.temperature, timeout=cfg.llm_timeout, retries=cfg.llm_retries,
                       max_tokens=cfg.max_tokens, top_p=cfg.top_p,
                       cache=folder / "llm_cache.sqlite" if cfg.cache else None)
        alphas = task_alphas(cfg, envs, critics)
        notices = (quality_notices(critics, fingerprints) + check_calibration(cfg, critics, fingerprints, alphas)
                   + threshold_notices(cfg, alphas))
        for line in notices:
            print(line, file=sys.stderr)
        for t, a in alphas.items():
            local = "".join(f"; ReAd-S {who} {b['alpha']:g} ({b['source']})" for who, b in a.get("local", {}).items())
            print(f"{t}: ReAd's alpha {a['alpha']:g} ({a['source']}){local}", file=sys.stderr)
        run_store.record_run(folder, cfg, ident, fingerprints, alphas)
        return run_grid(cfg, folder, envs, critics, llm, notices)


def quality_notices(critics: dict, fingerprints: dict) -> list[str]:
    """A WARNING line for each critic that fails its quality gate (readjax.critic.quality)."""
    from readjax.critic import quality
    lines = [quality.warning(t, f["dir"], critics[t].meta.get("quality")) for t, f in fingerprints.items()]
    return [line for line in lines if line]


def threshold_notices(cfg: EvaluateConfig, alphas: dict) -> list[str]:
    """A NOTE line for each task where a ReAd method evaluated starts from a positive threshold
    (readjax.planning.calibration.positive_note)."""
    joint = any(m in methods.NEEDS_CRITIC and not m.startswith("read-s") for m in cfg.method)
    lines = []
    for t, a in alphas.items():
        used = ({"ReAd-J": a["alpha"]} if joint else {}) | {f"ReAd-S {who}": b["alpha"] for who, b in a.get("local", {}).items()}
        lines.append(calibration.positive_note(t, used))
    return [line for line in lines if line]


def check_calibration(cfg: EvaluateConfig, critics: dict, fingerprints: dict, alphas: dict) -> list[str]:
    """Refuse (UserError) a critic calibrated on the evaluated seeds, or on states the evaluated
    episodes start from (`calibration.start_overlap`), unless --allow-calibration-overlap; then
    record each overlap in `alphas` (run.json's "alpha": `calibration_overlap`, the seeds;
    `calibration_start_overlap`, the seeds whose start state was calibrated on) and return the
    lines a summary carries about them."""
    seeds = range(cfg.first_seed, cfg.first_seed + cfg.seeds)
    metas = {t: critics[t].meta for t in fingerprints}
    found = calibration.overlaps(metas, alphas, seeds)
    starts = calibration.start_overlaps(metas, {t: critics[t].env for t in fingerprints}, alphas, seeds)
    lines = [calibration.overlap_message(t, fingerprints[t]["dir"], metas[t], common) for t, common in found.items()]
    lines += [calibration.start_overlap_message(t, fingerprints[t]["dir"], metas[t], common)
              for t, common in starts.items()]
    for t, common in found.items():
        alphas[t]["calibration_overlap"] = common          # run.json: which evaluated seeds it was fit on
    for t, common in starts.items():
        alphas[t]["calibration_start_overlap"] = common    # ... and whose start states it was fit on
    if lines and not cfg.allow_calibration_overlap:
        task = next(iter(found), None) or next(iter(starts))
        raise UserError(f"{lines[0]}; recalibrate it (python -m experiments.calibrate --critic "
                        f"{fingerprints[task]['dir']}: from env.reset_random on seeds "
                        f"{calibration.HELD_OUT_FIRST_SEED}- by default), evaluate other seeds, or pass "
                        f"--allow-calibration-overlap true")
    return [f"CALIBRATION OVERLAP (--allow-calibration-overlap): {line}." for line in lines]


def run_grid(cfg: EvaluateConfig, folder: Path, envs: dict, critics: dict, llm, notices=()) -> list[dict]:
    """The grid's episodes not yet finished in `folder`, each appended to its episodes.jsonl,
    then the summary of the grid's episodes written and printed; the summary rows."""
    path, rejected = folder / episode_log.EPISODES, folder / episode_log.REJECTED
    grid = Grid(cfg, llm.name)
    done = {summary.key(e) for e in episode_log.scan_episodes(path, rejected) if summary.is_complete(e) and e in grid}
    from readjax.planning.planner import PlannerConfig
    pcfg = PlannerConfig(max_replans=cfg.max_replans, threshold=cfg.threshold, fallback=cfg.fallback)
    run = wandb_run(cfg, folder, llm)
    lock = threading.Lock()
    counts = {"incomplete": 0}

    def one(job):
        task, method, seed = job
        planner = methods.make(method, envs[task], llm, critics.get(task), pcfg)
        ep = episode.run_episode(envs[task], planner, seed, cfg.disturb_at,
                                 max_failed_fraction=cfg.max_failed_fraction)
        ep["arms"] = cfg.arms          # readjax.envs.make_task(task, arms=...) makes its task again (replays)
        episode_log.append(path, ep, lock)
        if run:
            run.log({f"{task}/{method}/{k}": ep[k] for k in ("success", "es", "nq", "failed_queries", "complete")})
        return ep

    from readjax.progress import bar as progress_bar
    bar = progress_bar("episodes", grid.size - len(done), unit="episode", enabled=cfg.progress)

    def finished(ep):
        counts["incomplete"] += not ep["complete"]
        bar.update()
        bar.set_postfix(last=f"{ep['method']} sr={int(ep['success'])} nq={ep['nq']}", incomplete=counts["incomplete"])

    try:
        run_jobs(grid.jobs(done), one, cfg.concurrency, finished)
    except BaseException:
        wandb_log.fail(run)
        raise
    finally:
        bar.close()
    eps = [e for e in episode_log.scan_episodes(path, rejected) if e in grid]
    rows = summary.write(folder, eps, rejected_lines=episode_log.count_lines(rejected),
                         llm_settings=getattr(llm, "settings", None), notices=list(notices))
    if run:
        from readjax.planning import replay_animation      # a few episodes replayed as videos on the dashboard
        wandb_log.finish_evaluation(run, folder, eps, rows, replays=replay_animation.write_replays(folder))
    print((folder / "summary.md").read_text())
    print(f"wrote {path}, {folder / 'summary.json'}, {folder / 'summary.md'}, {folder / 'summary.png'}")
    left = sum(r["incomplete"] for r in rows)
    if left:
        print(f"warning: {left} episode(s) incomplete (queries failed for server reasons; not counted in SR/ES/NQ, "
              f"listed in {folder / 'summary.md'}): run the same command again to retry them", file=sys.stderr)
    return rows


def wandb_run(cfg: EvaluateConfig, folder: Path, llm):
    """The run, grouped by sweep: the --out folder's name, or reproduce's TABLE (OUT/TABLE/RUN)."""
    mode = wandb_log.wandb_mode(cfg.wandb, "--wandb")
    if mode == "disabled":
        return None
    from readjax.paper.runs import TABLE_NAMES
    out = Path(cfg.out)
    group = out.parent.name if out.parent.name in TABLE_NAMES else out.name
    config = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "api_key_env"}
    return wandb_log.evaluation_run(mode, folder, config, group, llm.name, llm.simulated, cfg.critic)

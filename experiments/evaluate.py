"""Evaluate LLM planners: the grid of tasks x methods x seeds, one episode per cell.

    python -m experiments.evaluate --task overcooked/cramped_room --method read-j central \
        --llm smollm2 --critic runs/critic_cramped --seeds 10 --out runs/eval

Every finished episode is appended to OUT/episodes.jsonl at once; a rerun with the same --out
skips finished episodes (kill it, start it again: nothing lost, nothing counted twice). Then
OUT/summary.json, summary.md and summary.png are written. LLM answers are cached in
OUT/llm_cache.sqlite (a rerun from scratch costs no queries; NQ still counts them).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import os
import threading
from pathlib import Path
from typing import Optional

import readjax.envs
from readjax import cli, compilation_cache
from readjax.planning import episode, methods, summary
from readjax.planning.llm import make as make_llm
from readjax.planning.planner import PlannerConfig


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Evaluate LLM planners (ReAd and the paper's baselines) by SR, ES and NQ."""

    task: tuple[str, ...] = ("overcooked/cramped_room",)
    method: tuple[str, ...] = ("read-j", "central")
    llm: str = "smollm2"                 # openai:MODEL | smollm2 | noisy-oracle[:eps=E]
    base_url: Optional[str] = None       # an OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1
    api_key_env: str = "OPENAI_API_KEY"  # the variable holding the key (never logged)
    constrain: str = "none"              # openai: pass the action syntax as vllm guided_regex / llama-cpp grammar
    temperature: Optional[float] = cli.arg(None, lo=0.0, hi=2.0)   # default: the backend's
    llm_timeout: float = cli.arg(60.0, lo=0.0, lo_open=True)   # seconds per server request
    llm_retries: int = cli.arg(4, lo=0, hi=20)   # retries (exponential backoff) before a query is recorded as failed
    critic: tuple[str, ...] = ()         # critic directories (experiments.train_critic --out), one per task
    seeds: int = cli.arg(10, lo=1, hi=1_000_000)
    first_seed: int = cli.arg(0, lo=0)
    out: str = "outputs/eval"
    disturb_at: Optional[int] = cli.arg(None, lo=0)   # reset the env at this step without telling the planner
    max_replans: Optional[int] = cli.arg(None, lo=0, hi=1000)   # default: the task's (15; 10 on Sort Cubes)
    threshold: Optional[float] = None    # ReAd's alpha; default: the task's
    concurrency: int = cli.arg(1, lo=1, hi=256)   # episodes in flight (server backends)
    cache: bool = True
    wandb: str = "disabled"              # online | offline | disabled ($WANDB_MODE wins)
    progress: bool = True

    def __post_init__(self):
        cli.validate(self)


def _key(ep: dict) -> tuple:
    return (ep["task"], ep["method"], int(ep["seed"]), ep.get("disturb_at"), ep["llm"])


def drop_partial_line(path: Path) -> None:
    """A crash mid-write leaves a line without its newline: cut it off (that episode runs again)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        data = fh.read()
        if not data.endswith(b"\n"):
            fh.truncate(data.rfind(b"\n") + 1)


def load_episodes(path: Path) -> list[dict]:
    """Finished episodes; a line cut short by a crash is dropped (its episode runs again)."""
    if not path.exists():
        return []
    eps = []
    for line in path.read_text().splitlines():
        try:
            eps.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return eps


def _critics(cfg: EvaluateConfig, envs: dict) -> dict:
    """The critic of each evaluated task, scoring the evaluated task object itself (its parameters
    and actions are checked against the critic's)."""
    if not any(m in methods.NEEDS_CRITIC for m in cfg.method):
        return {}
    from readjax.critic import score
    found = {}
    for d in cfg.critic:
        task = score.read_meta(d)["task"]
        try:
            found[task] = score.load(d, envs[task]) if task in envs else None
        except score.CriticMismatch as e:
            raise SystemExit(f"--critic {d}: {e}") from None
    missing = [t for t in cfg.task if found.get(t) is None]
    if missing:
        raise SystemExit(f"ReAd methods need a critic for {', '.join(missing)}: pass --critic DIR "
                         f"(python -m experiments.train_critic --task {missing[0]} --out DIR); "
                         f"given critics are for: {', '.join(found) or 'none'}")
    return found


def main(argv=None, cfg: EvaluateConfig | None = None) -> list[dict]:
    cfg = cfg or cli.parse(EvaluateConfig, argv)
    compilation_cache.enable()
    for m in cfg.method:
        if m not in methods.METHODS:
            raise SystemExit(f"unknown method {m!r}; the methods are {', '.join(methods.METHODS)}")
    envs = {t: readjax.envs.make(t) for t in cfg.task}     # unknown task names fail here, listing the names
    critics = _critics(cfg, envs)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    llm = make_llm(cfg.llm, base_url=cfg.base_url, api_key_env=cfg.api_key_env, constrain=cfg.constrain,
                   temperature=cfg.temperature, timeout=cfg.llm_timeout, retries=cfg.llm_retries, cache=out / "llm_cache.sqlite" if cfg.cache else None)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    path = out / "episodes.jsonl"
    drop_partial_line(path)
    done = {_key(e) for e in load_episodes(path)}
    todo = [(t, m, s) for t in cfg.task for m in cfg.method for s in range(cfg.first_seed, cfg.first_seed + cfg.seeds)
            if (t, m, s, cfg.disturb_at, llm.name) not in done]
    pcfg = PlannerConfig(max_replans=cfg.max_replans, threshold=cfg.threshold)
    run = _wandb(cfg)
    lock = threading.Lock()

    def one(job):
        task, method, seed = job
        planner = methods.make(method, envs[task], llm, critics.get(task), pcfg)
        ep = episode.run_episode(envs[task], planner, seed, cfg.disturb_at)
        with lock, open(path, "a") as fh:
            fh.write(json.dumps(ep) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        if run:
            run.log({f"{task}/{method}/{k}": ep[k] for k in ("success", "es", "nq")})
        return ep

    from tqdm.auto import tqdm
    bar = tqdm(total=len(todo), disable=not cfg.progress, desc="episodes", dynamic_ncols=True)
    try:
        if cfg.concurrency > 1:
            with cf.ThreadPoolExecutor(cfg.concurrency) as pool:
                for ep in pool.map(one, todo):
                    bar.update(), bar.set_postfix(last=f"{ep['method']} sr={int(ep['success'])} nq={ep['nq']}")
        else:
            for job in todo:
                ep = one(job)
                bar.update(), bar.set_postfix(last=f"{ep['method']} sr={int(ep['success'])} nq={ep['nq']}")
    finally:
        bar.close()
        if run:
            run.finish()
    wanted = {(t, m, s, cfg.disturb_at, llm.name) for t in cfg.task for m in cfg.method
              for s in range(cfg.first_seed, cfg.first_seed + cfg.seeds)}
    eps = [e for e in load_episodes(path) if _key(e) in wanted]
    rows = summary.write(out, eps)
    print(summary.markdown(rows))
    print(f"wrote {path}, {out / 'summary.json'}, {out / 'summary.md'}, {out / 'summary.png'}")
    return rows


def _wandb(cfg: EvaluateConfig):
    mode = os.environ.get("WANDB_MODE", cfg.wandb)
    if mode == "disabled":
        return None
    import wandb
    return wandb.init(project="readjax", job_type="evaluate", mode=mode, dir=cfg.out,
                      config={k: v for k, v in dataclasses.asdict(cfg).items() if k != "api_key_env"})


if __name__ == "__main__":
    cli.guard(main)

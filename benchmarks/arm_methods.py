"""What the arms change for the planners (docs/arms.md, "What the arms change"):
`python benchmarks/arm_methods.py [--seeds 10] [--tasks sort/sort1 ...] [--methods roco central read-j]`,
or `--compare PLAIN ARMS` to read two finished evaluate folders (e.g. `experiments.reproduce roco`'s
OUT/roco/runs and OUT/roco-arms/runs) instead of running.

The same grid is evaluated twice with `experiments.evaluate` (noisy oracle by default: SIMULATED),
without and with the robot arms (`--arms true`), into OUT/plain and OUT/arms (resumable there, as
any evaluate run). ReAd scores with the tasks' critics trained without arms (`--critics ROOT`:
ROOT/TASK@LLM, what `experiments.reproduce --critics-only` writes), the same in both runs, so the
difference is the arms'. Reported per task, method and setting: SR, ES, NQ (means over seeds) and
the proposals fed back as failing, by kind: the arms' motion (RoCo's `Reachability failed` /
`IK failed` / `Collision detected` lines) and every other (the task's rules; for ReAd also a
score below its threshold), as counts per episode."""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path
from typing import Optional

import numpy as np

from readjax.config import guard, parse
from readjax.envs.base import MOTION_FAILED
from readjax.envs.rocobench import LEVELS
from readjax.paper.runs import slug
from readjax.planning import episode_log, evaluation

TASKS = tuple(f"{f}/{lv}" for f in ("sort", "sandwich", "sweep") for lv in LEVELS[f])
KINDS = {"reach": "Reachability failed", "ik": "IK failed", "collision": "Collision detected"}


@dataclasses.dataclass(frozen=True)
class Config:
    """Evaluate planners with and without the robot arms and count the arms' feedback."""

    tasks: tuple[str, ...] = TASKS          # tabletop tasks (all 14 levels)
    methods: tuple[str, ...] = ("roco", "central", "read-j")   # planners (read-*: need the critics)
    seeds: int = 10                         # episodes per task, method and setting
    llm: str = "noisy-oracle:eps=0.3"       # the LLM backend (evaluate --llm)
    critics: str = "outputs/results-cpu/critics-steps6000-batch256"   # ROOT of ROOT/TASK@LLM critics (trained without arms)
    out: str = "outputs/arm-methods"        # OUT/plain and OUT/arms: the two evaluate runs
    compare: Optional[tuple[str, str]] = None   # PLAIN ARMS: two finished evaluate folders, read, nothing run


def feedback_counts(ep: dict) -> collections.Counter:
    """Proposals of an episode fed back as failing: the motion's kind (KINDS), or "other"."""
    out = collections.Counter()
    for step in ep["steps"]:
        for fb in step.get("feedback") or []:
            if MOTION_FAILED in fb:
                out[next(k for k, text in KINDS.items() if text in fb)] += 1
            else:
                out["other"] += 1
    return out


def rows(folder: Path, tasks, methods) -> dict:
    """{(task, method): {sr, es, nq, n, and the feedback counts per episode}} of a run folder."""
    eps = collections.defaultdict(list)
    for e in episode_log.load_episodes(folder / episode_log.EPISODES):
        if e["task"] in tasks and e["method"] in methods and e["complete"]:
            eps[(e["task"], e["method"])].append(e)
    out = {}
    for key, group in eps.items():
        fb = [feedback_counts(e) for e in group]
        out[key] = {"n": len(group), "sr": np.mean([e["success"] for e in group]),
                    "es": np.mean([e["es"] for e in group]), "nq": np.mean([e["nq"] for e in group]),
                    **{k: np.mean([c[k] for c in fb]) for k in ("other", *KINDS)}}
    return out


def table(results: dict, keys) -> str:
    head = ("| task | method | SR plain | SR arms | ES plain | ES arms | NQ plain | NQ arms | other feedback "
            "plain / arms | arm feedback: out of reach / IK / collision |\n|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for key in keys:
        p, a = results["plain"].get(key), results["arms"].get(key)
        if p is None or a is None:
            continue
        lines.append(f"| {key[0]} | {key[1]} | {p['sr']:.2f} | {a['sr']:.2f} | {p['es']:.1f} | {a['es']:.1f} | "
                     f"{p['nq']:.1f} | {a['nq']:.1f} | {p['other']:.2f} / {a['other']:.2f} | "
                     f"{a['reach']:.2f} / {a['ik']:.2f} / {a['collision']:.2f} |")
    return head + "\n".join(lines)


def main(argv=None):
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    needs_critic = any(m.startswith("read-") for m in cfg.methods)
    critics = tuple(str(Path(cfg.critics) / f"{t}@{slug(cfg.llm)}") for t in cfg.tasks) if needs_critic else ()
    results = {}
    for i, (name, arms) in enumerate((("plain", False), ("arms", True))):
        folder = Path(cfg.compare[i]) if cfg.compare else Path(cfg.out) / name
        if not cfg.compare:
            evaluation.run(evaluation.EvaluateConfig(task=cfg.tasks, method=cfg.methods, llm=cfg.llm, critic=critics,
                                                     seeds=cfg.seeds, out=str(folder), arms=arms, progress=False))
        results[name] = rows(folder, cfg.tasks, cfg.methods)
    keys = [(t, m) for t in cfg.tasks for m in cfg.methods]
    print(f"\n{cfg.llm}, {cfg.seeds} seeds; feedback: failing proposals per episode\n")
    print(table(results, keys))
    pooled = {}
    for name, res in results.items():          # per family: the levels' means averaged
        fam = collections.defaultdict(list)
        for (t, m), r in res.items():
            fam[(t.split("/")[0] + "/*", m)].append(r)
        pooled[name] = {k: {f: float(np.mean([r[f] for r in v])) for f in v[0]} for k, v in fam.items()}
    print("\n" + table(pooled, [(f + "/*", m) for f in dict.fromkeys(t.split("/")[0] for t in cfg.tasks)
                                for m in cfg.methods]))


if __name__ == "__main__":
    guard(main)

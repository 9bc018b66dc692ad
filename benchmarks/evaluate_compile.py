"""What compiling costs an `evaluate` process: the non-LLM seconds of its first and later episodes,
and of a second process's first episode once the persistent compilation cache is warm.

    python benchmarks/evaluate_compile.py --task sweep/Y3_G3 --seeds 3 --json OUT.json

Runs `python -m experiments.evaluate` (Central Plan, the SIMULATED noisy-oracle at eps=0, whose
answers take no time: an episode's wall seconds are its non-LLM seconds) three times as separate
processes, each with its own --out: `cold` with an empty cache directory, `warm` with the same
directory afterwards, and `no-cache` with the cache turned off (READJAX_COMPILATION_CACHE=off).
Per run it reports every episode's wall seconds. The noisy-oracle's own jitted expert and verify
are the task's shared ones (`readjax.envs.compiled`), so they compile in the first episode too.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

from readjax.config import guard, parse


def run(task: str, seeds: int, method: str, out: Path, cache: str) -> dict:
    env = dict(os.environ, READJAX_COMPILATION_CACHE=cache, WANDB_MODE="disabled")
    cmd = [sys.executable, "-m", "experiments.evaluate", "--task", task, "--method", method,
           "--llm", "noisy-oracle:eps=0", "--seeds", str(seeds), "--out", str(out), "--progress", "false",
           "--cache", "false"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-4000:]}")
    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    seconds = [e["wall_seconds"] - sum(q["seconds"] for s in e["steps"] for q in s["queries"]) for e in episodes]
    return {"process_seconds": round(wall, 2), "episode_non_llm_seconds": [round(s, 3) for s in seconds],
            "steps": [e["steps_executed"] for e in episodes], "success": [e["success"] for e in episodes]}


@dataclasses.dataclass(frozen=True)
class Config:
    """The compile share of an evaluation."""
    task: str = "sweep/Y3_G3"       # the evaluated task
    method: str = "central"         # the evaluated method
    seeds: int = 3                  # episodes per run
    json: Optional[str] = None      # also write the results as JSON here


def main(argv=None) -> None:
    args = parse(Config, argv, description=__doc__.split("\n")[0])
    import jax
    results = {"task": args.task, "method": args.method, "seeds": args.seeds,
               "device": jax.devices()[0].device_kind, "backend": jax.default_backend(), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = str(tmp / "jax_cache")
        for name, cache_dir in (("cold", cache), ("warm", cache), ("no-cache", "off")):
            results["runs"][name] = run(args.task, args.seeds, args.method, tmp / name, cache_dir)
            print(name, results["runs"][name], flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(results, indent=2))
    print(f"\n{args.task}, {args.method}, {results['device']} ({results['backend']})")
    print("| run | process s | first episode s | later episodes s (median) |")
    print("|---|---|---|---|")
    for name, r in results["runs"].items():
        s = r["episode_non_llm_seconds"]
        later = f"{np.median(s[1:]):.2f}" if len(s) > 1 else "-"
        print(f"| {name} | {r['process_seconds']:.1f} | {s[0]:.2f} | {later} |")


if __name__ == "__main__":
    guard(main)

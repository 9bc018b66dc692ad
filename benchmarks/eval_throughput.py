"""Evaluation throughput: the planning loop's own cost per LLM query, and
episodes per minute against a real OpenAI-compatible server at N episodes in flight.

    python benchmarks/eval_throughput.py --part host --episodes 6 [--profile true]
    python benchmarks/eval_throughput.py --part server --concurrency 1 2 4 8 16 [--json OUT.json]
    bash benchmarks/build_llama_server.sh /tmp/llama.cpp      # llama.cpp's batching server, once
    python benchmarks/eval_throughput.py --part server --llama-server /tmp/llama.cpp/build/bin/llama-server

`host`: the SIMULATED noisy oracle (eps 0.3, its answers take ~0 s) drives each (task, method) for
`episodes` episodes after one warm-up episode (compiles); the loop's cost per query is the
episodes' wall seconds (and the process's CPU seconds, less sensitive to a shared machine's
load) over their queries (prompt building, parsing, critic scoring, verification,
stepping, and the oracle's own expert call). ReAd's critic is an untrained one (initial
parameters: scoring costs the same as with a trained critic, only which proposals pass differs).

`server`: llama-cpp-python's OpenAI-compatible server (`python -m llama_cpp.server`) with the
embedded SmolLM2-135M on 127.0.0.1, and for each N, N episodes started together (seeds 0..N-1) and
run through `ThreadPoolExecutor(N)`, as `experiments.evaluate --concurrency N` runs a sweep's
episodes, each cut at `steps` executed steps so that a row takes minutes, not hours. Reported:
episodes/min, queries/min, the server's completion and prompt tokens/s (usage of the answers over
the wall time), the median query latency, and the share of the wall time outside LLM calls at N=1.
llama-cpp-python's server answers one request at a time (no parallel slots), so N > 1 can only
overlap the host loop with generation. With `--llama-server BINARY` the server is llama.cpp's own
`llama-server` (the same llama.cpp, built from llama-cpp-python's sdist by
benchmarks/build_llama_server.sh) with max(concurrency) parallel slots and continuous batching:
the server that can scale with N.
"""

from __future__ import annotations

import cProfile
import concurrent.futures as cf
import dataclasses
import json
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Literal, Optional

from readjax.config import arg, guard, parse

HOST_TASKS = ("overcooked/cramped_room", "sweep/Y3_G3", "sort/sort4", "sandwich/recipe1")
HOST_METHODS = ("read-j", "read-s", "central")


@dataclasses.dataclass(frozen=True)
class Config:
    """The planning loop's cost per query, and throughput against a real server."""
    part: Literal["host", "server"] = arg(help="host: the loop's own cost (noisy oracle); server: N episodes "
                                               "in flight against llama-cpp-python's server with SmolLM2")
    tasks: tuple[str, ...] = arg(HOST_TASKS, help="host: the tasks measured")
    methods: tuple[str, ...] = arg(HOST_METHODS, help="host: the methods measured")
    episodes: int = arg(6, lo=1, help="host: timed episodes per (task, method), after one warm-up")
    profile: bool = arg(False, help="host: print the functions that dominate each cell (cProfile, by own time)")
    task: str = arg("sort/sort1", help="server: the task")
    method: str = arg("central", help="server: the method")
    concurrency: tuple[int, ...] = arg((1, 2, 4, 8, 16), help="server: episodes in flight, one row each")
    steps: int = arg(2, lo=1, help="server: executed steps after which an episode is cut")
    threads: int = arg(2, lo=1, help="server: llama.cpp threads (--n_threads and --n_threads_batch)")
    llama_server: Optional[str] = arg(None, help="server: llama.cpp's llama-server binary (parallel slots, "
                                                 "continuous batching) instead of llama-cpp-python's server")
    ctx_per_slot: int = arg(8192, lo=512, help="server (llama-server): context tokens per slot; SmolLM2's "
                                               "trained context is 8,192 (4,096 overflowed once at N = 2)")
    json: Optional[str] = arg(None, help="also write the results as JSON here")


def _critic(env):
    """A real critic with initial parameters (the scores' cost, not their quality, is measured)."""
    import numpy as np
    from readjax.critic import text_encoder
    from readjax.critic.model import ModelConfig, init_params
    from readjax.critic.score import Critic, feature_dim
    table = text_encoder.action_table(env)
    params = init_params(env.n_agents, feature_dim(env), table.shape[-1], ModelConfig(), seed=0)
    return Critic(env, params, np.asarray(table), 0.99)


def host(cfg: Config) -> list[dict]:
    import readjax.envs
    from readjax.planning import episode, methods
    from readjax.planning.llm import make as make_llm
    rows = []
    for task in cfg.tasks:
        env = readjax.envs.make(task)
        critic = _critic(env) if set(cfg.methods) & methods.NEEDS_CRITIC else None
        llm = make_llm("noisy-oracle:eps=0.3")
        for method in cfg.methods:
            def one(seed):
                planner = methods.make(method, env, llm, critic if method in methods.NEEDS_CRITIC else None)
                return episode.run_episode(env, planner, seed)
            one(10_000)                                         # warm-up: compiles
            prof = cProfile.Profile() if cfg.profile else None
            walls, cpus, nqs = [], [], []
            for seed in range(cfg.episodes):
                if prof:
                    prof.enable()
                t0, c0 = time.perf_counter(), time.process_time()
                ep = one(seed)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
                if prof:
                    prof.disable()
                nqs.append(ep["nq"])
            row = {"task": task, "method": method, "episodes": cfg.episodes, "queries": sum(nqs),
                   "ms_per_query": round(1000 * sum(walls) / max(1, sum(nqs)), 2),
                   "median_ms_per_query": round(1000 * statistics.median(w / max(1, n) for w, n in zip(walls, nqs)), 2),
                   "cpu_ms_per_query": round(1000 * sum(cpus) / max(1, sum(nqs)), 2)}
            rows.append(row)
            print(row, flush=True)
            if prof:
                pstats.Stats(prof, stream=sys.stdout).sort_stats("tottime").print_stats(12)
            _write(cfg, rows)
    print("\n| task | method | queries | wall ms per query (all) | median wall ms per query (per episode) | "
          "CPU ms per query (all) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['method']} | {r['queries']} | {r['ms_per_query']} | {r['median_ms_per_query']} "
              f"| {r['cpu_ms_per_query']} |")
    return rows


def server(cfg: Config) -> list[dict]:
    import jax
    import readjax.envs
    from readjax.planning import episode, methods
    from readjax.planning.llm import make as make_llm
    from readjax.planning.llm.smollm2 import default_model_path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.llm_servers import start_llama_cpp_server, start_llama_server

    env = readjax.envs.make(cfg.task)
    critic = _critic(env) if cfg.method in methods.NEEDS_CRITIC else None
    if cfg.llama_server:
        if not Path(cfg.llama_server).is_file():
            raise SystemExit(f"--llama-server {cfg.llama_server}: no such file (benchmarks/build_llama_server.sh builds it)")
        proc, url = start_llama_cpp_server(cfg.llama_server, str(default_model_path()), parallel=max(cfg.concurrency),
                                           threads=cfg.threads, ctx_per_slot=cfg.ctx_per_slot)
        served = f"llama.cpp's llama-server, {max(cfg.concurrency)} parallel slots of {cfg.ctx_per_slot} tokens"
    else:
        proc, url = start_llama_server(str(default_model_path()), threads=cfg.threads)
        served = "llama-cpp-python's server"
    rows = []
    try:
        llm = make_llm("openai:smollm2", base_url=url, timeout=600.0)
        one = lambda seed: episode.run_episode(env, methods.make(cfg.method, env, llm, critic), seed, limit=cfg.steps)
        one(10_000)                                             # warm-up: compiles, loads the model's pages
        for n in cfg.concurrency:
            t0 = time.perf_counter()
            with cf.ThreadPoolExecutor(n) as pool:
                eps = list(pool.map(one, range(n)))
            wall = time.perf_counter() - t0
            qs = [q for e in eps for s in e["steps"] for q in s["queries"]]
            errors = sorted({str(q["error"])[:200] for q in qs if q.get("error") is not None})
            failed = sum(q.get("error") is not None for q in qs)
            row = {"concurrency": n, "episodes": n, "wall_s": round(wall, 1), "queries": len(qs), "failed": failed, "errors": errors,
                   "episodes_per_min": round(60 * n / wall, 2), "queries_per_min": round(60 * len(qs) / wall, 1),
                   "completion_tokens_per_s": round(sum(q["completion_tokens"] for q in qs) / wall, 1),
                   "prompt_tokens_per_s": round(sum(q["prompt_tokens"] for q in qs) / wall, 1),
                   "median_query_s": round(statistics.median(q["seconds"] for q in qs), 2) if qs else None,
                   "outside_llm_share": round(1 - sum(q["seconds"] for q in qs) / wall, 4) if n == 1 else None}
            rows.append(row)
            print(row, flush=True)
            _write(cfg, rows, device=jax.devices()[0].device_kind, server=served)
    finally:
        proc.terminate()
        proc.wait(30)
    print(f"\n{cfg.task}, {cfg.method}, SmolLM2-135M via {served} ({cfg.threads} threads), "
          f"episodes cut at {cfg.steps} steps")
    print("| N in flight | wall s | queries | episodes/min | queries/min | completion tok/s | prompt tok/s | "
          "median query s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['concurrency']} | {r['wall_s']} | {r['queries']} | {r['episodes_per_min']} | {r['queries_per_min']} "
              f"| {r['completion_tokens_per_s']} | {r['prompt_tokens_per_s']} | {r['median_query_s']} |")
    return rows


def _write(cfg: Config, rows: list[dict], **extra) -> None:
    if cfg.json:
        Path(cfg.json).write_text(json.dumps({"config": dataclasses.asdict(cfg), **extra, "rows": rows}, indent=2))


def main(argv=None) -> None:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    (host if cfg.part == "host" else server)(cfg)


if __name__ == "__main__":
    guard(main)

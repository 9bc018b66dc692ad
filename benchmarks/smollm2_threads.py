"""SmolLM2 query latency against llama.cpp's thread count, on a machine other processes also use.

llama.cpp's worker threads busy-wait for each other at every graph node: with as many threads as
cores and another process on a core, each token waits for a descheduled thread. This measures the
in-process backend's engine (llama-cpp-python, the model the `smollm2` backend loads) at each
thread count, interleaved round by round so that every count sees the same load, and reports the
load average (other processes' demand for the cores) beside the timings.

    python benchmarks/smollm2_threads.py [--threads 1 2] [--rounds 5] [--busy 0] [--json OUT.json]

`--busy N` runs N CPU-bound processes (a Python busy loop each) beside the queries for the whole
measurement: the shared machine's other jobs, made reproducible.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import statistics
import time
from pathlib import Path
from typing import Optional

from readjax.config import arg, parse

PROMPT = ("You are Alice, a robot arm at a table with Bob and Chad. Blue, pink and yellow squares lie on "
          "panels 1 to 7; each robot reaches only some panels. " * 12 +
          "Propose your next action as: NAME Alice ACTION PICK <object> PLACE <panel>.")


@dataclasses.dataclass(frozen=True)
class Config:
    """SmolLM2 query latency per llama.cpp thread count, interleaved under the machine's load."""
    threads: tuple[int, ...] = arg((1, 2), help="llama.cpp thread counts (n_threads and n_threads_batch)")
    rounds: int = arg(5, lo=1, help="timed queries per thread count (after one warm-up each)")
    max_tokens: int = arg(60, lo=1, help="generated tokens per query")
    busy: int = arg(0, lo=0, hi=64, help="CPU-bound processes running beside the queries (other jobs' load)")
    json: Optional[str] = arg(None, help="also write the results as JSON here")


def _spin() -> None:
    while True:
        pass


def main(argv=None) -> dict:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    spinners = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(cfg.busy)]
    for p in spinners:
        p.start()
    try:
        return _measure(cfg)
    finally:
        for p in spinners:
            p.terminate()


def _measure(cfg: Config) -> dict:
    import llama_cpp
    from readjax.planning.llm.smollm2 import default_model_path
    path = str(default_model_path())
    llms = {t: llama_cpp.Llama(model_path=path, n_ctx=2048, n_threads=t, n_threads_batch=t, verbose=False)
            for t in cfg.threads}
    msgs = [{"role": "user", "content": PROMPT}]

    def query(t):
        t0 = time.perf_counter()
        out = llms[t].create_chat_completion(msgs, max_tokens=cfg.max_tokens, temperature=0.0)
        llms[t].reset()                         # no prompt cache between queries: each one evaluates it
        return time.perf_counter() - t0, out["usage"]

    for t in cfg.threads:
        query(t)                                # warm-up
    times = {t: [] for t in cfg.threads}
    loads = []
    for r in range(cfg.rounds):
        for t in cfg.threads:
            loads.append(os.getloadavg()[0])
            s, usage = query(t)
            times[t].append(s)
            print(f"round {r} threads {t}: {s:.2f} s ({usage['prompt_tokens']} prompt, "
                  f"{usage['completion_tokens']} generated tokens), load {loads[-1]:.2f}", flush=True)
    rows = [{"threads": t, "median_s": round(statistics.median(v), 3), "min_s": round(min(v), 3),
             "max_s": round(max(v), 3)} for t, v in times.items()]
    result = {"config": dataclasses.asdict(cfg), "cores": os.cpu_count(), "prompt_tokens": usage["prompt_tokens"],
              "load_min": round(min(loads), 2), "load_max": round(max(loads), 2), "rows": rows}
    print(f"\n{os.cpu_count()} cores, {cfg.busy} busy processes beside, load average {result['load_min']}-{result['load_max']}, "
          f"{usage['prompt_tokens']}-token prompt, {cfg.max_tokens} generated tokens")
    print("| threads | median s per query | min | max |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['threads']} | {r['median_s']} | {r['min_s']} | {r['max_s']} |")
    if cfg.json:
        Path(cfg.json).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()

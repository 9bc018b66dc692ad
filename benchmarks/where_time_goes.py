"""Where a command's wall time goes: JAX's tracing, lowering and XLA compiles summed per thread,
and a profile of the main thread's Python (what is not compiling: running, waiting, host work).

    python benchmarks/where_time_goes.py [--json FILE] [--top 25] -- -m experiments.train_critic --task overcooked/cramped_room ...

Everything after `--` is what `python` would be given (`-m MODULE args...` or `SCRIPT args...`);
it runs in this process (`runpy`), so its threads' compiles are counted too (train_critic's
ranking labels run on a thread of their own). Compile events are JAX's own
(`jax.monitoring` durations: jaxpr trace, jaxpr to MLIR, backend compile), summed by event and
thread; a persistent compilation cache hit makes a backend compile short. `--programs N` also
lists the N programs with the most XLA seconds (the events' `fun_name`: the jitted function's
name, per thread, with how many times it compiled, e.g. once per input shape). The profile is
cProfile's (the main thread; the device's Python 3.12 also counted a worker thread's calls): the
project's `top` functions by cumulative time, and every function's by its own time (waiting on a
device shows as the call that blocks).
"""

from __future__ import annotations

import cProfile
import collections
import dataclasses
import json
import pstats
import runpy
import sys
import threading
import time
from typing import Optional

from readjax.config import arg, guard, parse

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}


@dataclasses.dataclass
class Config:
    """Where a command's time goes (the command after `--`)."""
    json: Optional[str] = None   # also write the report as JSON here
    top: int = arg(25, lo=1, hi=1000, help="functions listed per profile view")
    programs: int = arg(0, lo=0, hi=10000, help="programs listed by XLA seconds (0: none)")


def listen(totals: dict, counts: dict, programs: dict) -> None:
    """Sum JAX's compile-stage durations into totals[(stage, thread)] (and counts), and the XLA
    compiles' into programs[(thread, function name)] = [seconds, compiles]."""
    import jax.monitoring
    lock = threading.Lock()

    def on_duration(event: str, seconds: float, fun_name: str = "?", **_):
        stage = EVENTS.get(event)
        if stage is None:
            return
        key = (stage, threading.current_thread().name)
        with lock:
            totals[key] += seconds
            counts[key] += 1
            if stage == "compile":
                row = programs[(key[1], fun_name)]
                row[0], row[1] = row[0] + seconds, row[1] + 1

    jax.monitoring.register_event_duration_secs_listener(on_duration)


def top_programs(programs: dict, n: int) -> list[dict]:
    """The n (thread, program) pairs with the most XLA seconds."""
    top = sorted(programs.items(), key=lambda kv: -kv[1][0])[:n]
    return [dict(thread=t, program=p, seconds=round(v[0], 3), compiles=v[1]) for (t, p), v in top]


def run_target(args: list[str]) -> None:
    """Run `args` as `python args...` would, in this process."""
    if not args:
        raise SystemExit("where_time_goes: give the command after `--` (-m MODULE ... or SCRIPT ...)")
    if args[0] == "-m":
        sys.argv = [args[1]] + args[2:]
        runpy.run_module(args[1], run_name="__main__", alter_sys=True)
    else:
        sys.argv = list(args)
        runpy.run_path(args[0], run_name="__main__")


def top_functions(prof: cProfile.Profile, n: int, by: str, ours: bool) -> list[dict]:
    """The `n` functions of the profile with the most `by` ("cumulative_s" or "own_s") time;
    `ours`: only the project's (readjax/, experiments/)."""
    stats = pstats.Stats(prof)
    rows = [dict(function=f"{path}:{line}({name})", calls=nc, own_s=round(tt, 3), cumulative_s=round(ct, 3))
            for (path, line, name), (_, nc, tt, ct, _) in stats.stats.items()
            if not ours or "/readjax/" in path or "/experiments/" in path]
    return sorted(rows, key=lambda r: -r[by])[:n]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    own, target = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    cfg = parse(Config, own, description=__doc__.split("\n")[0])
    out, top = cfg.json, cfg.top
    totals, counts = collections.defaultdict(float), collections.defaultdict(int)
    programs = collections.defaultdict(lambda: [0.0, 0])
    listen(totals, counts, programs)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    code = 0
    prof.enable()
    try:
        run_target(target)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        prof.disable()
    wall = time.perf_counter() - t0
    stages = [dict(stage=s, thread=t, seconds=round(v, 3), events=counts[(s, t)]) for (s, t), v in sorted(totals.items())]
    report = dict(command=target, wall_s=round(wall, 3), exit_code=code, compile_stages=stages,
                  main_thread_ours=top_functions(prof, top, "cumulative_s", True),
                  main_thread_own=top_functions(prof, top, "own_s", False),
                  programs=top_programs(programs, cfg.programs))
    print(f"\n## where the time went: wall {wall:.1f} s, exit {code}")
    for r in stages:
        print(f"  {r['stage']:8s} {r['thread']:24s} {r['seconds']:8.1f} s  ({r['events']} events)")
    if report["programs"]:
        print("  programs by XLA seconds:")
    for r in report["programs"]:
        print(f"  {r['seconds']:8.2f} s  {r['compiles']:4d}x  {r['thread']:24s} {r['program']}")
    for title, key in (("the project's functions, by cumulative time", "main_thread_ours"),
                       ("every function, by its own time", "main_thread_own")):
        print(f"  main thread, {title}:")
        for r in report[key]:
            print(f"  {r['cumulative_s']:8.1f} s cum  {r['own_s']:8.1f} s own  {r['calls']:>8}  {r['function']}")
    if out:
        with open(out, "w") as f:
            json.dump(report, f, indent=1)
    return code


if __name__ == "__main__":
    sys.exit(guard(main))

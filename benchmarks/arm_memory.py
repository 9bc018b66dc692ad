"""Memory of the jitted, batched step of tasks with arms (readjax/envs/rocobench/arms/batched.py):
XLA's temporary bytes of `ik.jit(jax.vmap(env.step))` at two or more batch sizes, and from them
the bytes each env adds (the slope between consecutive batch sizes), with the lowering and
compile times (wall, and the process's CPU seconds). Nothing runs: the program is lowered from the shapes of `env.reset` / `env.expert`
and compiled, and `compiled.memory_analysis()` reports what XLA's buffer assignment asks (the same
figure the GPU reports when it runs out of memory; on a CPU it is measured without one).

  --part step    the whole step (the arm planner, then MJX physics), as arm_throughput.py runs it
  --part plan    the arm planner alone (`env.arm_planner.plan`)
  --part waypoint  one waypoint of every agent's IK with its collision retry (`solve_waypoint`),
                 the body of the planner's IK scan
  --part check   one collision check of one configuration (`MjxChecker.one`), the unit of the
                 planner's collision chunks and of the IK's retry

With --baseline FILE (an earlier --json of this script) the rows are printed beside that run's
(same task, part and batch) with the ratios.

Usage: python benchmarks/arm_memory.py [--tasks sweep/Y3_G3,sort/sort4,sandwich/recipe4]
       [--batches 8,32] [--part step] [--json FILE] [--baseline FILE]
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import sys
import time
from typing import Optional

from readjax.config import arg, guard, lazy_import, parse

jax = lazy_import("jax")
jnp = lazy_import("jax.numpy")

MIB = 2 ** 20


@dataclasses.dataclass
class Config:
    """XLA temporary bytes per env of the jitted batched step of tasks with arms."""
    tasks: str = "sweep/Y3_G3,sort/sort4,sandwich/recipe4"   # comma-separated task names (made with arms=True)
    batches: str = "8,32"       # comma-separated batch sizes (two or more)
    part: str = arg("step", help="what is compiled: step (planner + physics), plan (the arm planner alone), "
                                 "waypoint (one IK waypoint with its retry) or check (one collision check)")
    json: Optional[str] = None  # also write the rows as JSON here
    baseline: Optional[str] = None  # an earlier --json of this script: print its rows beside these


def program(env, part: str):
    """The jitted batched function of `part` and a function of the batch size giving its
    arguments' shapes (jax.ShapeDtypeStruct trees)."""
    from readjax.envs.rocobench.arms import ik

    planner = env.arm_planner
    fns = {"step": env.step, "plan": planner.plan, "check": planner.checker.one,
           "waypoint": lambda *a: planner.solve_waypoint(*a[:6], a[6:])}
    if part not in fns:
        raise ValueError(f"--part must be one of {', '.join(fns)}, got {part!r}")

    def shapes(batch):
        keys = jax.random.split(jax.random.key(0), batch)
        states = jax.eval_shape(jax.vmap(env.reset), keys)
        actions = jax.eval_shape(jax.vmap(env.expert), states)
        if part in ("step", "plan"):
            return (states, actions) + ((jax.eval_shape(lambda: keys),) if part == "plan" else ())
        sp, n = planner.space, planner.n
        f32 = lambda *s: jax.ShapeDtypeStruct((batch,) + s, jnp.float32)
        ctx = (jax.ShapeDtypeStruct((batch, n), jnp.int32), f32(n, 7), states.qpos,
               jax.ShapeDtypeStruct((batch, sp.L, sp.L), jnp.bool_))
        if part == "check":
            return (f32(sp.nq_arms), ctx[2], ctx[0], ctx[1], ctx[3])
        return (f32(sp.nq_arms), f32(n, 3), f32(n, 4), jax.ShapeDtypeStruct((batch, n), jnp.bool_),
                jax.eval_shape(lambda: keys), f32(sp.nq_arms)) + ctx

    return ik.jit(jax.vmap(fns[part])), shapes


def measure(fn, args):
    """(memory stats as a dict of bytes, lowering seconds, compile seconds, and the process's CPU
    seconds of each: on a shared machine the wall times follow the load, the CPU times less) of
    fn at args."""
    t0, c0 = time.perf_counter(), time.process_time()
    lowered = fn.lower(*args)
    t1, c1 = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    t2, c2 = time.perf_counter(), time.process_time()
    m = compiled.memory_analysis()
    keys = ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes", "generated_code_size_in_bytes")
    mem = {k.replace("_size_in_bytes", ""): int(getattr(m, k)) for k in keys}
    return mem, t1 - t0, t2 - t1, dict(lower_cpu_s=c1 - c0, compile_cpu_s=c2 - c1)


def per_env(rows):
    """Each row's bytes per env: the temp slope from the previous batch size of its task (None for
    the first), and the task's median slope."""
    out = {}
    for task in dict.fromkeys(r["task"] for r in rows):
        mine = sorted((r for r in rows if r["task"] == task), key=lambda r: r["batch"])
        slopes = []
        for a, b in zip(mine, mine[1:]):
            b["bytes_per_env"] = (b["temp"] - a["temp"]) / (b["batch"] - a["batch"])
            slopes.append(b["bytes_per_env"])
        out[task] = statistics.median(slopes) if slopes else None
    return out


def table(rows, medians, base=None):
    """Markdown rows: batch, temp, per env, compile; with `base` (rows of a baseline run) its
    figures and the ratios beside them."""
    find = {(r["task"], r["part"], r["batch"]): r for r in (base or {}).get("rows", [])}
    head = "| task | part | batch | temp MiB | MiB/env | lower s | compile s |"
    if base:
        head += " baseline temp MiB | baseline MiB/env | baseline compile s | temp ratio | per-env ratio |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        pe = r.get("bytes_per_env")
        line = (f"| {r['task']} | {r['part']} | {r['batch']} | {r['temp'] / MIB:,.1f} | "
                f"{'' if pe is None else f'{pe / MIB:.3f}'} | {r['lower_s']:.1f} | {r['compile_s']:.1f} |")
        b = find.get((r["task"], r["part"], r["batch"]))
        if base and b:
            bpe = b.get("bytes_per_env")
            ratio = "" if not (pe and bpe) else f"{pe / bpe:.3f}"
            line += (f" {b['temp'] / MIB:,.1f} | {'' if bpe is None else f'{bpe / MIB:.3f}'} | "
                     f"{b['compile_s']:.1f} | {r['temp'] / max(b['temp'], 1):.3f} | {ratio} |")
        elif base:
            line += " | | | | |"
        lines.append(line)
    lines.append("")
    lines += [f"median per env, {t}: {'-' if m is None else f'{m / MIB:.3f} MiB ({m:,.0f} bytes)'}"
              for t, m in medians.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    import readjax.envs

    batches = sorted({int(b) for b in cfg.batches.split(",") if b.strip()})
    if len(batches) < 2:
        raise ValueError("--batches needs two or more batch sizes (the per-env bytes are their slope)")
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    print(f"device {device}, jax {jax.__version__}, part {cfg.part}, batches {batches}", flush=True)
    rows = []
    for name in (t.strip() for t in cfg.tasks.split(",") if t.strip()):
        env = readjax.envs.make(name, arms=True)
        fn, shapes = program(env, cfg.part)
        for b in batches:
            mem, lower_s, compile_s, cpu = measure(fn, shapes(b))
            rows.append(dict(task=name, part=cfg.part, batch=b, lower_s=lower_s, compile_s=compile_s, **cpu, **mem))
            print(f"{name:<18}{cfg.part:<6}{b:>7}  temp {mem['temp'] / MIB:10,.1f} MiB  lower {lower_s:6.1f}s "
                  f"({cpu['lower_cpu_s']:.1f} CPU s)  compile {compile_s:6.1f}s ({cpu['compile_cpu_s']:.1f} CPU s)",
                  flush=True)
            medians = per_env(rows)
            if cfg.json:
                with open(cfg.json, "w") as f:
                    json.dump(dict(device=device, jax=jax.__version__, part=cfg.part, rows=rows,
                                   median_bytes_per_env=medians), f, indent=1)
    base = None
    if cfg.baseline:
        with open(cfg.baseline) as f:
            base = json.load(f)
    print(f"\n## XLA temporary bytes of the jitted batched {cfg.part}, device {device}, jax {jax.__version__}\n")
    print(table(rows, per_env(rows), base))
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

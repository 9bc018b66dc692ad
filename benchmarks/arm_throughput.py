"""Tasks with arms: high-level transitions/s of the jitted, batched step (the arm planner
of readjax/envs/rocobench/arms/batched.py, then MJX physics) and of `step_host` (the host planner, C
MuJoCo) for one env.

  jit    `batch` envs from `env.reset` (random starts), `steps` high-level steps under one lax.scan,
         each jit(vmap(env.expert)) -> jit(vmap(env.step)) with the arms (every expert joint action
         is planned: reach, IK, collision-checked paths), envs that are done reset; a checksum of
         rewards / dones / successes / arm codes returned. Compiled with `ik.jit` (on a CPU, XLA's
         fusion emitters off). The first call (trace + compile + one run) is reported apart from the
         median of `reps` timed calls (`compile s` = first call less the median).
  host   one env, `env.step_host` with the expert's actions from reset, reset when done (the host
         planner: reach, IK in numpy + C MuJoCo, collision checks in C MuJoCo; physics in C MuJoCo);
         the first step (jit of the rules, the verifier's set-up) is reported as compile.

Usage: python benchmarks/arm_throughput.py [--tasks sweep/Y3_G3,sandwich/recipe4,sort/sort4]
       [--batches 1,8,32] [--steps 2] [--reps 3] [--host-steps 20] [--shares none,0.125] [--json FILE]

The jit rows are timed for each of `shares` (the planner's sub-batch, `batched.cond_some`; "none"
is `cond_any`: the skippable work for every lane as soon as one lane needs it), side by side.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import Optional

from readjax.config import arg, guard, lazy_import, parse

jax = lazy_import("jax")
jnp = lazy_import("jax.numpy")

CPU_BATCHES = (1, 8, 32)
GPU_BATCHES = (4096, 16384)


@dataclasses.dataclass
class Config:
    """Transitions/s of tasks with arms: the jitted batched step and the host step."""
    tasks: str = "sweep/Y3_G3,sandwich/recipe4,sort/sort4"   # comma-separated task names (made with arms=True)
    batches: str = ""           # comma-separated batch sizes; empty: 1,8,32 on CPU, 4096,16384 on GPU
    steps: int = arg(2, lo=1, help="high-level steps per jitted call under lax.scan")
    reps: int = arg(3, lo=1, help="timed calls per row (median)")
    host_steps: int = arg(20, lo=0, help="timed step_host transitions per task (0 skips the host rows)")
    shares: str = "0.125"       # comma-separated sub-batch shares of the jitted planner (`batched.cond_some`); "none": `cond_any`
    json: Optional[str] = None  # also write the rows as JSON here


def rollout_fn(env, batch: int, steps: int):
    """jitted run(key) -> checksum: `batch` envs from reset, `steps` expert steps with the arms,
    reset on done."""
    from readjax.envs.rocobench.arms import ik as IK
    v_reset, v_expert, v_step = jax.vmap(env.reset), jax.vmap(env.expert), jax.vmap(env.step)

    def body(carry, key):
        state, acc = carry
        state, reward, done, info = v_step(state, v_expert(state))
        fresh = v_reset(jax.random.split(key, batch))
        state = jax.tree.map(lambda n, o: jnp.where(done.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), fresh, state)
        acc = acc + reward.sum() + done.sum() + info["success"].sum() + info["violations"].sum()
        return (state, acc), None

    def run(key):
        k0, k1 = jax.random.split(key)
        state = v_reset(jax.random.split(k0, batch))
        (_, acc), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32)), jax.random.split(k1, steps))
        return acc

    return IK.jit(run)


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    sys.path.insert(0, os.path.dirname(__file__))
    import peers
    from rocobench_throughput import host_row

    import readjax.envs
    from readjax.envs.rocobench.arms import armed
    shares = [None if x.strip() == "none" else float(x) for x in cfg.shares.split(",") if x.strip()]

    gpu = jax.default_backend() == "gpu"
    batches = tuple(int(b) for b in cfg.batches.split(",") if b.strip()) or (GPU_BATCHES if gpu else CPU_BATCHES)
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    print(f"device {device}, jax {jax.__version__}, expert actions from reset, {cfg.steps} steps per call, "
          f"median of {cfg.reps}", flush=True)
    rows = []

    def add(task, backend, batch, tps, compile_s, **extra):
        rows.append(dict(task=task, backend=backend, batch=batch, transitions_per_s=tps, compile_s=compile_s, **extra))
        backend = backend + (f" {extra['share']}" if "share" in extra else "")
        if cfg.json:
            with open(cfg.json, "w") as f:
                json.dump(dict(device=device, jax=jax.__version__, steps=cfg.steps, reps=cfg.reps, rows=rows), f, indent=1)
        print(f"{task:<18}{backend:<10}{batch:>7}{tps:>12,.2f} transitions/s  compile {compile_s:.1f}s", flush=True)

    for name in (t.strip() for t in cfg.tasks.split(",") if t.strip()):
        env = readjax.envs.make(name, arms=True)
        if cfg.host_steps:
            t0 = time.perf_counter()
            tps, first, physics = host_row(env, cfg.host_steps)
            add(name, "host", 1, tps, first, physics_share=physics, wall_s=time.perf_counter() - t0)
        for share in shares:
            armed_env = armed.ArmedTask(env.task, env.params, share=share)
            for b in batches:
                med, first = peers.time_jitted(rollout_fn(armed_env, b, cfg.steps), cfg.reps)
                add(name, "jit", b, b * cfg.steps / med, first - med, run_s=med, first_call_s=first, share=share)

    print(f"\n## Tasks with arms, transitions/s, device {device}, jax {jax.__version__}; jit: expert actions "
          f"from reset, {cfg.steps} steps under lax.scan, reset on done, median of {cfg.reps}\n")
    print("| task | backend | share | batch | transitions/s | compile s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['backend']} | {r.get('share', '')} | {r['batch']} | {r['transitions_per_s']:,.2f} | "
              f"{r['compile_s']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

"""DV-RoCoBench (MuJoCo / MJX) transitions per second: jit(vmap(step)) on MJX and C MuJoCo on the host.

One high-level transition is `readjax.envs.rocobench.physics.SUBSTEPS` physics substeps (the
scripted approach / carry / settle motion of a joint action), so substeps/s = transitions/s * SUBSTEPS.

  mjx    `batch` envs: reset, then `steps` high-level steps under one lax.scan, each step
         jit(vmap(env.expert)) -> jit(vmap(env.step)), envs that are done reset (a new random
         start), a scalar checksum of rewards / dones / successes returned so XLA keeps the work.
         The first call (compile + one run) is timed apart from the median of `reps` timed calls
         (block_until_ready; the key differs between calls); `compile s` is the first call less
         the median.
  host   one env, `env.step_host` (the same verification and motion, physics in C MuJoCo), expert
         actions from a jitted `env.expert`, reset when done; the first step (jit of the host's
         plan / finish functions) is reported as compile. `physics s` is the share of the time spent
         inside the C MuJoCo substeps; the rest is the jitted verification / bookkeeping calls.
  mjx physics  (--physics-only) the vmapped MJX substeps alone (`env.physics.run` on a fixed
         schedule from the start state, no verification, no expert), to see where time goes.

Tasks that do not exist yet (their module is not written) are skipped with a message.

Usage: python benchmarks/rocobench_throughput.py [--tasks sort/sort4,sweep/Y3_G3] [--batches 1,16,64,256]
       [--reps 3] [--host-steps 60] [--json FILE]
Prints one markdown table last (and writes it as JSON with --json).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import Optional

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(__file__))
import peers  # noqa: E402

import readjax.envs  # noqa: E402
from readjax.config import guard, parse  # noqa: E402
from readjax.envs.rocobench import physics  # noqa: E402

CPU_BATCHES = (1, 16, 64, 256)
GPU_BATCHES = (1024, 4096, 16384)


@dataclasses.dataclass
class Config:
    """DV-RoCoBench transitions per second (MJX under jit+vmap, and C MuJoCo on the host)."""
    tasks: str = "sort/sort4,sweep/Y3_G3,sandwich/recipe4"   # comma-separated task names
    batches: str = ""               # comma-separated MJX batch sizes; empty: 1,16,64,256 on CPU, 1024,4096,16384 on GPU
    steps: int = 15                 # high-level steps per jitted call under lax.scan (15 = the tasks' horizon)
    reps: int = 3                   # timed calls per row (median)
    host_steps: int = 60            # timed C MuJoCo transitions per task (0 skips the host rows)
    physics_only: bool = False      # also time the vmapped MJX substeps alone (no verification / expert)
    json: Optional[str] = None      # also write the rows as JSON here

def _where(done, new, old):
    return jax.tree.map(lambda n, o: jnp.where(done.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), new, old)


def mjx_rollout_fn(env, batch: int, steps: int):
    """jitted run(key) -> checksum: `batch` envs from reset, `steps` expert steps, reset on done."""
    v_reset, v_expert, v_step = jax.vmap(env.reset), jax.vmap(env.expert), jax.vmap(env.step)

    def body(carry, key):
        state, acc = carry
        state, reward, done, info = v_step(state, v_expert(state))
        state = _where(done, v_reset(jax.random.split(key, batch)), state)
        acc = acc + reward.sum() + done.sum() + info["success"].sum()
        return (state, acc), None

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        state = v_reset(jax.random.split(k0, batch))
        (_, acc), _ = jax.lax.scan(body, (state, jnp.zeros((), jnp.float32)), jax.random.split(k1, steps))
        return acc

    return run


def mjx_physics_fn(env, batch: int, steps: int):
    """jitted run(key) -> checksum: only the MJX substeps of `steps` transitions (a fixed schedule:
    every robot moves to the first object and back, no welds switched) from `batch` start states."""
    phys = env.physics
    v_run = jax.vmap(phys.run, in_axes=(0, 0, None, None))

    @jax.jit
    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, batch))
        s0 = jax.tree.map(lambda x: x[0], state)
        n_rob = s0.mocap.shape[0]
        target = jnp.broadcast_to(s0.qpos[:3] + jnp.array([0.0, 0.0, 0.05]), (n_rob, 3))
        motion = physics.Motion(pick=target, place=s0.mocap, lift=jnp.full((n_rob,), 0.1),
                          grasp=jnp.zeros_like(s0.eq), release=jnp.zeros_like(s0.eq), attach=jnp.zeros_like(s0.eq))
        mocap, eq = physics.schedule(motion, s0.mocap, s0.eq)

        def body(c, _):
            qpos, qvel = v_run(c[0], c[1], mocap, eq)
            return (qpos, qvel), None

        (qpos, qvel), _ = jax.lax.scan(body, (state.qpos, state.qvel), None, length=steps)
        return qpos.sum() + qvel.sum()

    return run


def host_row(env, n_steps: int):
    """C MuJoCo, one env: (transitions/s, first-step seconds, share of time in the C substeps)."""
    expert, reset = jax.jit(env.expert), jax.jit(env.reset)
    key = jax.random.key(0)
    state = reset(key)
    t0 = time.perf_counter()
    jax.block_until_ready(env.step_host(state, expert(state)))       # jit of plan / finish / expert
    jax.block_until_ready(reset(jax.random.fold_in(key, 2**31)))         # and of the reset-on-done path
    first = time.perf_counter() - t0
    timings = {"physics_s": 0.0}                                     # the C substeps' share
    t0 = time.perf_counter()
    for i in range(n_steps):
        state, _, done, _ = env.step_host(state, expert(state), timings=timings)
        if bool(done):
            state = reset(jax.random.fold_in(key, i))
    jax.block_until_ready(state)
    total = time.perf_counter() - t0
    return n_steps / total, first, timings["physics_s"] / total


def make_task(name: str):
    try:
        env = readjax.envs.make(name)
    except (ImportError, AttributeError, KeyError, ValueError) as e:   # the task's module is not written yet
        print(f"skipping {name}: {type(e).__name__}: {e}", flush=True)
        return None
    return env


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    gpu = jax.default_backend() == "gpu"
    batches = tuple(int(b) for b in cfg.batches.split(",") if b.strip()) or (GPU_BATCHES if gpu else CPU_BATCHES)
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    print(f"device {device}, jax {jax.__version__}, SUBSTEPS {physics.SUBSTEPS}, {cfg.steps} steps per call, "
          f"median of {cfg.reps}", flush=True)
    rows = []

    def save():
        if cfg.json:
            with open(cfg.json, "w") as f:
                json.dump(dict(device=device, jax=jax.__version__, substeps=physics.SUBSTEPS, steps=cfg.steps,
                               reps=cfg.reps, rows=rows), f, indent=1)

    def add(task, backend, batch, tps, compile_s, **extra):
        rows.append(dict(task=task, backend=backend, batch=batch, transitions_per_s=tps,
                         substeps_per_s=tps * physics.SUBSTEPS, compile_s=compile_s, **extra))
        save()                                   # after every row, so a run cut short keeps what it has
        print(f"{task:<18}{backend:<14}{batch:>7}{tps:>14,.0f} transitions/s{tps * physics.SUBSTEPS:>14,.0f} substeps/s"
              f"  compile {compile_s:.1f}s", flush=True)

    for name in (t.strip() for t in cfg.tasks.split(",") if t.strip()):
        env = make_task(name)
        if env is None:
            continue
        m = env.mj_model
        print(f"{name}: {m.nbody} bodies, {m.ngeom} geoms, {m.neq} welds, nv {m.nv}, "
              f"solver iterations {m.opt.iterations}, ls_iterations {m.opt.ls_iterations}", flush=True)
        if cfg.host_steps:
            tps, first, share = host_row(env, cfg.host_steps)
            add(name, "C MuJoCo", 1, tps, first, physics_share=share)
        for b in batches:
            # compile s = the first call (compile + one run) less the median run
            med, first = peers.time_jitted(mjx_rollout_fn(env, b, cfg.steps), cfg.reps)
            add(name, "mjx", b, b * cfg.steps / med, first - med, run_s=med, first_call_s=first)
            if cfg.physics_only:
                med, first = peers.time_jitted(mjx_physics_fn(env, b, cfg.steps), cfg.reps)
                add(name, "mjx physics", b, b * cfg.steps / med, first - med, run_s=med, first_call_s=first)

    print(f"\n## DV-RoCoBench transitions/s, device {device}, jax {jax.__version__}; "
          f"1 transition = {physics.SUBSTEPS} substeps; mjx: expert policy, {cfg.steps} steps under lax.scan, "
          f"reset on done, median of {cfg.reps}\n")
    print("| task | backend | batch | transitions/s | substeps/s | compile s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['backend']} | {r['batch']} | {r['transitions_per_s']:,.0f} | "
              f"{r['substeps_per_s']:,.0f} | {r['compile_s']:.1f} |")
    host = [r for r in rows if r["backend"] == "C MuJoCo"]
    if host:
        print("\nC MuJoCo share of host-step time inside the physics substeps: "
              + ", ".join(f"{r['task']} {r['physics_share']:.0%}" for r in host))
    save()
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

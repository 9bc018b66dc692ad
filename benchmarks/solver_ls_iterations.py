"""MJX line-search iterations of a tabletop task: the expert's transitions/s and how far its
states move, each count side by side in one process.

    python benchmarks/solver_ls_iterations.py --task sandwich/recipe4 --batch 16384 --ls 8,4 [--json OUT]

Each count of `ls` sets the MJX model's `opt.ls_iterations` (the scene's MJCF says 8) and times
the expert rollout of `rocobench_throughput.py` (`batch` envs, `steps` high-level steps under one
scan, reset on done; the median of `reps` calls after the compiling one). Then 256 envs from the
same keys run `steps` steps without a reset, and the row gives the largest qpos difference from
the first count's final states, whether every step's reward is the same, and the share of envs
that succeeded. With `host_seeds`, the expert's C MuJoCo episodes (`step_host`, seeds 0..N-1) with
the host model's `ls_iterations` set the same way: the largest final object-position change from
the first count's, and whether every episode succeeds in the same number of steps.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Optional

from readjax.config import arg, guard, lazy_import, parse

sys.path.insert(0, os.path.dirname(__file__))
jax = lazy_import("jax")
np = lazy_import("numpy")


@dataclasses.dataclass
class Config:
    """MJX line-search iterations: transitions/s and the states' difference."""
    task: str = "sandwich/recipe4"   # a tabletop task
    batch: int = arg(16384, lo=1, hi=1_000_000, help="envs of the timed rollout")
    steps: int = arg(15, lo=1, hi=1000, help="high-level steps per call")
    reps: int = arg(2, lo=1, hi=100, help="timed calls (median)")
    ls: str = "8,4"                  # comma-separated ls_iterations counts, the first the reference
    host_seeds: int = arg(0, lo=0, hi=100, help="expert episodes in C MuJoCo per count (0: none)")
    json: Optional[str] = None       # also write the rows as JSON here


def final_states(env, n: int, steps: int):
    """(final states, (rewards, successes)) of `n` envs from fixed keys, `steps` expert steps."""
    v_reset, v_expert, v_step = jax.vmap(env.reset), jax.vmap(env.expert), jax.vmap(env.step)

    @jax.jit
    def run(key):
        def body(state, _):
            state, reward, _, info = v_step(state, v_expert(state))
            return state, (reward, info["success"])
        return jax.lax.scan(body, v_reset(jax.random.split(key, n)), None, length=steps)

    return jax.device_get(run(jax.random.key(7)))


def host_finals(name: str, ls: int, seeds: int) -> list:
    """[(steps to success or None, final object xyz)] of the expert in C MuJoCo, `ls` line-search iterations."""
    import scene_rows
    import readjax.envs
    env = readjax.envs.make(name)
    env.mj_model.opt.ls_iterations = ls           # the host physics steps this model
    expert = jax.jit(env.expert)
    out = []
    for seed in range(seeds):
        n, state = scene_rows.expert_episode(env, expert, jax.random.key(seed))
        out.append((n, np.asarray(state.qpos).reshape(-1, 7)[:, :3]))
    return out


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    import peers
    import rocobench_throughput
    import readjax.envs
    env = readjax.envs.make(cfg.task)
    ph = env.physics
    base = ph.model
    rows, ref, host_ref = [], None, None
    for ls in [int(x) for x in cfg.ls.split(",") if x.strip()]:
        ph.model = base.replace(opt=base.opt.replace(ls_iterations=ls))
        ph.run = jax.jit(ph.substeps)        # traced afresh with this model
        med, first = peers.time_jitted(rocobench_throughput.mjx_rollout_fn(env, cfg.batch, cfg.steps), cfg.reps)
        state, (reward, success) = final_states(env, 256, cfg.steps)
        ref = ref or (state, reward)
        row = dict(task=cfg.task, ls_iterations=ls, batch=cfg.batch, steps=cfg.steps, reps=cfg.reps,
                   transitions_per_s=cfg.batch * cfg.steps / med, first_call_s=first, median_s=med,
                   qpos_max_diff=float(np.abs(np.asarray(state.qpos) - np.asarray(ref[0].qpos)).max()),
                   rewards_equal=bool((np.asarray(reward) == np.asarray(ref[1])).all()),
                   success=float(np.asarray(success).any(0).mean()), device=jax.devices()[0].device_kind)
        if cfg.host_seeds:
            host = host_finals(cfg.task, ls, cfg.host_seeds)
            host_ref = host_ref or host          # the first count's episodes, the reference
            row.update(host_max_dxyz_mm=1000 * max(float(np.abs(a[1] - b[1]).max()) for a, b in zip(host, host_ref)),
                       host_same_steps=all(a[0] == b[0] and a[0] is not None for a, b in zip(host, host_ref)))
        rows.append(row)
        print(json.dumps(row), flush=True)
    if cfg.json:
        with open(cfg.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

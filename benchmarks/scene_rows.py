"""The tabletop tasks' MJX constraint sizes, and the expert's MJX transitions/s at a small batch.

For every DV-RoCoBench level (sweep / sandwich / sort, `readjax.envs.names()`), from the MJX model
and the `mjx.Data` the collision pipeline allocates (`mjx.make_data`):

  welds          the MJX model's equality constraints (neq): each is 6 rows, active or not (the
                 scene's welds, one per robot and object, are merged per object: physics.py)
  contacts       contact slots (d.ncon): every geom pair the collision functions evaluate each
                 substep (after MJX's `max_geom_pairs` broad phase where the scene sets it) gives
                 its function's fixed number of contacts, live or not (plane-box, box-box: 4)
  contact rows   their constraint rows (condim 3 pyramidal: 4 per contact; condim 1: 1)
  rows           all constraint rows (nefc): the solver's Hessian costs rows x nv^2 per iteration
  iterations     the solver's Newton iterations (under vmap MJX runs all of them for every env)

with --cost true, XLA's cost analysis of one vmapped `mjx.step` (one substep, no task logic), per env:

  GFLOP, MB      floating-point operations and bytes accessed (what a GPU at large batch spends
                 its time on); XLA counts a while loop's body once, so the solver's iterations
                 past the first are not in it

with --poses N, what the task's model (`scene.build_model`) changes against the MJCF as written
(`scene.build_xml`: 4 solver iterations, no pair cap), in C MuJoCo, over the expert's episodes
from seeds 0..N-1:

  max dxyz mm    the largest difference of an object's final position
  same steps     whether both solve every episode in the same number of steps

and, unless --speed false, the expert's transitions/s in MJX on this machine: `batch` envs under
jit(vmap), `steps` high-level steps in one lax.scan, reset on done (the rollout of
benchmarks/rocobench_throughput.py), median of `reps` timed calls after the compiling one.

Usage: python benchmarks/scene_rows.py [--tasks sandwich/recipe4,...] [--batch 64] [--speed false]
       [--cost true] [--poses 3] [--json FILE]
Prints one markdown table last (and writes it as JSON with --json).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import peers  # noqa: E402
import rocobench_throughput  # noqa: E402

import readjax.envs  # noqa: E402
from readjax.config import guard, parse  # noqa: E402
from readjax.envs.rocobench import LEVELS, scene  # noqa: E402  (scene sets MuJoCo up first)
import mujoco  # noqa: E402
from mujoco import mjx  # noqa: E402


@dataclasses.dataclass
class Config:
    """The tabletop tasks' MJX constraint rows and the expert's transitions/s at a small batch."""
    tasks: str = ""                 # comma-separated task names; empty: every sweep / sandwich / sort level
    batch: int = 64                 # MJX batch of the speed column
    steps: int = 15                 # high-level steps per jitted call (15 = the tasks' horizon)
    reps: int = 3                   # timed calls (median)
    speed: bool = True              # time the expert (false: the sizes alone, no compiles)
    cost: bool = False              # XLA's flops / bytes of one vmapped MJX substep per env (one compile)
    poses: int = 0                  # expert episodes (C MuJoCo) against the MJCF as written (0: none)
    json: Optional[str] = None      # also write the rows as JSON here


def tabletop_tasks() -> list[str]:
    families = tuple(LEVELS)
    return [n for n in readjax.envs.names() if n.split("/")[0] in families]


def sizes(env) -> dict:
    """The MJX model's constraint sizes (the module docstring's columns)."""
    phys = env.physics
    impl = phys.data._impl                     # mjx keeps the static sizes on the JAX implementation
    dims = [int(x) for x in impl.contact.dim]
    m = env.mj_model
    rows_per = {1: 1, 3: 4, 4: 6, 6: 10}        # pyramidal cone: 2 (condim - 1) rows, 1 for condim 1
    return dict(welds=int(phys.model.neq), scene_welds=int(m.neq), eq_rows=int(impl.ne), contacts=int(impl.ncon),
                contact_rows=sum(rows_per[c] for c in dims),
                rows=int(impl.nefc), nv=int(m.nv), iterations=int(m.opt.iterations))


def substep_cost(env, batch: int) -> dict:
    """XLA's cost analysis of one MJX substep of `batch` envs under vmap, per env."""
    phys = env.physics
    step = jax.vmap(lambda q, v: mjx.step(phys.model, phys.data.replace(qpos=q, qvel=v)).qpos)
    q = jnp.broadcast_to(phys.data.qpos, (batch,) + phys.data.qpos.shape)
    v = jnp.broadcast_to(phys.data.qvel, (batch,) + phys.data.qvel.shape)
    cost = jax.jit(step).lower(q, v).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return dict(gflop=cost["flops"] / batch / 1e9, mbytes=cost["bytes accessed"] / batch / 1e6)


def expert_episode(env, expert, key, limit: int = 15):
    """(steps to success or None, final state) of the expert in C MuJoCo."""
    state = env.reset(key)
    for t in range(limit):
        state, _, _, info = env.step_host(state, expert(state))
        if bool(info["success"]):
            return t + 1, state
    return None, state


def pose_change(name: str, seeds: int) -> dict:
    """The task's model against the MJCF as written, over the expert's episodes (module docstring)."""
    envs = [readjax.envs.make(name), readjax.envs.make(name)]
    envs[1].mj_model = mujoco.MjModel.from_xml_string(scene.build_xml(envs[1].spec))
    experts = [jax.jit(e.expert) for e in envs]
    worst, same = 0.0, True
    for seed in range(seeds):
        (n0, s0), (n1, s1) = (expert_episode(e, x, jax.random.key(seed)) for e, x in zip(envs, experts))
        xyz0, xyz1 = (np.asarray(s.qpos).reshape(-1, 7)[:, :3] for s in (s0, s1))
        worst, same = max(worst, float(np.abs(xyz0 - xyz1).max())), same and n0 == n1 and n0 is not None
    return dict(max_dxyz_mm=1000 * worst, same_steps=same)


def speed(env, batch: int, steps: int, reps: int) -> tuple[float, float]:
    """(transitions/s, compile s) of the expert in MJX, `batch` envs."""
    run = rocobench_throughput.mjx_rollout_fn(env, batch, steps)
    med, first = peers.time_jitted(run, reps)
    return batch * steps / med, first - med


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    names = [t.strip() for t in cfg.tasks.split(",") if t.strip()] or tabletop_tasks()
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    print(f"device {device}, jax {jax.__version__}, batch {cfg.batch}, {cfg.steps} steps per call, "
          f"median of {cfg.reps}", flush=True)
    rows = []
    for name in names:
        env = readjax.envs.make(name)
        row = dict(task=name, **sizes(env))
        if cfg.cost:
            row.update(substep_cost(env, cfg.batch))
        if cfg.poses:
            row.update(pose_change(name, cfg.poses))
        if cfg.speed:
            row["transitions_per_s"], row["compile_s"] = speed(env, cfg.batch, cfg.steps, cfg.reps)
        rows.append(row)
        print(json.dumps(row), flush=True)
        if cfg.json:
            with open(cfg.json, "w") as f:
                json.dump(dict(device=device, jax=jax.__version__, batch=cfg.batch, steps=cfg.steps,
                               reps=cfg.reps, rows=rows), f, indent=1)
    print(f"\n## Tabletop MJX constraint sizes; expert transitions/s at batch {cfg.batch}, device {device}\n")
    print("| task | welds | eq rows | contacts | contact rows | rows (nefc) | nv | iterations | "
          "GFLOP / substep | MB / substep | max dxyz mm | same steps | transitions/s | compile s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cols = [_cell(r, "gflop", "{:.4f}"), _cell(r, "mbytes", "{:.2f}"),
                _cell(r, "max_dxyz_mm", "{:.2f}"), _cell(r, "same_steps", "{}"),
                _cell(r, "transitions_per_s", "{:,.1f}"), _cell(r, "compile_s", "{:.0f}")]
        print(f"| {r['task']} | {r['welds']} | {r['eq_rows']} | {r['contacts']} | "
              f"{r['contact_rows']} | {r['rows']} | {r['nv']} | {r['iterations']} | {' | '.join(cols)} |")
    return 0


def _cell(row: dict, key: str, fmt: str) -> str:
    return fmt.format(row[key]) if key in row else "-"


if __name__ == "__main__":
    sys.exit(guard(main))

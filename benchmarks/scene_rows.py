"""The tabletop tasks' MJX constraint sizes, and the expert's MJX transitions/s at a small batch.

For every DV-RoCoBench level (sweep / sandwich / sort, `readjax.envs.names()`), from the MJX model
and the `mjx.Data` the collision pipeline allocates (`mjx.make_data`):

  welds          equality constraints (neq): each is 6 rows, active or not
  contacts       contact slots (d.ncon): every geom pair the collision functions evaluate each
                 substep (after MJX's `max_geom_pairs` broad phase where the scene sets it) gives
                 its function's fixed number of contacts, live or not (plane-box, box-box: 4)
  contact rows   their constraint rows (condim 3 pyramidal: 4 per contact; condim 1: 1)
  rows           all constraint rows (nefc): the solver's Hessian costs rows x nv^2 per iteration
  iterations     the solver's Newton iterations (under vmap MJX runs all of them for every env)

and, unless --speed false, the expert's transitions/s in MJX on this machine: `batch` envs under
jit(vmap), `steps` high-level steps in one lax.scan, reset on done (the rollout of
benchmarks/rocobench_throughput.py), median of `reps` timed calls after the compiling one.

Usage: python benchmarks/scene_rows.py [--tasks sandwich/recipe4,...] [--batch 64] [--speed false]
       [--json FILE]
Prints one markdown table last (and writes it as JSON with --json).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Optional

import jax

sys.path.insert(0, os.path.dirname(__file__))
import peers  # noqa: E402
import rocobench_throughput  # noqa: E402

import readjax.envs  # noqa: E402
from readjax.config import guard, parse  # noqa: E402
from readjax.envs.rocobench import LEVELS  # noqa: E402


@dataclasses.dataclass
class Config:
    """The tabletop tasks' MJX constraint rows and the expert's transitions/s at a small batch."""
    tasks: str = ""                 # comma-separated task names; empty: every sweep / sandwich / sort level
    batch: int = 64                 # MJX batch of the speed column
    steps: int = 15                 # high-level steps per jitted call (15 = the tasks' horizon)
    reps: int = 3                   # timed calls (median)
    speed: bool = True              # time the expert (false: the sizes alone, no compiles)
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
    return dict(welds=int(m.neq), eq_rows=int(impl.ne), contacts=int(impl.ncon), contact_rows=sum(rows_per[c] for c in dims),
                rows=int(impl.nefc), nv=int(m.nv), iterations=int(m.opt.iterations))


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
        if cfg.speed:
            row["transitions_per_s"], row["compile_s"] = speed(env, cfg.batch, cfg.steps, cfg.reps)
        rows.append(row)
        print(json.dumps(row), flush=True)
        if cfg.json:
            with open(cfg.json, "w") as f:
                json.dump(dict(device=device, jax=jax.__version__, batch=cfg.batch, steps=cfg.steps,
                               reps=cfg.reps, rows=rows), f, indent=1)
    print(f"\n## Tabletop MJX constraint sizes; expert transitions/s at batch {cfg.batch}, device {device}\n")
    print("| task | welds | eq rows | contacts | contact rows | rows (nefc) | nv | iterations | transitions/s | compile s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        tps = f"{r['transitions_per_s']:,.0f}" if "transitions_per_s" in r else "-"
        comp = f"{r['compile_s']:.0f}" if "compile_s" in r else "-"
        print(f"| {r['task']} | {r['welds']} | {r['eq_rows']} | {r['contacts']} | "
              f"{r['contact_rows']} | {r['rows']} | {r['nv']} | {r['iterations']} | {tps} | {comp} |")
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

"""Where the jitted arm planner's work goes, per high-level transition, from its two building blocks
(readjax/envs/rocobench/arms/batched.py): one MJX kinematics of the arm scene with every arm's site
Jacobian (`BatchedArmPlanner.site_poses(q, jacobians=True)`, what each IK iteration of every restart
runs) and one collision check of a configuration (`MjxChecker.one`: two kinematics and
`mjx.collision`, what the IK's collision retry and the path's samples and vias run).

For each block: XLA's cost analysis of one vmapped call of `batch` envs (flops and bytes accessed,
per env), and its wall time per env on this machine (median of `reps` warm calls). Multiplied by
how many times the planner runs the block in one transition when every waypoint slot of every
agent is in use (the static shapes: slots x restarts x (iters + 1) kinematics; slots x agents x
restarts retry checks; slots x samples path checks; via_segments x n_vias x 2 x samples via
checks), an upper bound: `cond_any` skips a slot no env of the batch has and the vias when nothing
collides. XLA's cost analysis counts a loop's body once, so it is read per block here, not for the
whole planner.

Also the collision check's contact slots (every pair `mjx.collision` computes on each call), by
the labels' kinds and the geom types.

Usage: python benchmarks/arm_cost.py [--task sweep/Y3_G3] [--batch 64] [--reps 5] [--json FILE]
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


@dataclasses.dataclass
class Config:
    """The arm planner's work per transition, from its building blocks."""
    task: str = "sweep/Y3_G3"   # a tabletop task (made with arms=True)
    batch: int = arg(64, lo=1, hi=1_000_000, help="envs per vmapped call")
    reps: int = arg(5, lo=1, help="timed warm calls per block (median)")
    json: Optional[str] = None  # also write the rows as JSON here


def timed(fn, args, reps: int) -> tuple[dict, float, float]:
    """(XLA's cost analysis, compile seconds, median wall seconds of a warm call) of jit(fn)(*args)."""
    from readjax.envs.rocobench.arms import ik
    t0 = time.perf_counter()
    compiled = ik.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    jax.block_until_ready(compiled(*args))
    walls = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t)
    return cost, compile_s, statistics.median(walls)


def counts(planner) -> dict:
    """How many times one transition runs each block when every slot of every agent is in use."""
    from readjax.envs.rocobench.arms import batched
    slots, cfg = batched.N_SLOTS * batched.N_WAY, planner.cfg
    return {"kinematics + Jacobians": slots * cfg.restarts * (cfg.iters + 1),
            "collision check": slots * planner.n * cfg.restarts + slots * planner.samples
            + planner.via_segments * planner.n_vias * 2 * planner.samples}


def blocks(env, batch: int):
    """{block: (fn, args)} at the arm configurations and objects of `batch` reset states."""
    from readjax.envs.rocobench.arms import batched
    planner = env.arm_planner
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), batch))
    n, L = planner.n, planner.space.L
    held = jnp.full((batch, n), -1, jnp.int32)
    rel = jnp.broadcast_to(batched.IDENTITY, (batch, n, 7))
    allowed = jnp.zeros((batch, L, L), bool)
    kin = jax.vmap(lambda q: planner.site_poses(q, jacobians=True))
    check = jax.vmap(planner.checker.one)
    return {"kinematics + Jacobians": (kin, (states.arm_q,)),
            "collision check": (check, (states.arm_q, states.qpos, held, rel, allowed))}


def contact_pairs(env) -> tuple[dict, dict]:
    """The collision check's contact slots (what `mjx.collision` computes every call), counted by
    the labels' kinds (arm, object, table) and by MuJoCo geom types."""
    import collections

    from mujoco import mjx

    import mujoco
    planner = env.arm_planner
    sp, m = planner.space, planner.space.model
    d = mjx.collision(planner.model, mjx.kinematics(planner.model, planner.data))
    c = d._impl.contact
    n = len(sp.agents)
    kind = lambda g: ("arm" if sp.geom_label[g] < n else "table" if sp.geom_label[g] == sp.table
                      else "object" if sp.geom_label[g] < sp.L else "other")
    kinds, types = collections.Counter(), collections.Counter()
    for a, b in zip(c.geom1.tolist(), c.geom2.tolist()):
        kinds["-".join(sorted((kind(a), kind(b))))] += 1
        types["-".join(sorted(mujoco.mjtGeom(int(m.geom_type[g])).name.removeprefix("mjGEOM_").lower()
                              for g in (a, b)))] += 1
    return dict(kinds.most_common()), dict(types.most_common())


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    import readjax.envs
    env = readjax.envs.make(cfg.task, arms=True)
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    per_transition = counts(env.arm_planner)
    rows = []
    for name, (fn, args) in blocks(env, cfg.batch).items():
        cost, compile_s, wall = timed(fn, args, cfg.reps)
        calls = per_transition[name]
        rows.append(dict(block=name, flops_per_env=cost.get("flops", 0.0) / cfg.batch,
                         bytes_per_env=cost.get("bytes accessed", 0.0) / cfg.batch, us_per_env=1e6 * wall / cfg.batch,
                         compile_s=compile_s, calls_per_transition=calls))
        print(f"{name}: compiled in {compile_s:.1f} s, {1e6 * wall / cfg.batch:.1f} us per env", flush=True)
    total_s = sum(r["us_per_env"] * r["calls_per_transition"] for r in rows) / 1e6
    print(f"\n## The arm planner's blocks, {cfg.task}, batch {cfg.batch}, device {device}, jax {jax.__version__}\n")
    print("| block | MFLOP / call | MB accessed / call | us / call (this machine) | calls / transition (at most) "
          "| GFLOP / transition | s / transition (this machine) | share of the blocks' time |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        s = r["us_per_env"] * r["calls_per_transition"] / 1e6
        print(f"| {r['block']} | {r['flops_per_env'] / 1e6:.3f} | {r['bytes_per_env'] / 1e6:.3f} | {r['us_per_env']:.1f} "
              f"| {r['calls_per_transition']:,} | {r['flops_per_env'] * r['calls_per_transition'] / 1e9:.2f} "
              f"| {s:.3f} | {s / total_s:.0%} |")
    kinds, types = contact_pairs(env)
    print(f"\nThe collision check's {sum(kinds.values())} contact slots by labels: "
          + ", ".join(f"{k} {v}" for k, v in kinds.items()) + "; by geom types: "
          + ", ".join(f"{k} {v}" for k, v in types.items()))
    if cfg.json:
        with open(cfg.json, "w") as f:
            json.dump(dict(task=cfg.task, batch=cfg.batch, device=device, jax=jax.__version__, rows=rows,
                           contact_slots={"labels": kinds, "geom_types": types}), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

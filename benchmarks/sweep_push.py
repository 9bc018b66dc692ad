"""Would the broom push the cubes physically? (docs/arms-motion.md "Sweep Floor under the arms")
`python benchmarks/sweep_push.py [--seeds 5] [--levels Y1_G1 ...] [--substeps 4]`.

RoCo's broom pushes a cube into the dustpan through contact physics; ours grasps it with a weld
(the broom's weld per cube) and carries it into its dustpan slot along the table, the symbolic
outcome coming from the rules. This measures what physical pushing would give on the same
motions: every expert SWEEP of the levels (arms on, `step_host`), its planned arm path executed
in C MuJoCo with the arms' position actuators (`substeps` physics substeps per path row, then 200
to settle) in the arm scene with the tool heads (broom head, pan floor and wall) colliding with
the cubes, twice from the same state:
- weld: the broom's grasp as a weld switched on at the grasp and off at the release (today's
  carry, simulated: the check of the setup);
- push: no weld; the broom head touches the cube and pushes it.
A cube counts as in the dustpan when its centre lies over the pan floor's footprint and above
its top at the end. Cubes already in the dustpan rest on its floor (the dustpan does not move in
a SWEEP step). Nothing of this changes the task: the measurement says whether the weld departure
can be dropped.
"""

from __future__ import annotations

import collections
import dataclasses
import time

import jax
import numpy as np

import readjax.envs
from readjax.config import guard, parse
from readjax.envs.rocobench import sweep
from readjax.envs.rocobench.arms import motion

HEADS = ("Alice/pan_floor", "Alice/pan_wall", "Bob/broom_head")
OBJECT_BIT = 2                    # the cubes' contype (scene.py: contype 2, conaffinity 1)


@dataclasses.dataclass(frozen=True)
class Config:
    """Execute the Sweep expert's SWEEPs with and without the broom's weld."""

    seeds: int = 5                                          # expert episodes per level
    levels: tuple[str, ...] = tuple(sweep.LEVELS)           # the Sweep levels
    substeps: int = 4                                       # physics substeps per path row
    settle: int = 200                                       # substeps after the path


def push_model(space):
    """The arm scene with a free weld per (agent, object) (`motion.weld_scene`), the task's own
    welds off, and the tool heads colliding with the cubes."""
    model, ids = motion.weld_scene(space)
    model.eq_active0[:space.scene.model.neq] = 0
    for name in HEADS:
        model.geom_conaffinity[model.geom(name).id] |= OBJECT_BIT
    return model, ids


def execute(model, ids, space, res, obj_qpos, cube: str, weld: bool, substeps: int, settle: int):
    """The path under the actuators (`motion.execute_actuated`), the broom's grasp of `cube` a weld
    or (weld False) nothing. Returns the final qpos and the pan floor's (position, rotation, size)."""
    out = []
    qpos = motion.execute_actuated(model, ids, space, res, obj_qpos, substeps, settle,
                                   unwelded=() if weld else (cube,), data_out=out)
    g = model.geom("Alice/pan_floor").id
    return qpos, out[0].geom_xpos[g].copy(), out[0].geom_xmat[g].reshape(3, 3).copy(), model.geom_size[g].copy()


def in_pan(p, floor_pos, floor_R, half) -> bool:
    local = floor_R.T @ (np.asarray(p) - floor_pos)
    return bool(abs(local[0]) < half[0] and abs(local[1]) < half[1] and local[2] > half[2])


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0], bool_values=False)
    counts = collections.Counter()
    off = {"weld": [], "push": []}
    t0 = time.perf_counter()
    for level in args.levels:
        env = readjax.envs.make(f"sweep/{level}", arms=True)
        space = env.arms.space
        model, ids = push_model(space)
        expert = jax.jit(env.expert)
        for seed in range(args.seeds):
            s = env.reset(jax.random.key(seed))
            for _ in range(env.params.horizon):
                a = np.asarray(expert(s))
                res = env.arms.plan(s, a)
                swept = [name for ev in (res.events if res is not None and res.ok else ()) for agent, (what, name)
                         in ev.items() if agent == "Bob" and what == "grasp"]
                if swept:
                    cube, obj = swept[0], np.asarray(s.qpos, float)
                    o = space.obj_index(cube)
                    counts["sweeps"] += 1
                    for mode in ("weld", "push"):
                        qpos, fp, fR, half = execute(model, ids, space, res, obj, cube, mode == "weld",
                                                     args.substeps, args.settle)
                        p = qpos[7 * o:7 * o + 3]
                        counts[f"{mode} in pan"] += in_pan(p, fp, fR, half)
                        off[mode].append(float(np.linalg.norm(p[:2] - res.object_final[cube][:2])))
                s, _, done, _ = env.step_host(s, a)
                if bool(done):
                    break
        print(f"sweep/{level}: {counts['sweeps']} SWEEPs so far; in the dustpan: weld {counts['weld in pan']}, "
              f"push {counts['push in pan']} ({time.perf_counter() - t0:.0f} s)", flush=True)
    n = max(counts["sweeps"], 1)
    for mode in ("weld", "push"):
        e = 1e3 * np.asarray(off[mode] or [np.nan])
        print(f"{mode}: cube in the dustpan {counts[f'{mode} in pan']} / {counts['sweeps']} "
              f"({counts[f'{mode} in pan'] / n:.1%}); xy off the planned slot: median {np.median(e):.1f} mm, "
              f"max {np.max(e):.1f} mm")


if __name__ == "__main__":
    guard(main)

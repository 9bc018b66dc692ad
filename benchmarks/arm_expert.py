"""How many of the expert's joint actions the arms accept (docs/arms.md, "The arms in the
tasks"): `python benchmarks/arm_expert.py [--seeds 10] [--tasks sort/sort1 ...]` (all 14 levels by default).

Every level is made with `arms=True` and played by its expert from `reset(seed)`, one episode per
seed, with the task's own `step_host`: each joint action is planned with the arms from where the
last executed motion left them (RoCo's waypoints, IK, collision-checked joint paths, the retreat
home after a release) and runs only when the motion plans. An episode whose expert action fails
stops there (the expert would propose it again). Reported per task: joint actions planned and
accepted, the failures by RoCo's sentence, episodes solved in the same steps as without arms,
planning time, and how far each released object lies from where the arm plan puts it (the
objects move by the scripted mocap motion; docs/arms.md says why). `--roco-placement` and
`--home-rest` undo the two departures from RoCo that Sandwich's expert needs (docs/arms.md)."""

from __future__ import annotations

import collections
import dataclasses
import time

import jax
import numpy as np

import readjax.envs
from readjax.config import guard, parse
from readjax.envs.rocobench import LEVELS
from readjax.envs.rocobench.arms import scene as arm_scene

TASKS = tuple(f"{f}/{lv}" for f in ("sort", "sandwich", "sweep") for lv in LEVELS[f])


@dataclasses.dataclass(frozen=True)
class Config:
    """Play each level's expert with the arms and count the joint actions the arms accept."""

    seeds: int = 10                         # expert episodes per task (seeds 0 .. seeds - 1)
    tasks: tuple[str, ...] = TASKS          # tabletop tasks (all have an arms option)
    roco_placement: bool = False            # every base at RoCo's placement (no scene.SHIFTS)
    home_rest: bool = False                 # arms rest at their home poses, not at the task's rest points


def expert_steps(env, seed: int) -> int:
    """Steps the expert takes without arms (the reference)."""
    expert = jax.jit(env.expert)
    s = env.reset(jax.random.key(seed))
    for t in range(env.params.horizon):
        s, _, done, info = env.step_host(s, expert(s))
        if bool(done):
            return t + 1 if bool(info["success"]) else -1
    return -1


def run_task(name: str, seeds: int, home_rest: bool = False):
    env, plain = readjax.envs.make(name, arms=True), readjax.envs.make(name)
    if home_rest:
        env.arm_rest = lambda: None
    expert = jax.jit(env.expert)
    out = collections.Counter()
    texts = collections.Counter()
    times, off = [], []
    for seed in range(seeds):
        s = env.reset(jax.random.key(seed))
        steps = None
        for t in range(env.params.horizon):
            a = expert(s)
            t0 = time.perf_counter()
            res = env.arms.plan(s, a)
            if res is not None:
                times.append(time.perf_counter() - t0)
                out["planned"] += 1
                out["ok"] += res.ok
                out["vias"] += res.vias
                if not res.ok:
                    texts[res.text] += 1
                    break
            s, _, done, info = env.step_host(s, a)
            if res is not None and res.ok:
                xyz = np.asarray(env.object_xyz(s))
                for obj, pose in res.object_final.items():
                    off.append(float(np.linalg.norm(xyz[env.object_names.index(obj), :2] - pose[:2])))
            if bool(done):
                steps = t + 1 if bool(info["success"]) else None
                break
        out["episodes"] += 1
        out["solved"] += steps is not None
        out["same_steps"] += steps is not None and steps == expert_steps(plain, seed)
    return out, texts, np.array(times), np.array(off)


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0], bool_values=False)
    if args.roco_placement:
        arm_scene.SHIFTS.clear()
    total = collections.Counter()
    for name in args.tasks:
        t0 = time.perf_counter()
        out, texts, times, off = run_task(name, args.seeds, args.home_rest)
        total.update(out)
        n = max(out["planned"], 1)
        print(f"{name}: expert joint actions accepted {out['ok']}/{out['planned']} ({out['ok'] / n:.1%}), "
              f"vias {out['vias']}; episodes solved {out['solved']}/{out['episodes']}, in the steps without arms "
              f"{out['same_steps']}/{out['episodes']}; planning {1e3 * times.mean():.0f} ms mean, "
              f"{1e3 * np.median(times):.0f} median, {1e3 * times.max():.0f} max; released objects off the "
              f"plan (xy) mean {1e3 * off.mean():.1f} mm, max {1e3 * off.max():.1f} mm "
              f"({time.perf_counter() - t0:.0f} s)")
        for text, k in texts.most_common(6):
            print(f"  {k} x {text}")
    n = max(total["planned"], 1)
    print(f"all: {total['ok']}/{total['planned']} ({total['ok'] / n:.1%}) accepted; "
          f"{total['solved']}/{total['episodes']} episodes solved, {total['same_steps']} in the same steps")


if __name__ == "__main__":
    guard(main)

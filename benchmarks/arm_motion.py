"""Measure the motion planner on Sort Cubes' expert actions and the two execution options
(docs/arms-motion.md, "Motions"): `python benchmarks/arm_motion.py [--seeds 10]`.

Every expert joint action of sort1..sort5 with arms (each seed one episode) is planned as the
task plans it (`ArmVerifier.plan`: the plans of `ArmVerifier.action_plans`, PICK cube PLACE
panel being grasp, carry and back to rest, RoCo's waypoints), from the arms' configuration the
last executed motion left (`RocoState.arm_q`). Found paths are executed both ways (kinematic
write with the held cube following its gripper; simulated with the position actuators and a weld
from the tool), each timed, and the cube's resting place is compared with the planned one and with
the symbolic outcome (its panel). The episode advances with the task's `step_host`, which reuses
the verifier's plan."""

from __future__ import annotations

import collections
import dataclasses
import time

import jax
import numpy as np

import readjax.envs
from readjax.envs.rocobench import sort
from readjax.config import guard, parse
from readjax.envs.rocobench.arms import collision, motion


def targets_of(action) -> dict[str, int]:
    """{cube name: panel index} of the PICK ... PLACE actions of a Sort joint action."""
    return {sort.CUBES[(a - 1) // len(sort.PANELS)]: (a - 1) % len(sort.PANELS)
            for a in np.asarray(action).tolist() if a != 0}


@dataclasses.dataclass(frozen=True)
class Config:
    """Plan and execute the Sort expert's joint actions with the arms."""

    seeds: int = 10                      # expert episodes per level
    levels: tuple[str, ...] = tuple(sort.LEVEL_STEPS)   # the Sort levels
    skip_checker: bool = False           # skip the host-vs-MJX collision-checker timing


MODES = ("kinematic", "actuated, 2 substeps/row", "actuated, 4 substeps/row")


@dataclasses.dataclass
class Tally:
    """What the plans and executions of every level and seed came to."""
    codes: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    texts: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    t_plan: list = dataclasses.field(default_factory=list)
    seconds: dict = dataclasses.field(default_factory=lambda: {m: [] for m in MODES})     # per execution
    off: dict = dataclasses.field(default_factory=lambda: {m: [] for m in MODES})         # cube xy off plan, m
    kept: dict = dataclasses.field(default_factory=lambda: {m: [] for m in MODES})        # symbolic outcome kept
    vias: int = 0
    checked: int = 0


def executions(planner, weld_model, weld_ids, res, obj):
    """The found plan's three executions, by mode name: each a function returning the final qpos."""
    return {MODES[0]: lambda: motion.execute_kinematic(planner.space, res, obj),
            MODES[1]: lambda: motion.execute_actuated(weld_model, weld_ids, planner.space, res, obj),
            MODES[2]: lambda: motion.execute_actuated(weld_model, weld_ids, planner.space, res, obj, substeps=4)}


def execute(tally: Tally, env, s, runs, res, obj, targets) -> None:
    """Time each execution of a found plan and compare the cubes' resting places with the plan's
    and their symbolic outcome (panel) with the action's."""
    for mode, fn in runs.items():
        t0 = time.perf_counter()
        qpos = fn()
        tally.seconds[mode].append(time.perf_counter() - t0)
        st = s.replace(qpos=jax.numpy.asarray(qpos[:obj.size], jax.numpy.float32))
        panel = np.asarray(env.symbolic(st).panel)
        for name, p in targets.items():
            o = sort.CUBES.index(name)
            tally.off[mode].append(float(np.linalg.norm(qpos[7 * o:7 * o + 2] - res.object_final[name][:2])))
            tally.kept[mode].append(int(panel[o]) == p)


def episode(tally: Tally, env, expert, welds, seed: int) -> None:
    """One expert episode of `env` (a Sort task with arms), every joint action planned by the task."""
    s = env.reset(jax.random.key(seed))
    planner = env.arms.planner
    for _ in range(env.params.horizon):
        a = np.asarray(expert(s))
        obj = np.asarray(s.qpos, float)
        t0 = time.perf_counter()
        res = env.arms.plan(s, a)
        tally.t_plan.append(time.perf_counter() - t0)
        if res is not None:
            tally.codes[res.name] += 1
            if not res.ok:
                tally.texts[res.text] += 1
            else:
                tally.vias += res.vias
                tally.checked += res.checked
                execute(tally, env, s, executions(planner, *welds, res, obj), res, obj, targets_of(a))
        s, _, done, info = env.step_host(s, a)
        if bool(done):
            break


def ms(x) -> str:
    return f"{1e3 * np.mean(x):.1f} ms (median {1e3 * np.median(x):.1f}, max {1e3 * np.max(x):.1f})"


def report(tally: Tally) -> None:
    codes, n = tally.codes, sum(tally.codes.values())
    print(f"plans: {n}; outcomes: {dict(codes)}; ok {codes['ok'] / n:.1%}")
    for t, k in tally.texts.most_common(8):
        print(f"  {k} x {t}")
    print(f"planning: {ms(tally.t_plan)}; vias used {tally.vias}; configurations checked per ok plan "
          f"{tally.checked / max(codes['ok'], 1):.0f}")
    for mode in MODES:
        t, e, sy = tally.seconds[mode], tally.off[mode], tally.kept[mode]
        if t:
            print(f"execute {mode}: {ms(t)}; cube xy off plan: mean {1e3 * np.mean(e):.1f} mm, max {1e3 * np.max(e):.1f} mm; "
                  f"symbolic outcome kept {np.mean(sy):.1%} of {len(sy)}")


def checker_throughput(planner) -> None:
    """The host collision checker against the MJX one on 256 random configurations: time and agreement."""
    sp = planner.space
    rng = np.random.default_rng(0)
    Q = np.clip(planner.home()[None] + rng.normal(0, 0.3, (256, sp.nq_arms)), sp.lo, sp.hi)
    obj = np.asarray(readjax.envs.make("sort/sort1").reset(jax.random.key(0)).qpos, float)
    hold = collision.Holding.none(len(sp.agents))
    t0 = time.perf_counter()
    a = planner.host.check_batch(Q, obj, hold)
    th = (time.perf_counter() - t0) / len(Q)
    mj = collision.MjxChecker(sp)
    t0 = time.perf_counter()
    mj.check_batch(Q[:64], obj, hold)
    tc = time.perf_counter() - t0
    t0 = time.perf_counter()
    b = mj.check_batch(Q, obj, hold)
    tm = (time.perf_counter() - t0) / len(Q)
    same = (a == b).all(axis=(1, 2))
    print(f"collision check: host {1e6 * th:.0f} us/config; MJX batch 64 {1e6 * tm:.0f} us/config (compile {tc:.1f} s); "
          f"agree on {same.mean():.1%} of {len(Q)} ({a.any(axis=(1, 2)).mean():.0%} colliding on the host)")
    for x, y, s_ in zip(a, b, same):
        if not s_:
            print("  host", sp.pair_names(x), "mjx", sp.pair_names(y))


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0], bool_values=False)
    tally, planner = Tally(), None
    for level in args.levels:
        env = readjax.envs.make(f"sort/{level}", arms=True)
        if planner is None:
            planner = env.arms.planner
            welds = motion.weld_scene(planner.space)
        expert = jax.jit(env.expert)
        for seed in range(args.seeds):
            episode(tally, env, expert, welds, seed)
    report(tally)
    if not args.skip_checker:
        checker_throughput(planner)


if __name__ == "__main__":
    guard(main)

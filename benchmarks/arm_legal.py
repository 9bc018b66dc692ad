"""How often the arms refuse a rule-legal joint action that is not the expert's (docs/arms.md,
"What the arms change"): `python benchmarks/arm_legal.py [--seeds 2] [--per-state 3] [--tasks ...]`.

Along each seed's expert episode (made with `arms=True`, stepped with `step_host`, so the arms
stand where the expert's motions left them), `per_state` joint actions are drawn at every state
uniformly among the rule-legal ones that are not all WAIT (rejection sampling over each agent's
actions), and each is planned with the arms (`ArmVerifier.plan`: reach, IK, collision-checked
paths). Reported per task: plans, how many fail and by which of RoCo's sentences. The noisy
oracle's mistakes are such actions (its "wrong but legal" kind), so this bounds how often the
arms could feed one back.

With `--batched true` each planned joint action is planned again by the jitted planner
(readjax/envs/rocobench/arms/batched.py, `ik.jit(vmap(plan))` in batches of `batch`, one compile per
task) and the two are compared: how often their per-agent codes agree, host outcome against jitted
outcome, and how far apart the ends of the paths both accept lie."""

from __future__ import annotations

import collections
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import readjax.envs
from readjax.config import guard, parse
from readjax.envs.rocobench import LEVELS
from readjax.envs.rocobench.arms import motion as M

TASKS = tuple(f"{f}/{lv}" for f in ("sort", "sandwich", "sweep") for lv in LEVELS[f])


@dataclasses.dataclass(frozen=True)
class Config:
    """Plan random rule-legal joint actions with the arms along the expert's episodes."""

    seeds: int = 2                          # expert episodes per task (seeds 0 .. seeds - 1)
    per_state: int = 3                      # random legal joint actions planned at each state
    tasks: tuple[str, ...] = TASKS          # tabletop tasks (all have an arms option)
    batched: bool = False                   # also plan each with the jitted planner and count agreement
    batch: int = 16                         # the jitted planner's batch size (--batched)
    n_vias: int = 16                        # the jitted planner's vias per rescued segment (its default)
    via_segments: int = 2                   # the jitted planner's rescued segments per joint action (its default)
    details: bool = False                   # --batched: every end that differs by more than 1e-3, its joint and vias


def legal_joint(env, verify, state, rng, tries: int = 500):
    """A uniformly drawn rule-legal joint action that is not all WAIT, or None."""
    sizes = [len(env.action_names(i)) for i in range(env.n_agents)]
    for _ in range(tries):
        a = np.array([rng.integers(n) for n in sizes], np.int32)
        if (a != 0).any() and (np.asarray(verify(state, a)) == 0).all():
            return a
    return None


def run_task(name: str, seeds: int, per_state: int):
    """Counts of the host planner's outcomes and sentences, and the (state, joint action, result)
    cases planned."""
    env = readjax.envs.make(name, arms=True)
    expert, verify = jax.jit(env.expert), jax.jit(env.verify)
    rng = np.random.default_rng(0)
    out, texts = collections.Counter(), collections.Counter()
    cases = []
    for seed in range(seeds):
        s = env.reset(jax.random.key(seed))
        for _ in range(env.params.horizon):
            for _ in range(per_state):
                a = legal_joint(env, verify, s, rng)
                if a is None:
                    continue
                res = env.arms.plan(s, a)
                cases.append((s, a, res))
                out["planned"] += 1
                out[res.name] += 1
                if not res.ok:
                    texts[res.text if res.code == M.COLLISION else res.text.split(" (")[0]] += 1   # no coordinates
            s, _, done, _ = env.step_host(s, expert(s))
            if bool(done):
                break
    return env, out, texts, cases


def compare(env, cases, batch: int, n_vias: int = 16, via_segments: int = 2):
    """The jitted planner (`n_vias`, `via_segments`) on the host's cases: (per-agent codes agree,
    Counter of (host outcome, jitted outcome), max |arm_q end difference| where both plan, seconds
    per batch after the compile, and where both plan each end's (difference, joint, host vias, jitted vias,
    the end-effector's distance and angle between the two ends))."""
    from readjax.envs.rocobench.arms import ik as IK
    from readjax.envs.rocobench.arms.batched import BatchedArmPlanner
    planner = env.arm_planner if (n_vias, via_segments) == (16, 2) else BatchedArmPlanner(
        env.task, env.arms, n_vias=n_vias, via_segments=via_segments)
    plan = IK.jit(jax.vmap(planner.plan))
    agree, pairs, dq, times, ends = 0, collections.Counter(), 0.0, [], []
    for c in range(0, len(cases), batch):
        chunk = cases[c:c + batch]
        padded = chunk + [chunk[-1]] * (batch - len(chunk))
        states = jax.tree.map(lambda *x: jnp.stack(x), *[s for s, _, _ in padded])
        actions = jnp.asarray(np.stack([a for _, a, _ in padded]))
        t0 = time.perf_counter()
        out = jax.device_get(plan(states, actions, jax.random.split(jax.random.key(c), batch)))
        times.append(time.perf_counter() - t0)
        for j, (_, _, res) in enumerate(chunk):
            agree += bool((env.arms.codes(res) == out.codes[j]).all())
            pairs[(res.name, M.CODE_NAMES[int(out.code[j])])] += 1
            if res.ok and int(out.code[j]) == M.OK:
                diff = np.abs(res.path[-1] - out.arm_q_end[j])
                dq = max(dq, float(diff.max()))
                k = int(diff.argmax())
                agent = next(i for i, sl in enumerate(planner.slices) if sl.start <= k < sl.stop)
                sl = planner.slices[agent]        # that arm's end-effector pose at both ends (host kinematics)
                (p0, R0, _), (p1, R1, _) = (env.arms.planner.ik[agent].fk(np.asarray(q[sl], float))
                                            for q in (res.path[-1], out.arm_q_end[j]))
                ends.append((float(diff.max()), f"{env.agents[agent]} joint {k - sl.start}", int(res.vias),
                             int(out.vias[j]), float(np.linalg.norm(p0 - p1)),
                             float(np.arccos(np.clip((np.trace(R0.T @ R1) - 1) / 2, -1, 1)))))
    return agree, pairs, dq, (float(np.median(times[1:])) if len(times) > 1 else float("nan")), ends


def main(argv=None):
    args = parse(Config, argv, description=__doc__.split("\n")[0])
    total = collections.Counter()
    for name in args.tasks:
        t0 = time.perf_counter()
        env, out, texts, cases = run_task(name, args.seeds, args.per_state)
        total.update(out)
        n = max(out["planned"], 1)
        print(f"{name}: {out['planned']} legal joint actions planned, {out['ok']} ok ({out['ok'] / n:.1%}); "
              f"out of reach {out['out_of_reach']}, IK failed {out['ik_failed']}, collision {out['collision']} "
              f"({time.perf_counter() - t0:.0f} s)")
        for text, k in texts.most_common(4):
            print(f"  {k} x {text}")
        if args.batched and cases:
            t0 = time.perf_counter()
            agree, pairs, dq, per_batch, ends = compare(env, cases, args.batch, args.n_vias, args.via_segments)
            print(f"  jitted planner: per-agent codes agree on {agree} / {len(cases)} ({agree / len(cases):.1%}); "
                  f"host -> jitted: " + ", ".join(f"{h}->{j} {k}" for (h, j), k in sorted(pairs.items()))
                  + f"; max |arm_q end difference| where both plan {dq:.2e}; {per_batch:.2f} s per batch of "
                  f"{args.batch} after the compile ({time.perf_counter() - t0:.0f} s with it)", flush=True)
            if args.details:
                big = sorted((e for e in ends if e[0] > 1e-3), reverse=True)
                print(f"  ends within 1e-3 rad (or m) where both plan: {len(ends) - len(big)} of "
                      f"{len(ends)}; the others (difference, joint (0: the base's slide), vias host / jitted, "
                      f"that arm's end-effector apart by m / rad): "
                      + "; ".join(f"{d:.3f} {name} {h}/{v} {dp:.1e} m {dr:.1e} rad" for d, name, h, v, dp, dr in big))
    n = max(total["planned"], 1)
    print(f"all: {total['planned']} planned, {total['ok']} ok ({total['ok'] / n:.1%}); out of reach "
          f"{total['out_of_reach']}, IK failed {total['ik_failed']}, collision {total['collision']}")


if __name__ == "__main__":
    guard(main)

"""The Monte-Carlo checks' episode engines side by side: the scan (every episode runs all 1 + horizon
steps, `rollout.runner`) and the work queue (`rollout.returns_runner`: a slot whose episode ended
takes the next one), on the episodes of a ranking label set (held-out states, the noisy oracle's
candidates, 16 rollouts each). Prints per task: episodes, mean steps until done, compile and median
warm seconds of each engine, their ratio, and the largest difference between their returns.

    python benchmarks/mc_returns.py --tasks sandwich/recipe1 overcooked/cramped_room --states 128
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time

import jax
import numpy as np

from readjax import envs
from readjax.config import arg, guard, parse
from readjax.critic import agreement, collect
from readjax.critic.collect import CollectConfig, behavior_policy
from readjax.envs import rollout


def label_like_starts(env, coll: CollectConfig, states: int, rollouts: int, made):
    """The Starts of `states` held-out states x 6 noisy-oracle candidates x `rollouts` episodes."""
    s = agreement.held_out_states(env, coll, jax.random.key(1), states, made)
    cands = 6
    props = jax.vmap(jax.vmap(collect.noisy_oracle_policy(env, 0.3), (0, None)), (0, 0))(
        jax.random.split(jax.random.key(2), (states, cands)), s)
    rep = jax.tree.map(lambda x: np.repeat(np.asarray(x), cands, 0), s)
    keys = jax.random.split(jax.random.key(3), states * cands)
    return agreement.pair_starts(keys, rep, np.asarray(props).reshape(states * cands, -1), rollouts,
                                 env.params.horizon)


def timed(fn, reps: int) -> tuple[float, float, np.ndarray]:
    t = time.perf_counter()
    out = np.asarray(fn())
    first = time.perf_counter() - t
    warm = []
    for _ in range(reps):
        t = time.perf_counter()
        np.asarray(fn())
        warm.append(time.perf_counter() - t)
    return first, statistics.median(warm), out


def one_task(name: str, states: int, rollouts: int, reps: int) -> dict:
    env, coll = envs.make(name), CollectConfig()
    made = agreement.programs(env, coll)
    starts = label_like_starts(env, coll, states, rollouts, made)
    policy = behavior_policy(env, coll.behavior, coll.eps)
    slots = agreement.slots()
    scan_run = rollout.runner(env, policy, features=False)

    def scan():
        out = []
        for lo in range(0, starts.keys.shape[0], slots):    # the old checks' calls: `slots` episodes each
            idx = np.minimum(np.arange(lo, lo + slots), starts.keys.shape[0] - 1)
            rec = scan_run(jax.tree.map(lambda x: x[idx], starts))
            out.append(np.asarray(rollout.returns_to_go(rec.reward, rec.done, coll.gamma)[:, 0]))
        return np.concatenate(out)[:starts.keys.shape[0]]

    queue_run = rollout.returns_runner(env, policy, coll.gamma, slots, agreement.QUEUE_CAPACITY * slots)
    scan_first, scan_warm, want = timed(scan, reps)
    queue_first, queue_warm, got = timed(lambda: queue_run(starts), reps)
    lengths = np.asarray(scan_run(jax.tree.map(lambda x: x[:slots], starts)).valid).sum(1)
    return {"task": name, "episodes": int(starts.keys.shape[0]), "steps": int(starts.keys.shape[1]),
            "mean_length": float(lengths.mean()), "scan_first_s": scan_first, "scan_warm_s": scan_warm,
            "queue_first_s": queue_first, "queue_warm_s": queue_warm, "speedup_warm": scan_warm / queue_warm,
            "max_abs_diff": float(np.abs(got - want).max()), "device": jax.devices()[0].device_kind,
            "slots": slots}


@dataclasses.dataclass(frozen=True)
class Config:
    """The Monte-Carlo checks' episode engines side by side (scan and work queue)."""

    tasks: tuple[str, ...] = arg(("sandwich/recipe1", "overcooked/cramped_room"), help="registered task names")
    states: int = arg(128, help="held-out states (x 6 noisy-oracle candidates)")
    rollouts: int = arg(16, help="Monte-Carlo episodes per candidate")
    reps: int = arg(3, help="warm repetitions per engine (their median is reported)")
    json: str | None = arg(None, help="write the rows to this JSON file")


def main(argv=None) -> list:
    a = parse(Config, argv, description=__doc__.split("\n")[0])
    rows = []
    for name in a.tasks:
        r = one_task(name, a.states, a.rollouts, a.reps)
        rows.append(r)
        print(f"{r['task']}: {r['episodes']} episodes, mean {r['mean_length']:.2f} of {r['steps']} steps; "
              f"scan {r['scan_first_s']:.2f} s first / {r['scan_warm_s']:.3f} s warm, queue {r['queue_first_s']:.2f}"
              f" / {r['queue_warm_s']:.3f}; x{r['speedup_warm']:.2f}; max |diff| {r['max_abs_diff']:.2e} "
              f"({r['device']}, {r['slots']} slots)", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    guard(main)

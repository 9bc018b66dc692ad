"""The jitted arm planner with its skippable work in sub-batches (`batched.cond_some`, `share` of
the batch at a time) against `cond_any` (`share` none): the same joint actions planned by both,
every output compared, and each program's first call (trace + compile + one run) timed.

`batch` reset states (random starts); the expert's joint action in the even lanes, a uniformly
random one (mostly refused by the rules) in the odd lanes; one key for every lane. Prints, per
ArmMotion field, whether the two planners agree (the path end `arm_q_end` to a tolerance, over
the lanes whose action was planned) and exits 1 where they do not.

Usage: python benchmarks/arm_shares.py [--task sort/sort1] [--batch 8] [--share 0.25] [--json FILE]
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Optional

from readjax.config import arg, guard, lazy_import, parse

jax = lazy_import("jax")
jnp = lazy_import("jax.numpy")
np = lazy_import("numpy")

FIELDS = ("codes", "code", "agent", "plan", "xyz", "pairs", "vias", "planned")
Q_TOL = 1e-5        # rad / m: float32 kernels of other batch shapes


@dataclasses.dataclass
class Config:
    """The arm planner's sub-batches against cond_any: the same outputs, and the compile."""
    task: str = "sort/sort1"     # a tabletop task (made with arms=True)
    batch: int = arg(8, lo=2, hi=100_000, help="lanes planned at once")
    share: float = arg(0.25, lo=1e-6, hi=1.0, help="the sub-batch's share of the batch")
    json: Optional[str] = None   # also write the figures as JSON here


def planned(env, share, states, actions):
    """(the ArmMotion of every lane, seconds of the first call) of the planner with `share`."""
    from readjax.envs.rocobench.arms import armed, ik
    task = armed.ArmedTask(env.task, env.params, share=share)
    plan = ik.jit(jax.vmap(lambda s, a: task.arm_planner.plan(s, a, jax.random.key(3))))
    t0 = time.perf_counter()
    out = jax.device_get(plan(states, actions))
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    import readjax.envs
    env = readjax.envs.make(cfg.task, arms=True)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(1), cfg.batch))
    rand = jax.random.randint(jax.random.key(2), (cfg.batch, len(env.agents)), 0, len(env.action_names(0)))
    actions = jnp.where((jnp.arange(cfg.batch) % 2 == 0)[:, None], jax.vmap(env.expert)(states), rand)
    (a, first_any), (b, first_some) = (planned(env, s, states, actions) for s in (None, cfg.share))
    same = {f: bool(np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))) for f in FIELDS}
    lanes = np.asarray(a.planned)
    q_diff = float(np.abs(np.asarray(a.arm_q_end)[lanes] - np.asarray(b.arm_q_end)[lanes]).max()) if lanes.any() else 0.0
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    print(f"{cfg.task}, batch {cfg.batch}, device {device}, jax {jax.__version__}; planned lanes {int(lanes.sum())}, "
          f"codes {np.asarray(a.codes).tolist()}, vias {np.asarray(a.vias).tolist()}")
    print(f"first call: share none {first_any:.1f} s, share {cfg.share} {first_some:.1f} s")
    print("equal: " + ", ".join(f"{f} {v}" for f, v in same.items()) + f"; arm_q_end max difference {q_diff:.2g}")
    if cfg.json:
        with open(cfg.json, "w") as f:
            json.dump(dict(cfg=dataclasses.asdict(cfg), device=device, jax=jax.__version__, first_call_none_s=first_any,
                           first_call_share_s=first_some, equal=same, arm_q_end_max_diff=q_diff,
                           planned_lanes=int(lanes.sum())), f, indent=1)
    return 0 if all(same.values()) and q_diff <= Q_TOL else 1


if __name__ == "__main__":
    sys.exit(guard(main))

"""IK solves per second of the arms (docs/arms-motion.md): the batched MJX solver at several
batch sizes and the C MuJoCo host solver, on targets from forward kinematics of random in-limit
configurations (tool above the table), started from the home pose.

    python benchmarks/arm_ik.py [--batches 128 512] [--host-solves 16] [--agent Alice]

Per batch: the first call (compile included) and the median of `--repeats` later calls, the
success rate; the host: solves per second over `--host-solves` targets.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from readjax.config import guard, parse
from readjax.envs.rocobench.arms import ik, scene


@dataclasses.dataclass(frozen=True)
class Config:
    """IK solves per second, MJX batched and C MuJoCo host."""

    level: str = "sort/sort1"            # the scene whose arm is solved
    agent: str = "Alice"                 # the arm (sort: Alice a UR5e, Bob a Panda)
    batches: tuple[int, ...] = (128, 512)   # MJX batch sizes
    repeats: int = 3                     # timed calls per batch after the first
    host_solves: int = 16                # targets for the host solver


def targets(host: ik.HostIK, rng: np.random.Generator, n: int):
    pos, quat = [], []
    while len(pos) < n:
        p, R, _ = host.fk(rng.uniform(host.lo, host.hi))
        if p[2] > 0.02:
            pos.append(p)
            quat.append(ik.mat_to_quat(R, np))
    return np.array(pos), np.array(quat)


def main(argv=None) -> None:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    arm = scene.arm_scene(cfg.level).arm(cfg.agent)
    solver, host = ik.make_ik(arm), ik.make_ik(arm, host=True)
    rng = np.random.default_rng(0)
    print(f"{cfg.level} {cfg.agent}: {jax.devices()[0].device_kind}")
    for n in cfg.batches:
        pos, quat = targets(host, rng, n)
        q0 = np.tile(np.asarray(arm.home), (n, 1))
        keys = jax.random.split(jax.random.key(0), n)
        t0 = time.perf_counter()
        res = jax.block_until_ready(solver.solve_batch(keys, q0, pos, quat))
        first = time.perf_counter() - t0
        times = []
        for _ in range(cfg.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(solver.solve_batch(keys, q0, pos, quat))
            times.append(time.perf_counter() - t0)
        t = float(np.median(times))
        print(f"MJX batch {n}: first call {first:.1f} s; median {t:.3f} s = {n / t:.0f} solves/s; "
              f"success {float(np.mean(jax.device_get(res.success))):.1%}")
    pos, quat = targets(host, rng, cfg.host_solves)
    t0 = time.perf_counter()
    ok = [host.solve(rng, np.asarray(arm.home), p, q).success for p, q in zip(pos, quat)]
    t = time.perf_counter() - t0
    print(f"host: {len(ok) / t:.1f} solves/s over {len(ok)}; success {np.mean(ok):.1%}")


if __name__ == "__main__":
    guard(main)

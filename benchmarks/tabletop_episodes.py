"""Record short tabletop episodes to compare two trees step for step (benchmarks/compare_trees.sh):
every step's joint action, reward, done, info and state leaves, in one .npz per stepper.

    python benchmarks/tabletop_episodes.py --out DIR [--steppers jit host host-arms jit-arms]
    python benchmarks/tabletop_episodes.py --compare OLD_DIR NEW_DIR

Steppers: `jit` (jax.jit(env.step)), `host` (env.step_host, C MuJoCo), `host-arms` (step_host of
the task made with arms=True: the host arm planner), `jit-arms` (the jitted step with arms, the
batched planner under `arms.ik.jit`; its cold compile takes minutes on a CPU, so sort/sort1 only).
The joint actions: the expert's, each agent's replaced by a random action with probability 0.3
(a seeded numpy generator), so that refused actions and arm failures appear too. Only the public
task interface is used, so the script runs against an older tree (PYTHONPATH=that tree).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from readjax.config import arg, guard, parse

TASKS = ("sweep/Y1_G1", "sandwich/recipe1", "sort/sort1")
STEPPERS = ("jit", "host", "host-arms", "jit-arms")


@dataclasses.dataclass(frozen=True)
class Config:
    """Record (or compare) short tabletop episodes of several steppers."""

    out: str = arg("", help="folder for the .npz files (record)")
    steppers: tuple[str, ...] = arg(STEPPERS, help="which steppers to record")
    steps: int = arg(6, help="steps per episode")
    seeds: int = arg(1, help="episodes per task")
    compare: tuple[str, ...] = arg((), help="OLD_DIR NEW_DIR: compare two recordings instead")


def step_fn(name: str, stepper: str):
    import jax

    import readjax.envs
    env = readjax.envs.make(name, arms=stepper.endswith("arms"))
    if stepper == "jit":
        return env, jax.jit(env.step)
    if stepper == "jit-arms":
        from readjax.envs.rocobench.arms import ik
        return env, ik.jit(env.step)
    return env, env.step_host


def record(name: str, stepper: str, steps: int, seeds: int) -> dict[str, np.ndarray]:
    import jax
    import jax.numpy as jnp

    env, step = step_fn(name, stepper)
    expert = jax.jit(env.expert)
    n_actions = len(env.action_names(0))
    rows: dict[str, list] = {}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        s = env.reset(jax.random.key(seed))
        for t in range(steps):
            a = np.asarray(expert(s))
            swap = rng.random(a.shape) < 0.3
            a = np.where(swap, rng.integers(0, n_actions, a.shape), a).astype(np.int32)
            s, r, d, info = step(s, jnp.asarray(a))
            out = {"action": a, "reward": r, "done": d, **{f"info.{k}": v for k, v in info.items()}}
            out.update({f"state.{i}": x for i, x in enumerate(jax.tree.leaves(s))})
            for k, v in out.items():
                rows.setdefault(k, []).append(np.asarray(v))
            if bool(d):
                break
    return {k: np.stack(v) for k, v in rows.items()}


def compare(old: Path, new: Path) -> int:
    bad = 0
    for f in sorted(old.glob("*.npz")):
        if not (new / f.name).exists():
            continue
        a, b = np.load(f), np.load(new / f.name)
        diff = [k for k in a.files if k not in b.files or not np.array_equal(a[k], b[k])]
        diff += [k for k in b.files if k not in a.files]
        steps = len(a["reward"])
        print(f"{f.stem}: {steps} steps, {len(a.files)} arrays: " + ("identical" if not diff else f"DIFFER {diff}"))
        bad += bool(diff)
    missing = sorted({f.name for f in old.glob('*.npz')} ^ {f.name for f in new.glob('*.npz')})
    if missing:
        print(f"only on one side: {missing}")
    return 1 if bad or missing else 0


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    if cfg.compare:
        return compare(Path(cfg.compare[0]), Path(cfg.compare[1]))
    import readjax
    print(f"readjax from {readjax.__file__}", flush=True)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for stepper in cfg.steppers:
        for name in (("sort/sort1",) if stepper == "jit-arms" else TASKS):
            rows = record(name, stepper, cfg.steps, cfg.seeds)
            np.savez(out / f"{name.replace('/', '_')}-{stepper}.npz", **rows)
            print(f"{name} {stepper}: {len(rows['reward'])} steps, rewards {rows['reward'].tolist()}, "
                  f"violations {rows['info.violations'].tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

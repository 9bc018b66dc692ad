"""The showcase `make demo` runs: Overcooked's scripted expert and a random policy on both
layouts (success rate and steps, many episodes at once under jit + vmap), and a GIF of one
expert episode in `outputs/`."""

from __future__ import annotations

import dataclasses
import os

import jax
import numpy as np

import readjax.envs
from readjax import cli
from readjax.envs import rollout
from readjax.envs.gif import write_gif


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Overcooked showcase: expert vs random, and a GIF of the expert."""

    tasks: tuple[str, ...] = ("overcooked/cramped_room", "overcooked/forced_coordination")
    episodes: int = 1000
    seed: int = 0
    out: str = "outputs"


def main(argv: list[str] | None = None) -> dict:
    cfg = cli.parse(DemoConfig, argv)
    key = jax.random.key(cfg.seed)
    results = {}
    print(f"{cfg.episodes} episodes each; SR = success rate, steps = mean episode length of the successes")
    print(f"{'task':<34}{'policy':<10}{'start':<8}{'SR':>6}{'steps':>8}")
    for task in cfg.tasks:
        env = readjax.envs.make(task)
        for name, policy, start in (("expert", rollout.expert_policy(env), "reset"),
                                    ("expert", rollout.expert_policy(env), "random"),
                                    ("random", rollout.random_policy(env), "reset")):
            run = jax.jit(lambda k, p=policy, s=start: rollout.episodes(env, p, k, cfg.episodes, start=s))
            key, k = jax.random.split(key)
            stats = jax.device_get(run(k))
            sr = float(np.mean(stats.success))
            steps = float(np.mean(np.asarray(stats.length)[np.asarray(stats.success)])) if sr > 0 else float("nan")
            results[task, name, start] = dict(success_rate=sr, mean_steps_when_successful=steps)
            print(f"{task:<34}{name:<10}{start:<8}{sr:>6.2f}{steps:>8.1f}")
        gif = _expert_gif(env, os.path.join(cfg.out, f"{task.replace('/', '_')}_expert.gif"))
        print(f"  wrote {gif}")
    return results


def _expert_gif(env, path: str) -> str:
    state, frames = env.reset(), []
    step, expert = jax.jit(env.step), jax.jit(env.expert)
    frames.append(env.render(state))
    for _ in range(env.params.horizon):
        state, _, done, info = step(state, expert(state))
        frames.append(env.render(state))
        if done:
            break
    return write_gif(frames, path, fps=3)


if __name__ == "__main__":
    main()

"""Latency of one advantage score and of 64 candidates in one call, after warm-up; and the first
calls of a second critic of the task (other params: the scores are compiled already).

Usage: python benchmarks/critic_score.py [--critic DIR]   (trains a small critic when none is given)
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from typing import Optional

import jax
import numpy as np

import readjax.critic
from readjax.config import guard, parse
from readjax.critic import model
from readjax.critic.score import Critic


def _median_ms(fn, reps: int = 200) -> float:
    jax.block_until_ready(fn())           # compile
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


@dataclasses.dataclass(frozen=True)
class Config:
    """Critic scoring latency."""
    critic: Optional[str] = None    # a critic directory; default: train a small one on overcooked/cramped_room


def main(argv=None):
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    directory = cfg.critic
    if directory is None:
        from readjax.critic import pipeline
        from readjax.critic.config import TrainCriticConfig
        directory = tempfile.mkdtemp(prefix="critic_bench_")
        pipeline.run(TrainCriticConfig(task="overcooked/cramped_room", out=directory, episodes=64, steps=200,
                                       agreement_states=8, agreement_rollouts=2, progress=False, wandb_mode="disabled"))
    critic = readjax.critic.load(directory)
    env = critic.env
    state = env.reset_random(jax.random.key(0))
    cands = np.random.default_rng(0).integers(0, 6, size=(64, env.n_agents))
    rows = [
        ("joint_advantages, 1 candidate", lambda: critic.joint_advantages(state, cands[:1])),
        ("joint_advantages, 64 candidates", lambda: critic.joint_advantages(state, cands)),
        ("local_advantages (agent 1 after agent 0), 1", lambda: critic.local_advantages(state, [3], cands[:1, 1])),
        ("local_advantages (agent 1 after agent 0), 64", lambda: critic.local_advantages(state, [3], cands[:, 1])),
    ]
    print(f"\n## Critic scoring latency, {critic.meta['task']}, hidden {critic.meta['model']['hidden']}, "
          f"device {jax.devices()[0].device_kind}, median of 200 calls after warm-up")
    print("| call | median ms |")
    print("|---|---|")
    for name, fn in rows:
        print(f"| {name} | {_median_ms(fn):.3f} |")
    other = Critic(env, model.init_params(env.n_agents, critic.meta["feature_dim"], critic.table.shape[-1],
                                          model.ModelConfig(**critic.meta["model"]), seed=1), critic.table, critic.gamma)
    t0 = time.perf_counter()
    jax.block_until_ready([fn() for fn in (lambda: other.joint_advantages(state, cands[:1]),
                                           lambda: other.joint_advantages(state, cands),
                                           lambda: other.local_advantages(state, [3], cands[:1, 1]),
                                           lambda: other.local_advantages(state, [3], cands[:, 1]))])
    print(f"\nA second critic of the task (other params), its first four calls above: {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    guard(main)

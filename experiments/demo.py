"""`make demo`: the whole pipeline, offline, in minutes on a laptop CPU.

1. Train a small ReAd critic on overcooked/cramped_room (expert data, as the paper's).
2. Evaluate ReAd-J against Central Plan with the embedded SmolLM2-135M (`--seeds N` for more).
3. Print the SR / ES / NQ table and write OUT/eval/summary.{json,md,png}.

The demo's settings are smaller than the paper's (fewer critic steps and seeds, at most
`max_replans` re-plans per step instead of 15) so that it ends in under 10 minutes on 2 cores;
`python -m experiments.evaluate` runs the paper's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

from experiments import evaluate, train_critic
from readjax import cli


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The readjax pipeline on overcooked/cramped_room: critic, then ReAd-J vs Central Plan."""

    task: str = "overcooked/cramped_room"
    llm: str = "smollm2"
    method: tuple[str, ...] = ("read-j", "central")
    seeds: int = 1                  # SmolLM2 takes ~3.5 s a query here: one seed per method fits 10 minutes
    max_replans: Optional[int] = 1
    critic_episodes: int = 5000
    critic_steps: int = 3000
    critic_batch: int = 256
    out: str = "outputs/demo"


def main(argv: list[str] | None = None):
    cfg = cli.parse(DemoConfig, argv)
    out = Path(cfg.out)
    critic_dir = out / "critic"
    if not (critic_dir / "critic.json").exists():
        print(f"== 1. training a small critic for {cfg.task} ==", flush=True)
        train_critic.main(["--task", cfg.task, "--out", str(critic_dir), "--episodes", str(cfg.critic_episodes),
                           "--steps", str(cfg.critic_steps), "--batch", str(cfg.critic_batch), "--chunk", "1000",
                           "--wandb-mode", "disabled", "--agreement-states", "256"])
    else:
        print(f"== 1. reusing the critic in {critic_dir} ==")
    print(f"== 2. evaluating {', '.join(cfg.method)} with {cfg.llm} on {cfg.seeds} seeds ==", flush=True)
    return evaluate.main(cfg=evaluate.EvaluateConfig(
        task=(cfg.task,), method=cfg.method, llm=cfg.llm, critic=(str(critic_dir),), seeds=cfg.seeds,
        max_replans=cfg.max_replans, out=str(out / "eval")))


if __name__ == "__main__":
    main()

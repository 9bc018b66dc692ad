"""`make demo`: the whole pipeline, offline, in minutes on a laptop CPU.

1. Train a small ReAd critic on overcooked/cramped_room (expert data, as the paper's).
2. Evaluate ReAd-J against Central Plan with the embedded SmolLM2-135M (`--seeds N` for more).
3. Print the SR / ES / NQ table and write OUT/eval/summary.{json,md,png}.
4. Write OUT/<task>_expert.gif: the scripted expert solving a DV-RoCoBench level in MuJoCo
   (skipped, with the reason, where offscreen OpenGL is not available).

The demo's settings are smaller than the paper's (fewer critic steps and seeds, at most
`max_replans` re-plans per step instead of 15) so that it ends in under 10 minutes on 2 cores;
`python -m experiments.evaluate` runs the paper's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

from experiments import evaluate, train_critic
from readjax import cli, compilation_cache


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The readjax pipeline on overcooked/cramped_room: critic, then ReAd-J vs Central Plan."""

    task: str = "overcooked/cramped_room"
    llm: str = "smollm2"
    method: tuple[str, ...] = ("read-j", "central")
    seeds: int = 1                  # one seed per method keeps the demo within minutes on a 2-core CPU (docs/planning.md)
    max_replans: Optional[int] = 1
    critic_episodes: int = 5000
    critic_steps: int = 3000
    critic_batch: int = 256
    out: str = "outputs/demo"
    gif_task: str = "sandwich/recipe1"   # "" for no GIF


def expert_gif(task: str, path: Path, seed: int = 0) -> str | None:
    """The expert's episode on a tabletop task, every third physics substep, as a GIF."""
    import jax
    import readjax.envs
    from readjax.envs.gif import write_gif
    from readjax.envs.rocobench.render import RenderUnavailable

    env = readjax.envs.make(task)
    state = env.reset(jax.random.key(seed))
    expert = jax.jit(env.expert)
    try:
        frames = [env.render(state)]
        for _ in range(env.params.horizon):
            state, _, done, info = env.step_host(state, expert(state), frames=frames)
            if bool(done):
                break
    except RenderUnavailable as e:
        print(f"(no GIF: {e})")
        return None
    return write_gif(frames, path, fps=20)


def main(argv: list[str] | None = None):
    cfg = cli.parse(DemoConfig, argv)
    compilation_cache.enable()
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
    result = evaluate.main(cfg=evaluate.EvaluateConfig(
        task=(cfg.task,), method=cfg.method, llm=cfg.llm, critic=(str(critic_dir),), seeds=cfg.seeds,
        max_replans=cfg.max_replans, out=str(out / "eval")))
    if cfg.gif_task:
        gif = expert_gif(cfg.gif_task, out / f"{cfg.gif_task.replace('/', '_')}_expert.gif")
        if gif:
            print(f"== 3. the expert on {cfg.gif_task} in MuJoCo: {gif} ==")
    return result


if __name__ == "__main__":
    cli.guard(main)

"""`make demo`: the whole pipeline, offline, in minutes on a laptop CPU, and what the critic does.

1. Train a small ReAd critic on overcooked/cramped_room (expert data, as the paper's) and
   calibrate its thresholds (`readjax.planning.calibration`, as `experiments.calibrate`).
2. What the critic does: ReAd-J, ReAd-S and Central Plan with the same SIMULATED LLM (the noisy
   oracle: the expert's action 70% of the time, else a mistake) on 20 seeds, in OUT/simulated/.
   A simulated proposer is what makes the critic's effect visible in minutes on a CPU.
3. The pipeline with a real LLM: ReAd-J with the embedded SmolLM2-135M (one seed; `--seeds N`
   and `--method read-j central` for more; it solves nothing at this size), in OUT/eval/. One
   episode: SmolLM2's prompts of ~1,000 tokens take 5-15 s each on 2 cores, ~40 of them per episode.
4. OUT/report.html (`experiments.report`): both evaluations' summaries and every episode step by step.
5. OUT/<task>_expert.gif: the scripted expert solving a DV-RoCoBench level in MuJoCo (skipped,
   with the reason, where offscreen OpenGL is not available).
It ends with one SR / ES / NQ table of both evaluations, each row labelled real or SIMULATED.

The demo's settings are smaller than the paper's (fewer critic steps and seeds, at most
`max_replans` re-plans per step instead of 15 for SmolLM2) so that it ends in under 10 minutes on
2 cores; `python -m experiments.evaluate` runs the paper's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

from readjax import task_paths
from readjax.config import arg, guard, lazy_import, parse, validate
from readjax.critic import pipeline
from readjax.critic.config import TrainCriticConfig
from readjax.names import Method
from readjax.planning import calibration
from readjax.planning.calibration import CalibrateConfig
from readjax.planning import evaluation
from readjax.planning.evaluation import EvaluateConfig
from readjax.planning.llm import SPEC_HELP

compilation_cache = lazy_import("readjax.compilation_cache")    # imports jax (seconds), which --help does not need


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The readjax pipeline on overcooked/cramped_room: critic, ReAd vs Central Plan (simulated and real LLM), report."""

    task: str = "overcooked/cramped_room"   # the task of the critic and the evaluation
    llm: str = arg("smollm2", help=f"the LLM backend: {SPEC_HELP}")
    method: tuple[Method, ...] = ("read-j",)   # the planners run with the real LLM (the comparison is the simulated one)
    seeds: int = arg(1, lo=1, help="seeds per method (one keeps the demo within minutes on a 2-core CPU; docs/planning.md)")
    max_replans: Optional[int] = arg(1, lo=0, hi=1000, help="re-plans per step (the paper's 15 would take longer)")
    critic_episodes: int = arg(5000, lo=1, help="expert episodes of the small critic's data")
    critic_steps: int = arg(3000, lo=1, help="the small critic's training steps")
    critic_batch: int = arg(256, lo=1, help="the small critic's batch")
    out: str = "outputs/demo"          # the folder: critic/, eval/, the GIF
    gif_task: str = "sandwich/recipe1"   # the tabletop task of the expert's GIF; "" for no GIF
    simulated_llm: str = "noisy-oracle:eps=0.3"   # the SIMULATED LLM of the comparison that shows the critic's effect; "" to skip it
    simulated_method: tuple[Method, ...] = ("read-j", "read-s", "central")   # the planners it compares
    simulated_seeds: int = 20            # seeds per method of the simulated comparison

    def __post_init__(self):
        validate(self)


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
    import json
    cfg = parse(DemoConfig, argv)
    from readjax.planning import report        # imports jax (seconds), which --help does not need
    from readjax.planning.report import ReportConfig
    compilation_cache.enable()
    out = Path(cfg.out)
    critic_dir = out / "critic"
    if not (critic_dir / "critic.json").exists():
        print(f"== 1. training a small critic for {cfg.task} ==", flush=True)
        pipeline.run(TrainCriticConfig(task=cfg.task, out=str(critic_dir), episodes=cfg.critic_episodes,
                                       steps=cfg.critic_steps, batch=cfg.critic_batch, chunk=1000,
                                       wandb_mode="disabled"))
    else:
        print(f"== 1. reusing the critic in {critic_dir} ==")
    if "calibration" not in json.loads((critic_dir / "critic.json").read_text()):
        print("== 1b. calibrating its thresholds along expert episodes ==", flush=True)
        calibration.run(CalibrateConfig(critic=str(critic_dir)))
    results = []
    if cfg.simulated_llm:
        print(f"== 2. what the critic does: {', '.join(cfg.simulated_method)} with the SIMULATED LLM "
              f"{cfg.simulated_llm} on {cfg.simulated_seeds} seeds ==", flush=True)
        results += evaluation.run(EvaluateConfig(
            task=(cfg.task,), method=cfg.simulated_method, llm=cfg.simulated_llm, critic=(str(critic_dir),),
            seeds=cfg.simulated_seeds, out=str(out / "simulated")))
    print(f"== 3. the pipeline end to end: {', '.join(cfg.method)} with {cfg.llm} on {cfg.seeds} seed(s) ==",
          flush=True)
    results += evaluation.run(EvaluateConfig(
        task=(cfg.task,), method=cfg.method, llm=cfg.llm, critic=(str(critic_dir),), seeds=cfg.seeds,
        max_replans=cfg.max_replans, out=str(out / "eval")))
    print("== 4. the HTML report ==", flush=True)
    page = report.run(ReportConfig(run=str(out)))
    if cfg.gif_task:
        gif = expert_gif(cfg.gif_task, task_paths.task_path(out, cfg.gif_task, flat=True, suffix="_expert.gif"))
        if gif:
            print(f"== 5. the expert on {cfg.gif_task} in MuJoCo: {gif} ==")
    print(f"\n== {cfg.task}: SR / ES / NQ (mean ± standard error over seeds) ==")
    print(table(results))
    print(f"\nreport: {page.resolve()}")
    return results


def table(rows: list[dict]) -> str:
    """SR / ES / NQ per LLM and method, each row saying whether its LLM is real or SIMULATED."""
    from readjax.paper.tables import NAMES
    lines = ["| LLM | method | seeds | SR | ES | NQ |", "|---|---|---|---|---|---|"]
    for r in rows:
        kind = "SIMULATED" if r["simulated"] else "real LLM"
        cells = [f"{r[k]:.2f} ± {r[k + '_se']:.2f}" if r[k] is not None else "-" for k in ("sr", "es", "nq")]
        lines.append(f"| {r['llm']} ({kind}) | {NAMES.get(r['method'], r['method'])} | {r['seeds']} | "
                     + " | ".join(cells) + " |")
    if any(r["simulated"] for r in rows):
        lines.append("SIMULATED: the noisy oracle is the scripted expert with random mistakes, not a language model; "
                     "its rows show what the critic's filtering does to the same proposer.")
    return "\n".join(lines)


if __name__ == "__main__":
    guard(main)

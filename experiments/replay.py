"""Replay a logged episode: re-simulate it from its seed and joint actions, check it against the
log, and write an animation with a caption per step.

    python -m experiments.replay OUT --task sweep/Y2_G2 --method read-j --seed 0 [--out FILE.gif|.mp4]

OUT is an `experiments.evaluate --out` folder (or one run folder of `experiments.reproduce`, e.g.
OUT/disturbance/n2). Why re-simulate rather than store images: the log stays small, and the
replay doubles as a check that the log is what the simulator does. The episode starts where
`episode.run_episode` started it (`env.reset(key(seed))`), goes back to that state at the logged
`reset_at` (`episode.reset_to_start`, the disturbance test) and executes the logged joint actions
with the task's own single-environment step (`compiled(env).step_one`). Before each step the
replayed features must equal the logged ones within --atol (absolute; the log rounds them to 6
decimals); the first step that differs is named, and the command exits with code 1.

The caption of each frame: the executed joint action, its reward and critic score, and every
proposal of the step with its verdict (`verdicts`): accepted, or rejected for its advantage
(score <= the threshold alpha then in force), physics (RoCo's verification) or parse, or a failed
query. `readjax.planning.replay.replay()` is the Python API the HTML report (`experiments.report`)
uses: per step it gives the state text the planner saw (`env.describe`), the verdicts and the frames.

Random-start episodes (the critic's LLM-policy data, `"start": "random"`) cannot be replayed: the
record does not hold their start state.
"""


from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Optional

import tyro

from readjax.config import arg, guard, parse, validate
from readjax.errors import UserError
from readjax.planning import replay, replay_animation

DIVERGED_EXIT = 1        # the exit code when the replay does not match the log


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Re-simulate a logged episode, check it against the log and write its GIF/MP4 with captions."""

    run: tyro.conf.Positional[Annotated[str, tyro.conf.arg(metavar="RUN")]] = arg(help="the evaluate --out folder holding episodes.jsonl (the first word)")
    task: str = arg(help="the episode's task, e.g. sweep/Y2_G2")
    method: str = arg(help="the episode's method, e.g. read-j")
    seed: int = arg(lo=0, help="the episode's seed")
    disturb_at: Optional[int] = arg(None, lo=0, help="pick the episode of this --disturb-at (needed "
                                        "when the log holds several)")
    llm: Optional[str] = arg(None, help="pick the episode of this LLM (needed when the log holds several)")
    out: Optional[str] = arg(None, help="the animation: FILE.gif, or FILE.mp4 (needs ffmpeg on PATH); "
                                 "default RUN/replays/TASK_METHOD_sSEED.gif")
    atol: float = arg(1e-4, lo=0.0, help="absolute tolerance of the feature check")
    fps: float = arg(1.0, lo=0.05, hi=60.0, help="steps per second of the animation")
    motion: int = arg(0, lo=0, help="tabletop tasks: also a frame every N physics substeps (0: one "
                          "frame per step)")
    render: bool = arg(True, help="false: text-only frames (no simulator image)")
    skip_bad_lines: bool = arg(False, help="leave malformed lines of episodes.jsonl out instead of failing")

    def __post_init__(self):
        validate(self)


def default_out(cfg: ReplayConfig) -> Path:
    return replay_animation.gif_path(cfg.run, cfg.task, cfg.method, cfg.seed)


def main(argv: list[str] | None = None) -> replay.Replay:
    cfg = parse(ReplayConfig, argv)
    out = Path(cfg.out) if cfg.out else default_out(cfg)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise UserError(f"--out {out}: the animation is a .gif or an .mp4 file")
    warn = lambda text: print(f"warning: {text}", file=sys.stderr)
    record = replay.find(replay.read_log(cfg.run, cfg.skip_bad_lines, warn), cfg.task, cfg.method, cfg.seed, cfg.disturb_at, cfg.llm)
    from readjax import compilation_cache
    compilation_cache.enable()
    env = replay.record_task(record)
    rep = replay.replay(env, record, replay.run_alpha(cfg.run, record["task"]), cfg.atol, cfg.render, cfg.motion, warn)
    if rep.render_note and cfg.render:
        warn(rep.render_note)
    fr, weights = replay_animation.frames(rep)
    replay_animation.save(fr, weights, out, cfg.fps)
    print(rep.verdict())
    print(f"wrote {out} ({len(fr)} frames{'; ' + rep.render_note if rep.render_note else ''})")
    return rep


def cli_main(argv: list[str] | None = None) -> int:
    rep = guard(main, argv)
    return 0 if rep.matches else DIVERGED_EXIT


if __name__ == "__main__":
    sys.exit(cli_main())

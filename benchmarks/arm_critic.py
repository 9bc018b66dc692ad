"""Does a critic trained on data with the robot arms help ReAd where the arms refuse plans?

`python benchmarks/arm_critic.py [--task sweep/Y2_G3] [--seeds 10] [--out outputs/arm-critic]`

Two critics of one level with the same flags but `--arms`: LLM-policy data (the noisy oracle,
SIMULATED; the paper's trajectory count) collected on the task without the arms and with them (a
proposal whose motion fails leaves the state as it was and costs a step, so the data's returns see
it), each calibrated (`experiments.calibrate`: the critic's own task, expert episodes). Then ReAd-S
and ReAd-J are evaluated WITH the arms (`evaluate --arms true`) scoring with each critic, and SR, ES,
NQ and the feedback per episode (arm motions by kind, the rest) are printed side by side.
Resumable: every step is a train_critic / calibrate / evaluate run in OUT.

sweep/Y2_G3 by default: with critics trained without arms, ReAd-S proposed a colliding joint action
at every step of one of its episodes there (docs/measurements/2026-12-17-roco-arms-and-smollm2.md, "DV-RoCoBench with the robot arms").
The critics' settings are docs/results.md's (6,000 steps at batch 256) with a smaller sign check:
with the arms its Monte-Carlo rollouts step the host planner (a few transitions/s on a CPU)."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Literal

from readjax.config import arg, guard, parse

ORACLE = "noisy-oracle:eps=0.3"


@dataclasses.dataclass(frozen=True)
class Config:
    """Critics trained without and with the arms, both scoring ReAd with the arms."""

    task: str = "sweep/Y2_G3"               # a tabletop level
    seeds: int = arg(10, lo=1, help="evaluated episodes per method and critic")
    methods: tuple[str, ...] = ("read-s", "read-j")   # the ReAd methods evaluated with each critic
    llm: str = ORACLE                       # the LLM of the data and of the evaluation (SIMULATED by default)
    steps: int = arg(6000, lo=1, help="train_critic --steps")
    batch: int = arg(256, lo=1, help="train_critic --batch")
    agreement_states: int = arg(16, lo=1, help="train_critic's sign check: states")
    agreement_rollouts: int = arg(4, lo=1, help="train_critic's sign check: rollouts per state and action")
    seed: int = arg(0, lo=0, help="train_critic --seed (the data's, the split's and the training's); OUT's folders get -seedS when not 0")
    kinds: tuple[Literal["plain", "arms"], ...] = ("plain", "arms")   # the critics: trained without / with the arms
    out: str = "outputs/arm-critic"         # OUT/critic-{plain,arms}, OUT/eval-{plain,arms}


def data_motions(path: Path) -> tuple[int, int, int]:
    """In an LLM-policy data file: (executed steps, proposals fed back as a failed motion, steps
    executed unaccepted). The LLM policy re-plans on feedback, so a failed motion reaches the data
    only where the re-plans ran out."""
    import arm_methods
    from readjax.planning import episode_log
    steps = failed = unaccepted = 0
    for e in episode_log.load_episodes(path):
        steps += len(e["steps"])
        failed += sum(sum(arm_methods.MOTION_FAILED in fb for fb in s.get("feedback") or []) for s in e["steps"])
        unaccepted += sum(not s.get("accepted", True) for s in e["steps"])
    return steps, failed, unaccepted


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    sys.path.insert(0, str(Path(__file__).parent))
    import arm_methods
    from readjax.planning import calibration
    from readjax.critic import pipeline
    from readjax.critic.config import TrainCriticConfig
    from readjax.planning import episode_log, evaluation

    out, walls, results, meta, episodes, data_motion = Path(cfg.out), {}, {}, {}, [], {}
    suffix = f"-seed{cfg.seed}" if cfg.seed else ""
    for kind in cfg.kinds:
        critic = out / f"critic-{kind}{suffix}"
        t0 = time.perf_counter()
        pipeline.run(TrainCriticConfig(task=cfg.task, out=str(critic), behavior="llm", llm=cfg.llm, steps=cfg.steps,
                                       batch=cfg.batch, agreement_states=cfg.agreement_states,
                                       agreement_rollouts=cfg.agreement_rollouts, progress=False,
                                       wandb_mode="disabled", arms=kind == "arms", seed=cfg.seed))
        if "calibration" not in json.loads((critic / "critic.json").read_text()):
            calibration.run(calibration.CalibrateConfig(critic=str(critic), progress=False))
        walls[f"critic-{kind}"] = time.perf_counter() - t0
        m = json.loads((critic / "metrics.json").read_text())
        c = json.loads((critic / "critic.json").read_text())
        meta[kind] = dict(sign=m.get("sign_agreement"), alpha=c["calibration"]["alpha"])
        data_motion[kind] = data_motions(critic / pipeline.LLM_EPISODES)
    for kind in cfg.kinds:
        folder = out / f"eval-{kind}{suffix}"
        t0 = time.perf_counter()
        evaluation.run(evaluation.EvaluateConfig(task=(cfg.task,), method=cfg.methods, llm=cfg.llm, seeds=cfg.seeds,
                                                 critic=(str(out / f"critic-{kind}{suffix}"),), out=str(folder),
                                                 arms=True, progress=False))
        walls[f"eval-{kind}"] = time.perf_counter() - t0
        results[kind] = arm_methods.rows(folder, (cfg.task,), cfg.methods)
        for e in sorted(episode_log.load_episodes(folder / episode_log.EPISODES), key=lambda e: (e["method"], e["seed"])):
            arm = {k: v for k, v in arm_methods.feedback_counts(e).items() if k != "other"}
            if e["complete"] and (not e["success"] or arm):      # where the critics differ, episode by episode
                episodes.append(f"{e['method']} critic-{kind}{suffix} seed {e['seed']}: "
                                f"{'solved' if e['success'] else 'failed'} in {e['es']} steps, NQ {e['nq']}, arm feedback {arm}")

    print(f"\n{cfg.task}, {cfg.llm}, {cfg.seeds} seeds, evaluated with the arms; critic seed {cfg.seed}; "
          + "; ".join(f"critic {'without' if k == 'plain' else 'with'} the arms: sign agreement {v['sign']}, "
                      f"calibrated alpha {v['alpha']:+.3f}" for k, v in meta.items())
          + "; wall s: " + ", ".join(f"{k} {v:.0f}" for k, v in walls.items()) + "\n")
    for kind, (steps, failed, executed) in data_motion.items():
        print(f"critic {kind}'s data: {steps} executed steps; {failed} proposals fed back as failing motions "
              f"and re-planned; {executed} steps executed without acceptance (the re-plans ran out)")
    print("| method | critic | SR | ES | NQ | other feedback | arm feedback: out of reach / IK / collision |")
    print("|---|---|---|---|---|---|---|")
    for m in cfg.methods:
        for kind in cfg.kinds:
            r = results[kind].get((cfg.task, m))
            if r is None:
                continue
            print(f"| {m} | {'without' if kind == 'plain' else 'with'} arms | {r['sr']:.2f} | {r['es']:.1f} | "
                  f"{r['nq']:.1f} | {r['other']:.2f} | {r['reach']:.2f} / {r['ik']:.2f} / {r['collision']:.2f} |")
    print("\nepisodes failed or with arm feedback:\n" + "\n".join(episodes))
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

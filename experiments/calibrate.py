"""Measure ReAd's threshold alpha for a trained critic on held-out seeds and store it in critic.json.

    python -m experiments.calibrate --critic runs/critic_cramped [--first-seed 1000 --seeds 10]

The rule, the states and the record: readjax.planning.calibration. The default seeds (1000 ...)
are disjoint from evaluate's (0 ...); evaluate refuses a critic calibrated on the seeds it evaluates.
"""

from __future__ import annotations

from readjax.config import guard, lazy_import, parse
from readjax.planning import calibration
from readjax.planning.calibration import CalibrateConfig

# Imported at their first use: they import jax (seconds), which --help does not need.
compilation_cache, score = lazy_import("readjax.compilation_cache"), lazy_import("readjax.critic.score")


def _row(name: str, p: dict) -> str:
    cells = "  ".join(f"p{q} {p[f'p{q}']:+.4f}" if p[f"p{q}"] is not None else f"p{q} -" for q in calibration.PERCENTILES)
    return f"  {name:<6} (n={p['n']}): {cells}"


def main(argv: list[str] | None = None, cfg: CalibrateConfig | None = None) -> dict:
    cfg = cfg or parse(CalibrateConfig, argv, description=__doc__.split("\n")[0],
                     prog="python -m experiments.calibrate")
    compilation_cache.enable()
    critic = score.load(cfg.critic)
    cal = calibration.calibrate(critic, cfg)
    print(f"{critic.env.name}: {cal['states']} states of the expert episodes from seeds "
          f"{cal['seeds'][0]}-{cal['seeds'][-1]}; ReAd-J scores (critic units)")
    print(_row("expert", cal["percentiles"]["expert"]))
    print(_row("other", cal["percentiles"]["other"]))
    other = cal["pass_rate_other"]
    print(f"alpha = {cal['alpha']:g} (below the expert score {cal['expert_cutoff']:+.4f}; rule: {cal['rule']})")
    print(f"pass rate at alpha: expert {cal['pass_rate_expert']:.1%}, other legal "
          f"{'-' if other is None else f'{other:.1%}'} (the task profile's alpha is {critic.env.profile.threshold:g})")
    print("ReAd-S local scores, per agent in planning order:")
    for who, c in cal["local"]["agents"].items():
        other = c["pass_rate_other"]
        print(_row("expert", c["percentiles"]["expert"]).replace("expert", f"{who} expert", 1))
        print(_row("other", c["percentiles"]["other"]).replace("other", f"{who} other", 1))
        print(f"  {who}: alpha = {c['alpha']:g}; pass rate expert {c['pass_rate_expert']:.1%}, other "
              f"{'-' if other is None else f'{other:.1%}'}; at the joint alpha {cal['alpha']:g} the expert's "
              f"{c['pass_rate_expert_at_joint_alpha']:.1%} would pass")
    if cfg.write:
        path = calibration.store(cfg.critic, cal)
        print(f"wrote calibration into {path} (experiments.evaluate uses it unless --threshold is given)")
    return cal


if __name__ == "__main__":
    guard(main)

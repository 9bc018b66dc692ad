"""Measure ReAd's threshold alpha for a trained critic on held-out states and store it in critic.json.

    python -m experiments.calibrate --critic runs/critic_cramped [--first-seed 1000 --seeds 10] [--starts reset_random]

The rule, the states and the record: readjax.planning.calibration. The expert's episodes start
from env.reset_random (states the expert never starts from; --starts reset: env.reset), on seeds
(1000 ...) disjoint from evaluate's (0 ...), and no start state of a seed below --avoid-starts is
scored; evaluate refuses a critic calibrated on the seeds it evaluates or on their start states.
"""

from __future__ import annotations

from readjax.config import guard, parse
from readjax.planning import calibration
from readjax.planning.calibration import CalibrateConfig

PROG = "python -m experiments.calibrate"


def main(argv: list[str] | None = None) -> dict:
    """The calibration record (`readjax.planning.calibration.run` on the parsed argv)."""
    return calibration.run(parse(CalibrateConfig, argv, description=__doc__.split("\n")[0], prog=PROG))


if __name__ == "__main__":
    guard(main)

"""One self-contained HTML page of an evaluation: the summary, then every episode step by step.

    python -m experiments.report OUT [--replays 3] [--out FILE.html]

OUT is an `experiments.evaluate --out` folder, or an `experiments.reproduce` table folder
(OUT/TABLE: its table.md / table.png lead, and each run folder below it is one section). The page
is one file (inline CSS and JS, images as data: URIs) so it can be mailed, attached to a wandb run
or opened from a CI artifact without its folder. Per episode a collapsible drill-down: each
step's state text (what the planner was shown, `env.describe` of the re-simulated state), every LLM
answer and the feedback turn sent back, the critic's score and the threshold for each proposal,
which were rejected and why (advantage, physics, parse, failed query), the executed action; the
first --replays episodes also get their animation (`readjax.planning.replay_animation`, rendering costs time).
Every text from the log is escaped: LLM answers are arbitrary.

What the log does not hold, the page does not show: the prompts' history block and system prompt
are not recorded per query (only the answers and the feedback turns are).
"""

from __future__ import annotations

from pathlib import Path

from readjax.config import guard, parse
from readjax.planning import report
from readjax.planning.report import ReportConfig

PROG = "python -m experiments.report"


def main(argv: list[str] | None = None) -> Path:
    """The command's work (`readjax.planning.report.run`) on its parsed argv: the page's path."""
    return report.run(parse(ReportConfig, argv, prog=PROG))


if __name__ == "__main__":
    guard(main)

"""Evaluate LLM planners: the grid of tasks x methods x seeds, one episode per cell.

    python -m experiments.evaluate --task overcooked/cramped_room --method read-j central \
        --llm smollm2 --critic runs/critic_cramped --seeds 10 --out runs/eval

Every finished episode is appended to OUT/episodes.jsonl at once; a rerun with the same --out
skips finished episodes (kill it, start it again: nothing lost, nothing counted twice). Then
OUT/summary.json, summary.md and summary.png are written. LLM answers are cached in
OUT/llm_cache.sqlite (a rerun from scratch costs no queries; NQ still counts them).

Results are never silently wrong (docs/evaluate-runs.md):
- A run is its result-affecting config (`readjax.planning.run_store.RUN_IDENTITY`, and a
  fingerprint of each critic used), kept in OUT/run.json. A rerun into the same --out with another
  one is refused, naming what differs; `--new-run true` puts it in OUT/run-N beside the first
  instead (resuming the run-N of the same config if there is one). OUT/config.json is the config
  that created the run; every invocation is appended to OUT/invocations.jsonl. Seeds, tasks and
  methods may grow.
- An episode whose queries failed for server reasons beyond `--max-failed-fraction` (default 0:
  any failed query) is recorded with "complete": false, left out of SR / ES / NQ, listed in the
  summary, and run again by the next invocation (its record stays in the file; the last complete
  record of a key is the one that counts). The command exits with code 3 while any remain.
- One process per --out: OUT/.lock (flock) is held for the whole run; a second process stops at
  once naming the holder's pid, host and start time.
- A malformed line of episodes.jsonl is moved to OUT/episodes.rejected.jsonl (with its line
  number and the reason) and counted in the summary; a cut last line (a crash mid-write) is cut off.
- Everything written is strict JSON (NaN and infinities become null).
"""

from __future__ import annotations

import sys

from readjax.config import guard, parse
from readjax.planning import evaluation
from readjax.planning.evaluation import EvaluateConfig

PROG = "python -m experiments.evaluate"


def main(argv: list[str] | None = None) -> list[dict]:
    """The command's work (`readjax.planning.evaluation.run`) on its parsed argv: the summary rows."""
    return evaluation.run(parse(EvaluateConfig, argv, prog=PROG))


def cli_main(argv: list[str] | None = None) -> int:
    """The command: exit code 0, 2 for a user error (one line on stderr), 3 when episodes are
    left incomplete (everything else was written)."""
    rows = guard(main, argv)
    return 3 if any(r["incomplete"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(cli_main())

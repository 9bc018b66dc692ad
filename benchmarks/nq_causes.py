"""Which steps cost an evaluation's queries, and why: each re-query counted by what refused the
proposal before it (the critic's threshold, physical verification, a malformed answer, a backend
failure), per task and method and per step t (readjax.planning.query_causes), from an evaluate
run's episodes.jsonl.

    python benchmarks/nq_causes.py --runs OUT/proposer/eps0.3 [--methods read-j central] [--out DIR]

--runs: evaluate --out folders (or their episodes.jsonl); --methods keeps those methods (default
all); --out writes DIR/nq_causes.md, DIR/nq_causes.csv (per task and method, per episode) and
DIR/nq_causes_by_step.csv (per task, method and step t, per episode that reached t).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

from readjax.config import arg, guard, parse
from readjax.planning import episode_log, query_causes


@dataclasses.dataclass(frozen=True)
class Config:
    """Re-queries by cause, per method and per step, of evaluate runs."""

    runs: tuple[str, ...] = arg(help="evaluate --out folders (or episodes.jsonl files)")
    methods: tuple[str, ...] = arg((), help="the methods to count (default every method of the runs)")
    out: Optional[str] = None       # a folder for nq_causes.md / .csv / _by_step.csv


def episodes(runs: tuple[str, ...], methods: tuple[str, ...]) -> list[dict]:
    """The episode records of every run (its episodes.jsonl), those of `methods` when given."""
    found = []
    for run in map(Path, runs):
        path = run / episode_log.EPISODES if run.is_dir() else run
        found += [e for e in episode_log.load_episodes(path) if not methods or e["method"] in methods]
    return found


def main(argv=None) -> str:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    eps = episodes(cfg.runs, cfg.methods)
    if not eps:
        raise SystemExit(f"no episodes in {', '.join(cfg.runs)}" + (f" of {', '.join(cfg.methods)}" if cfg.methods else ""))
    rows = query_causes.by_method(eps)
    text = ("Per episode (means over the episodes): NQ, steps, the re-queries (NQ - refinement calls) by the verdict "
            "of the query before each, the calls that ran out of budget, the refused answers offered again in the "
            "same call, the steps that executed an answer refused earlier in their call, and the refusal rates of "
            "the calls' first proposals and of their re-proposals.\n\n"
            + query_causes.markdown(rows))
    print(text)
    if cfg.out:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "nq_causes.md").write_text(text)
        query_causes.write_csv(rows, out / "nq_causes.csv")
        query_causes.write_csv(query_causes.by_step(eps), out / "nq_causes_by_step.csv")
        print(f"wrote {out / 'nq_causes.md'}, nq_causes.csv, nq_causes_by_step.csv")
    return text


if __name__ == "__main__":
    guard(main)

"""Compare the outputs of benchmarks/compare_trees.sh's two runs (OLD and NEW folders): prints one
line per file and exits 1 when anything but the timings, the folders' names and the fields only
NEW has differs.

    python benchmarks/compare_trees.py --old DIR --new DIR
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from readjax.config import arg, guard, parse
from readjax.critic.training_run import TIMINGS as TIMING_FIELDS

TIMINGS = set(TIMING_FIELDS)
JSON = ("crit/metrics.json", "crit/critic.json", "crit/config.json", "crit_sort/metrics.json",
        "crit_sort/critic.json", "crit_sort/config.json", "eval/summary.json")
LOGS = ("rc", "train.log", "train_sort.log", "cal.log", "eval.log", "bad.log")


@dataclasses.dataclass(frozen=True)
class Config:
    """Compare two compare_trees.sh output folders."""

    old: str = arg(help="the OLD tree's output folder")
    new: str = arg(help="the NEW tree's output folder")


def _plain(x, old: str, new: str):
    return json.loads(json.dumps(x).replace(old, "DIR").replace(new, "DIR"))


def compare_json(cfg: Config, rel: str) -> list[str]:
    a = _plain(json.loads((Path(cfg.old) / rel).read_text()), cfg.old, cfg.new)
    b = _plain(json.loads((Path(cfg.new) / rel).read_text()), cfg.old, cfg.new)
    a = {k: v for k, v in a.items() if k not in TIMINGS | {"out"}}
    b = {k: v for k, v in b.items() if k not in TIMINGS | {"out"}}
    bad = [f"{k}: {a[k]!r} != {b[k]!r}"[:300] for k in sorted(set(a) & set(b)) if a[k] != b[k]]
    bad += [f"{k}: only in OLD" for k in sorted(set(a) - set(b))]
    print(f"{rel}: {'same' if not bad else 'DIFFERS'}" + (f" (only in NEW: {', '.join(sorted(set(b) - set(a)))})"
                                                           if set(b) - set(a) else ""))
    return bad


def compare_params(cfg: Config, rel: str) -> list[str]:
    import jax
    import numpy as np

    from readjax.critic import score
    a, b = (jax.tree.leaves(score.load(Path(d) / rel).params) for d in (cfg.old, cfg.new))
    same = len(a) == len(b) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))
    print(f"{rel} parameters: {'bit-identical' if same else 'DIFFER'} ({len(a)} arrays)")
    return [] if same else [f"{rel}: parameters differ"]


def compare_episodes(cfg: Config) -> list[str]:
    def rows(d):
        lines = (Path(d) / "eval" / "episodes.jsonl").read_text().splitlines()
        return sorted(json.dumps({k: v for k, v in json.loads(x).items() if k not in TIMINGS}, sort_keys=True)
                      for x in lines)
    same = rows(cfg.old) == rows(cfg.new)
    print(f"eval/episodes.jsonl: {'same' if same else 'DIFFERS'} (timings left out)")
    return [] if same else ["episodes differ"]


def compare_table(cfg: Config, rel: str = "quick/single-step/table.csv") -> list[str]:
    """The `--quick` table's cells, row for row (the folders' names replaced)."""
    a, b = ((Path(d) / rel).read_text().replace(d, "DIR") for d in (cfg.old, cfg.new))
    rows_a, rows_b = a.splitlines(), b.splitlines()
    bad = [f"{rel} row {i}: {x!r} != {y!r}"[:300] for i, (x, y) in enumerate(zip(rows_a, rows_b)) if x != y]
    bad += [f"{rel}: {len(rows_a)} rows != {len(rows_b)}"] if len(rows_a) != len(rows_b) else []
    print(f"{rel}: {'same' if not bad else 'DIFFERS'} ({len(rows_b)} rows)")
    return bad


def compare_logs(cfg: Config) -> list[str]:
    bad = []
    for rel in LOGS:
        a, b = ((Path(d) / rel).read_text().replace(d, "DIR") for d in (cfg.old, cfg.new))
        print(f"{rel}: {'same' if a == b else 'DIFFERS'}")
        if a != b:
            bad.append(rel)
    return bad


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    bad = [x for rel in JSON for x in compare_json(cfg, rel)]
    bad += compare_params(cfg, "crit") + compare_params(cfg, "crit_sort") + compare_episodes(cfg) + compare_table(cfg)
    bad += compare_logs(cfg)
    for line in bad:
        print("  " + line)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(guard(main))

"""Two evaluate runs side by side: per task and method present in both, SR / NQ / ES of each with
the tests of readjax.stats (SR: Fisher's exact; NQ, ES: Welch's t; two-sided) on their per-seed
outcomes, and the SR difference's 95% Newcombe interval.

    python benchmarks/compare_runs.py --runs RUN_A RUN_B [--labels A B] [--seeds N]

RUN_A and RUN_B are evaluate --out folders (their summary.json). --seeds N keeps seeds 0..N-1 of
each (the same seeds in both).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

from readjax import stats
from readjax.config import arg, guard, parse


@dataclasses.dataclass(frozen=True)
class Config:
    """Two evaluate runs side by side with the tables' tests."""

    runs: tuple[str, ...] = arg(help="two evaluate --out folders (A, then B)")
    labels: tuple[str, ...] = arg(("A", "B"), help="the two runs' names in the table")
    seeds: Optional[int] = arg(None, lo=1, help="keep seeds 0 .. N-1 of each; default every seed")


def outcomes(row: dict, seeds: int | None) -> dict[str, list[float]]:
    per = row["per_seed"]
    keep = [i for i, s in enumerate(per["seed"]) if seeds is None or s < seeds]
    return {"SR": [float(per["success"][i]) for i in keep], "NQ": [per["nq"][i] for i in keep],
            "ES": [per["es"][i] for i in keep]}


def _mean(x: list[float]) -> str:
    return f"{sum(x) / len(x):.2f}" if x else "-"


def _p(p) -> str:
    return "-" if p is None else f"{p:.3g}"


def table(a: Path, b: Path, labels: tuple[str, str], seeds: int | None) -> str:
    rows_a = {(r["task"], r["method"]): r for r in json.loads((a / "summary.json").read_text())["rows"]}
    rows_b = {(r["task"], r["method"]): r for r in json.loads((b / "summary.json").read_text())["rows"]}
    la, lb = labels
    lines = [f"| task | method | seeds | SR {la} / {lb} (p) | SR difference [95% CI] | NQ {la} / {lb} (p) "
             f"| ES {la} / {lb} (p) |", "|---|---|---|---|---|---|---|"]
    for key in sorted(set(rows_a) & set(rows_b)):
        x, y = outcomes(rows_a[key], seeds), outcomes(rows_b[key], seeds)
        c = stats.compare(x, y, lb)
        ci = "-" if c.sr_ci is None else f"{c.sr_difference:+.2f} [{c.sr_ci[0]:+.2f}, {c.sr_ci[1]:+.2f}]"
        lines.append(f"| {key[0]} | {key[1]} | {len(x['SR'])} / {len(y['SR'])} "
                     f"| {_mean(x['SR'])} / {_mean(y['SR'])} ({_p(c.p['SR'])}) | {ci} "
                     f"| {_mean(x['NQ'])} / {_mean(y['NQ'])} ({_p(c.p['NQ'])}) "
                     f"| {_mean(x['ES'])} / {_mean(y['ES'])} ({_p(c.p['ES'])}) |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> str:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    if len(cfg.runs) != 2 or len(cfg.labels) != 2:
        raise SystemExit("--runs takes two evaluate folders and --labels two names")
    text = table(Path(cfg.runs[0]), Path(cfg.runs[1]), (cfg.labels[0], cfg.labels[1]), cfg.seeds)
    print(text)
    return text


if __name__ == "__main__":
    guard(main)

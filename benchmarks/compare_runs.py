"""Two evaluate runs side by side, or two methods of one run: per task, SR / NQ / ES of each with
the paired tests of readjax.stats (episodes matched on their seed; SR: exact McNemar, NQ, ES:
Wilcoxon signed-rank; two-sided) on their per-seed outcomes, and the SR difference's paired 95%
Newcombe interval; with --methods also every task's (task, seed) pairs pooled ("all tasks"). A
line whose two sides have different seeds has no test (its p columns say why). The p-values are
raw: each line is its own question, with no adjustment for the others.

    python benchmarks/compare_runs.py --runs RUN_A RUN_B [--labels A B] [--seeds N]
    python benchmarks/compare_runs.py --runs RUN --methods read-j reflexion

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
    methods: tuple[str, ...] = arg((), help="two methods of one run (--runs RUN) to compare, task by task and pooled")


def outcomes(row: dict, seeds: int | None) -> dict[str, list]:
    """A summary row's per-seed outcomes with their seeds (seeds 0 .. seeds - 1 with `seeds`)."""
    per = row["per_seed"]
    keep = [i for i, s in enumerate(per["seed"]) if seeds is None or s < seeds]
    return {"seed": [int(per["seed"][i]) for i in keep], "SR": [float(per["success"][i]) for i in keep],
            "NQ": [per["nq"][i] for i in keep], "ES": [per["es"][i] for i in keep]}


def _mean(x: list[float]) -> str:
    return f"{sum(x) / len(x):.2f}" if x else "-"


def _p(p) -> str:
    return "-" if p is None else f"{p:.3g}"


def _rows(run: Path) -> dict:
    return {(r["task"], r["method"]): r for r in json.loads((run / "summary.json").read_text())["rows"]}


def _line(task: str, method: str, x: dict, y: dict, name: str) -> str:
    c = stats.compare(x, y, name)
    if c.unpaired:
        return (f"| {task} | {method} | {len(x['SR'])} / {len(y['SR'])} | no test: {c.unpaired} | - | - | - |")
    ci = "-" if c.sr_ci is None else f"{c.sr_difference:+.2f} [{c.sr_ci[0]:+.2f}, {c.sr_ci[1]:+.2f}]"
    return (f"| {task} | {method} | {c.pairs} "
            f"| {_mean(x['SR'])} / {_mean(y['SR'])} ({_p(c.p['SR'])}) | {ci} "
            f"| {_mean(x['NQ'])} / {_mean(y['NQ'])} ({_p(c.p['NQ'])}) "
            f"| {_mean(x['ES'])} / {_mean(y['ES'])} ({_p(c.p['ES'])}) |")


def _header(la: str, lb: str) -> list[str]:
    return [f"| task | method | pairs | SR {la} / {lb} (McNemar p) | SR difference [paired 95% CI] "
            f"| NQ {la} / {lb} (Wilcoxon p) "
            f"| ES {la} / {lb} (Wilcoxon p) |", "|---|---|---|---|---|---|---|"]


def table(a: Path, b: Path, labels: tuple[str, str], seeds: int | None) -> str:
    """Two runs: each (task, method) present in both."""
    rows_a, rows_b = _rows(a), _rows(b)
    lines = _header(*labels)
    for key in sorted(set(rows_a) & set(rows_b)):
        lines.append(_line(key[0], key[1], outcomes(rows_a[key], seeds), outcomes(rows_b[key], seeds), labels[1]))
    return "\n".join(lines) + "\n"


def methods_table(run: Path, ma: str, mb: str, seeds: int | None) -> str:
    """Two methods of one run, per task and over every task's episodes pooled."""
    rows = _rows(run)
    present = sorted({m for _, m in rows})
    for m in (ma, mb):
        if m not in present:
            raise SystemExit(f"{run} has no method {m!r}; its methods are {', '.join(present)}")
    tasks = sorted({t for t, m in rows if m == ma} & {t for t, m in rows if m == mb})
    keys = ("seed", "SR", "NQ", "ES")
    lines, pooled = _header(ma, mb), ({k: [] for k in keys}, {k: [] for k in keys})
    for t in tasks:
        x, y = outcomes(rows[(t, ma)], seeds), outcomes(rows[(t, mb)], seeds)
        lines.append(_line(t, f"{ma} vs {mb}", x, y, mb))
        for side, o in zip(pooled, (x, y)):
            side["seed"] += [(t, s) for s in o["seed"]]
            for k in keys[1:]:
                side[k] += o[k]
    lines.append(_line("all tasks", f"{ma} vs {mb}", pooled[0], pooled[1], mb))
    return "\n".join(lines) + "\n"


def main(argv=None) -> str:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    if cfg.methods:
        if len(cfg.methods) != 2 or len(cfg.runs) != 1:
            raise SystemExit("--methods takes two methods of one run (--runs RUN)")
        text = methods_table(Path(cfg.runs[0]), cfg.methods[0], cfg.methods[1], cfg.seeds)
        print(text)
        return text
    if len(cfg.runs) != 2 or len(cfg.labels) != 2:
        raise SystemExit("--runs takes two evaluate folders and --labels two names")
    text = table(Path(cfg.runs[0]), Path(cfg.runs[1]), (cfg.labels[0], cfg.labels[1]), cfg.seeds)
    print(text)
    return text


if __name__ == "__main__":
    guard(main)

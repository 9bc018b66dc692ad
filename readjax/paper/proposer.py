"""The proposer-quality sweep (`reproduce proposer`; SIMULATED, not one of the paper's tables): SR
and NQ of ReAd-J, ReAd-S and Central Plan against the noisy oracle's mistake rate eps
(`runs.PROPOSER_EPS` on `runs.PROPOSER_LEVELS`), each level's critic and thresholds the same in
every run (trained on the data of reproduce's --llm / --data-llm and calibrated once): only the
proposer changes, so the figure shows the critic's filter as a function of the proposer's quality.

`build(results, runs)` makes the `Sweep` table from the runs' summary rows (one run per eps): a
row per (level, eps), a column group per method, Central Plan the reference. Its tests are the
tables' (readjax.paper.tables.compare_cells): per row, ReAd-J and ReAd-S against Central Plan on the
same seeds (SR: exact McNemar, NQ: Wilcoxon signed-rank), Holm over every test of the figure.
table.csv (the tables' columns) adds each point's level, eps and 95% interval (SR: Wilson; NQ: the percentile bootstrap
of the seeds' mean, `stats.bootstrap_mean_ci`); table.png draws those bands.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

from readjax import stats
from readjax.paper import tables
from readjax.paper.runs import Run

METRICS = ("SR", "NQ")
INTERVALS = {"SR": "wilson95", "NQ": "bootstrap95"}
COLORS = {"ReAd-J": "tab:blue", "ReAd-S": "tab:green", "Central Plan": "tab:gray"}
NOTE = ("SIMULATED proposer: rows are a level at the noisy oracle's eps, its mistake rate (per agent the expert's "
        "action with probability 1 - eps, else a wrong, impossible, premature-WAIT or malformed answer). Every row of "
        "a level scores with the same critic and thresholds (trained on the data of the header's LLM, calibrated "
        "once): only the proposer changes. The paper has no such experiment ('n/a'). table.png: the means with 95% "
        "bands (SR: Wilson; NQ: bootstrap of the seeds' mean, 2,000 resamples); table.csv: the bands and every test.")


def eps_of(run: Run) -> float:
    """The noisy oracle's eps of a proposer run (its `llm`, noisy-oracle:eps=E)."""
    return float(run.llm.rpartition("eps=")[2])


@dataclasses.dataclass
class Sweep(tables.Table):
    """The proposer table: `points` maps each row to its (level, eps)."""
    points: dict[str, tuple[str, float]] = dataclasses.field(default_factory=dict)
    extra_columns: ClassVar[tuple[str, ...]] = ("level", "eps", "ci_low", "ci_high", "interval")

    def interval(self, c: tables.Cell, m: str):
        """The 95% interval of a cell's metric (None without per-seed outcomes)."""
        if not c.outcomes:
            return None
        xs = c.outcomes[m]
        return stats.wilson(int(sum(xs)), len(xs)) if m == "SR" else stats.bootstrap_mean_ci(xs)

    def extra(self, c: tables.Cell, m: str) -> list[str]:
        """table.csv's level, eps and 95% interval columns of one cell's metric."""
        level, eps = self.points[c.row]
        ci = self.interval(c, m) or (None, None)
        return [level, f"{eps:g}", _num(ci[0]), _num(ci[1]), INTERVALS[m]]

    def figure(self, path: Path) -> None:
        """A panel per metric (rows) and level (columns): each method's mean against eps with its
        95% band; a * over a ReAd point whose Holm-adjusted test against Central Plan is < 0.05."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        levels = list(dict.fromkeys(level for level, _ in self.points.values()))
        fig, axes = plt.subplots(len(self.metrics), len(levels), squeeze=False, figsize=(max(3.6 * len(levels), 7.5), 6))
        for j, level in enumerate(levels):
            for i, m in enumerate(self.metrics):
                ax = axes[i][j]
                for group in self.groups():
                    self.draw(ax, level, group, m)
                ax.set_title(f"{level} {m}", fontsize=9)
                ax.set_xlabel("proposer's mistake rate eps (SIMULATED)", fontsize=7)
                if m == "SR":
                    ax.set_ylim(-0.03, 1.05)
        axes[0][0].legend(fontsize=7)
        fig.suptitle("SIMULATED LLM (noisy-oracle): SR and NQ against the proposer's mistake rate eps,\n"
                     "the same critic and thresholds at every eps", fontsize=9, color="red")
        fig.text(0.5, 0.005, "SIMULATED proposer. Bands: 95% (SR Wilson, NQ bootstrap of the seeds' mean);\n"
                 "* Holm-adjusted p < 0.05 against Central Plan (paired by seed, Holm over the figure's tests)",
                 ha="center", fontsize=7)
        fig.tight_layout(rect=(0, 0.05, 1, 0.93))
        fig.savefig(path, dpi=110)
        plt.close(fig)

    def draw(self, ax, level: str, group: str, m: str) -> None:
        """One method's line on one level's panel, its band and its stars."""
        points = sorted((eps, self.cell(row, group)) for row, (lv, eps) in self.points.items() if lv == level)
        points = [(e, c) for e, c in points if c is not None and c.ours and c.ours[m][0] is not None]
        if not points:
            return
        xs = [e for e, _ in points]
        ys = [c.ours[m][0] for _, c in points]
        bands = [self.interval(c, m) or (y, y) for (_, c), y in zip(points, ys)]
        color = COLORS.get(group)
        ax.plot(xs, ys, "o-", color=color, label=group, markersize=3)
        ax.fill_between(xs, [b[0] for b in bands], [b[1] for b in bands], color=color, alpha=0.2)
        for x, y, (_, c) in zip(xs, ys, points):
            if c.comparison is not None and c.comparison.differs(m):
                ax.annotate("*", (x, y), textcoords="offset points", xytext=(0, 4), ha="center", color=color)


def _num(x) -> str:
    return "" if x is None else f"{x:.6g}"


def build(results: dict[str, list[dict]], runs: list[Run]) -> Sweep:
    """The Sweep of the proposer runs (one per eps) from their summary rows by run name: a row per
    (level, eps), level first; a run not in `results` gives empty cells."""
    cells, points = [], {}
    for level in dict.fromkeys(t for r in runs for t in r.tasks):
        for run in sorted((r for r in runs if level in r.tasks), key=eps_of):
            row = f"{level}, eps {eps_of(run):g}"
            points[row] = (level, eps_of(run))
            cells += [tables.run_cell(row, tables.NAMES[m], results.get(run.name, []), level, m) for m in run.methods]
    return tables.compare_cells(Sweep("proposer", cells, metrics=METRICS, notes=(NOTE,), points=points))

"""The paper's tables from evaluation summaries: ours beside the paper's values, as table.md
(the paper's layout: rows x column groups, each cell "ours (paper)"), table.csv (one line per
cell and metric) and table.png (grouped bars with error bars, the paper's values as black marks).

`build(TABLE, results)` takes each evaluate run's summary rows (`summary.json`'s "rows") by run
name (experiments.reproduce's `Run.name`). Averages (DV-RoCoBench, Overcooked) are the mean over
levels of the levels' means, ± the standard error of that average (sqrt(sum of the levels' squared
standard errors) / levels; the paper prints the mean of its levels' spreads instead); they are
written only when every level has a result.

Tests (readjax.stats): every cell is compared with its table's reference method on the same task
(`REFERENCE`: Central Plan where the table has it; ReAd-S in Table 1; the multi-step variant in
Table 2; the 100% LLM-data critic in Table 7), paired by seed (the same seed of the two methods is
one pair; an average row pairs (level, seed) over every level): SR by the exact McNemar test, NQ and
ES by the Wilcoxon signed-rank test, two-sided, on the per-seed outcomes of summary.json; cells
whose seeds differ from their reference's get no test. The family of a table is every test of its
comparisons with the reference (every cell and metric, averages included, copies not): Holm's
step-down adjustment over it. table.csv carries each raw p beside its Holm-adjusted p and the SR
difference with its paired 95% interval; table.md marks with * the cells whose adjusted p < 0.05
and names the family and the tests.

Honest rows: a cell whose per-episode outcomes (SR, NQ and ES of every seed) equal those of another
method's cell on the same task is marked "= <that method>" (`mark_copies`): the same episodes, not a
separate result (the prompt-blind SIMULATED LLM gives them to methods that differ only in their
prompts); it stays out of the Holm family. A ReAd cell whose critic fails its quality gate (or
whose critic reproduce does not find, so that its gate is unknown) is marked † (`mark_gate`), the
reason in the table's notes and table.csv.

Critic variance (`pool`): with K critics per task, `build` makes one view per critic (critic i's
ReAd cells beside the cells of the methods without a critic, which ran once and are the same in
every view), each with its own tests and its own Holm family; the pooled cell is the mean of the
critics' means ± the mean of their standard errors over seeds, a ReAd cell with the critics' range
[low, high] beside it (table.csv: every critic's line, its own p and Holm p, and the mean's line
with the critics' min, max and SD), and its * only where every critic's adjusted test holds with
the same sign (`every_critic_claim`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import ClassVar, Collection, Optional

import numpy as np

from readjax import stats
from readjax.paper import values
from readjax.paper.runs import MIXES, OVERCOOKED, PAPER_ALPHA, ROCO_LEVELS, runs_of

METRICS = ("SR", "NQ", "ES")
KEYS = {"SR": "sr", "NQ": "nq", "ES": "es"}
TITLES = {
    "roco": "DV-RoCoBench, 14 levels (the paper's detailed DV-RoCoBench table)",
    "overcooked": "Overcooked-AI (the paper's Overcooked-AI table)",
    "disturbance": "Disturbance: sandwich/recipe3 reset after n steps (Table 1)",
    "single-step": "Plan refinement vs single-step on sweep/Y3_G3 (Table 2)",
    "data-mix": "Critic data: LLM-policy % : expert % on sweep/Y3_G3 (Table 7)",
    "tokens": "Tokens for planning and for the critics' data (Tables 8 and 9)",
    "open-llm": "sweep/Y2_G3 with an open model, temperature 0, top_p 0.1 (Table 10)",
    "proposer": "SR and NQ against the SIMULATED proposer's mistake rate eps, the same critics (not in the paper)",
}
PAPER_LLM = {"open-llm": "Llama-3.1-70B-Instruct (temperature 0, top_p 0.1)"}   # else GPT-4-Turbo
NAMES = {"read-s": "ReAd-S", "read-j": "ReAd-J", "roco": "RoCo", "roco-l": "RoCo-L", "roco-p": "RoCo-P",
         "central": "Central Plan", "react": "ReAct", "reflexion": "Reflexion", "mindagent": "MindAgent",
         "read-j-single": "ReAd-J (single-step)", "read-s-single": "ReAd-S (single-step)"}


@dataclasses.dataclass
class Cell:
    """One table cell: our values (mean, se per metric; None where not run) and the paper's, the
    tasks and method whose episodes it holds, and its marks (a copy of another cell, a critic that
    fails its gate)."""
    row: str
    group: str
    ours: Optional[dict[str, tuple[Optional[float], Optional[float]]]]
    paper: Optional[dict[str, tuple[float, Optional[float]]]]
    seeds: int = 0
    llm: str = ""
    simulated: bool = False
    outcomes: Optional[dict[str, list]] = None             # per seed: "seed", SR 0/1, NQ, ES (the tests' input)
    comparison: Optional[stats.Comparison] = None          # against the table's reference (`compare_cells`)
    tasks: tuple[str, ...] = ()                            # the task (an average: every level)
    method: str = ""                                       # the method's key (read-j, central, ...)
    mix: Optional[int] = None                              # data-mix: the critic's LLM share
    copy_of: str = ""                                      # the method whose episodes these are (`mark_copies`)
    gate: str = ""                                         # why its critic fails the quality gate (`mark_gate`)
    members: list["Cell"] = dataclasses.field(default_factory=list)   # per critic: this cell in its view (`pool`)
    spread: dict[str, tuple[float, float, float]] = dataclasses.field(default_factory=dict)  # min, max, SD of the critics' means
    claims: dict[str, bool] = dataclasses.field(default_factory=dict)  # the star of a pooled cell (`every_critic_claim`)

    def starred(self, metric: str) -> bool:
        """The * of a metric: the Holm-adjusted test against the reference (a pooled cell: every critic's)."""
        if self.members:
            return self.claims.get(metric, False)
        return self.comparison is not None and self.comparison.differs(metric)


@dataclasses.dataclass
class Table:
    name: str
    cells: list[Cell]
    metrics: tuple[str, ...] = METRICS
    unit: str = ""                      # appended to the metric's column title (tokens: "M")
    notes: tuple[str, ...] = ()
    family: int = 0                     # the tests Holm's adjustment ran over (`compare_cells`)
    views: list["Table"] = dataclasses.field(default_factory=list)   # per critic, the table it pools (`pool`)
    extra_columns: ClassVar[tuple[str, ...]] = ()    # a subclass's own csv columns after the common ones (`extra`)

    @property
    def simulated(self) -> bool:
        return any(c.simulated for c in self.cells)

    def rows(self) -> list[str]:
        return list(dict.fromkeys(c.row for c in self.cells))

    def groups(self) -> list[str]:
        return list(dict.fromkeys(c.group for c in self.cells))

    def cell(self, row: str, group: str) -> Optional[Cell]:
        return next((c for c in self.cells if c.row == row and c.group == group), None)

    def write(self, folder: Path, header: str = "") -> None:
        folder = Path(folder)
        (folder / "table.md").write_text(header + "\n" + self.markdown())
        self.write_csv(folder / "table.csv")
        self.figure(folder / "table.png")

    def markdown(self) -> str:
        groups = self.groups()
        titles = [f"{g} {m}{self.unit}" for g in groups for m in self.metrics]
        lines = ["| | " + " | ".join(titles) + " |", "|---" * (len(titles) + 1) + "|"]
        for row in self.rows():
            cells = []
            for g in groups:
                c = self.cell(row, g)
                for m in self.metrics:
                    cells.append(_cell_text(c, m))
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        notes = ["", "Each cell: ours (paper). ours = mean ± standard error over the seeds; '-' = not run, "
                     "'n/a' = the paper has no value."]
        notes += critic_notes(self) + test_notes(self) + copy_notes(self) + gate_notes(self)
        notes += [f"{n}" for n in self.notes]
        return "\n".join(lines + notes) + "\n"

    def write_csv(self, path: Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["table", "row", "group", "metric", "critic", "ours_mean", "ours_se", "seeds", "paper_mean",
                        "paper_spread", "llm", "simulated", "reference", "test", "pairs", "p_value", "p_holm",
                        "holm_family", "sr_difference", "sr_difference_ci_low", "sr_difference_ci_high",
                        "copy_of", "critic_gate", "no_test", "star", "critics_min", "critics_max", "critics_sd", *self.extra_columns])
            for c in self.cells:
                for critic, x, family in self.csv_cells(c):
                    for m in self.metrics:
                        mean, se = (x.ours or {}).get(m, (None, None))
                        pm, ps = (x.paper or {}).get(m, (None, None))
                        spread = [_num(v) for v in x.spread[m]] if m in x.spread else ["", "", ""]
                        w.writerow([self.name, x.row, x.group, m, critic, _num(mean), _num(se), x.seeds, _num(pm),
                                    _num(ps), x.llm, x.simulated] + _test_columns(x, m, family) + [x.copy_of, x.gate]
                                   + [x.comparison.unpaired if x.comparison else "", x.starred(m)] + spread + self.extra(x, m))

    def csv_cells(self, c: Cell) -> list[tuple[str, Cell, int]]:
        """table.csv's lines of a cell: (critic, cell, Holm family size): one, critic ""; a pooled
        cell's each critic's (critic i, in that critic's family) and the pooled one ("mean")."""
        if not c.members:
            return [("", c, self.family)]
        return [(str(i), m, v.family) for i, (m, v) in enumerate(zip(c.members, self.views))] + [("mean", c, 0)]

    def extra(self, c: Cell, m: str) -> list[str]:
        """The values of `extra_columns` on one csv line (none here)."""
        return []

    def figure(self, path: Path) -> None:
        """One panel per metric: bars per column group over the rows, our standard errors as error
        bars, the paper's means as black marks over each bar."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows, groups = self.rows(), self.groups()
        width = 0.8 / max(len(groups), 1)
        fig, axes = plt.subplots(1, len(self.metrics), squeeze=False,
                                 figsize=(3 + 0.35 * len(rows) * max(len(groups), 2) * len(self.metrics) ** 0.5, 3.8))
        for ax, m in zip(axes[0], self.metrics):
            for j, g in enumerate(groups):
                xs, ys, es, px, py = [], [], [], [], []
                for i, row in enumerate(rows):
                    c = self.cell(row, g)
                    mean, se = ((c.ours or {}).get(m, (None, None))) if c else (None, None)
                    if mean is not None:
                        xs.append(i + j * width), ys.append(mean), es.append(se or 0.0)
                    if c and c.paper and m in c.paper:
                        px.append(i + j * width), py.append(c.paper[m][0])
                ax.bar(xs, ys, width, yerr=es, capsize=2, label=g)
                ax.plot(px, py, "k_", markersize=max(4, 40 * width), markeredgewidth=2,
                        label="paper" if j == 0 else None)
            ax.set_xticks([i + width * (len(groups) - 1) / 2 for i in range(len(rows))])
            ax.set_xticklabels([r.split("/")[-1] for r in rows], rotation=30, ha="right", fontsize=7)
            ax.set_title(m + self.unit)
            if m == "SR":
                ax.set_ylim(0, 1.05)
        axes[0][0].legend(fontsize=6)
        title = TITLES.get(self.name, self.name)
        fig.suptitle(("SIMULATED LLM (noisy-oracle) — " if self.simulated else "") + title, fontsize=9,
                     color="red" if self.simulated else "black")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def _num(x) -> str:
    return "" if x is None else f"{x:.6g}"


def _test_columns(c: Cell, m: str, family: int) -> list[str]:
    """reference, test, pairs, raw p, Holm-adjusted p, the family's size, sr_difference and its
    interval (SR rows only) of one csv line."""
    k = c.comparison
    if k is None or m not in stats.TESTS:
        return [""] * 9
    ci = k.sr_ci if m == "SR" and k.sr_ci else (None, None)
    adjusted = k.p_adjusted.get(m)
    return [k.reference, stats.TESTS[m], k.pairs, _num(k.p.get(m)), _num(adjusted), family if adjusted is not None else "",
            _num(k.sr_difference) if m == "SR" else "", _num(ci[0]), _num(ci[1])]


def _cell_text(c: Optional[Cell], m: str) -> str:
    if c is None:
        return "-"
    mean, se = (c.ours or {}).get(m, (None, None))
    ours = "-" if mean is None else f"{mean:.2f}" + ("" if se is None else f" ± {se:.2f}")
    if mean is not None and m in c.spread:
        ours += f" [{c.spread[m][0]:.2f}, {c.spread[m][1]:.2f}]"
    if mean is not None and c.starred(m):
        ours += "*"
    if mean is not None and c.gate:
        ours += "†"
    pm, ps = (c.paper or {}).get(m, (None, None))
    paper = "n/a" if pm is None else f"{pm:g}" + ("" if ps is None else f"±{ps:g}")
    return f"{ours} ({paper})" + (f" = {c.copy_of}" if c.copy_of and mean is not None else "")


def compared(table: Table) -> list[Cell]:
    """The cells that carry tests: the table's, or a pooled table's per-critic cells."""
    return [m for c in table.cells for m in (c.members or [c]) if m.comparison]


def family_text(table: Table) -> str:
    """The tests and the Holm family of a table in one sentence ("" for a table without tests)."""
    cells = compared(table)
    refs = sorted({c.comparison.reference for c in cells})
    if not refs:
        return ""
    metrics = ", ".join(m for m in table.metrics if m in stats.TESTS)
    pooled = any("average" in (c.row, c.group) for c in cells)
    size = (f"per critic, the {' / '.join(str(n) for n in dict.fromkeys(v.family for v in table.views))} tests of this "
            "table with that critic's ReAd cells" if table.views else f"the {table.family} tests of this table")
    return (f"against {' / '.join(refs)} on the same task, paired by seed (SR: exact McNemar test on the discordant "
            "seeds, NQ and ES: Wilcoxon signed-rank test; two-sided"
            + ("; average rows: every level's (level, seed) pairs pooled" if pooled else "")
            + f"); Holm family: {size} (every cell's against {' / '.join(refs)} "
            f"on {metrics}" + (", average rows included" if pooled else "") + ", copies ('=') left out)")


def star_rule(table: Table) -> str:
    """What a * means in this table."""
    if table.views:
        return (f"* only where the test holds for every one of the {len(table.views)} critics: its Holm-adjusted "
                f"p < {stats.ALPHA:g} in each critic's family, the difference of the same sign")
    return f"* marks a Holm-adjusted p < {stats.ALPHA:g}"


def critic_notes(table: Table) -> list[str]:
    """The note on a table pooled over critics (`pool`)."""
    if not table.views:
        return []
    return [f"{len(table.views)} critics per task: ours = the mean over the critics of their cells' means ± the mean "
            "of their standard errors over seeds; [low, high] after a ReAd cell: the lowest and highest of the "
            "critics' means (the spread across critics; table.csv has their SD and every critic's cell). A method "
            "without a critic ran once: its cell is in every critic's family."]


def test_notes(table: Table) -> list[str]:
    """The notes on a table's tests: the star, the tests, the Holm family; the cells left untested
    because their seeds differ from their reference's."""
    family = family_text(table)
    if not family:
        return []
    lines = [f"* after ours: {star_rule(table).removeprefix('* ').removeprefix('marks a ')}, tests {family}; no * "
             "means these seeds do not separate the two after that adjustment. table.csv has every raw and "
             "Holm-adjusted p and the SR difference's paired 95% interval (Newcombe)."]
    unpaired = list(dict.fromkeys(f"{c.row} / {c.group}" for c in compared(table) if c.comparison.unpaired))
    if unpaired:
        lines.append(f"No test where a cell's seeds differ from its reference's: {'; '.join(unpaired)}.")
    return lines


def copy_notes(table: Table) -> list[str]:
    """The note on the cells marked '= X', and the methods every one of whose cells is a copy."""
    copies = [c for c in table.cells if c.copy_of]
    if not copies:
        return []
    whole = []
    for name in dict.fromkeys(_series(table, c) for c in copies):
        mine = [c for c in table.cells if _series(table, c) == name and c.ours]
        others = {c.copy_of for c in mine}
        if mine and all(c.copy_of for c in mine) and len(others) == 1:
            whole.append(f"{name} = {others.pop()}")
    line = ("= X after a cell: its per-episode outcomes (SR, NQ and ES of every seed) are those of X on the same "
            "task: the same episodes, not a separate result; left out of the Holm family.")
    if whole:
        line += f" Every cell: {'; '.join(whole)}."
    return [line]


def gate_notes(table: Table) -> list[str]:
    """The note on the cells marked †: each failing critic's task and reason."""
    reasons = dict.fromkeys((f"critic {i}: " if c.members else "") + m.gate for c in table.cells if len(c.tasks) == 1
                            for i, m in enumerate(c.members or [c]) if m.gate)     # an average's are its levels'
    reasons = reasons or dict.fromkeys(c.gate for c in table.cells if c.gate)
    if not reasons:
        return []
    return ["† after ours: the cell's critic fails its quality gate (readjax.critic.quality) or was not found: " + "; ".join(reasons)
            + "."]


# ------------------------------------------------------------------ tables from summaries
def _find(rows: list[dict], task: str, method: str) -> Optional[dict]:
    return next((r for r in rows if r["task"] == task and r["method"] == method), None)


def _outcomes(summary: Optional[dict]) -> Optional[dict[str, list]]:
    """A summary row's per-seed outcomes by metric, with their seeds (None for a summary written
    without them)."""
    per = (summary or {}).get("per_seed")
    if not isinstance(per, dict):
        return None
    return {"seed": [int(s) for s in per["seed"]], "SR": [float(x) for x in per["success"]],
            "NQ": list(per["nq"]), "ES": list(per["es"])}


def _cell(row: str, group: str, summary: Optional[dict], paper: Optional[str], task: str, method: str,
          mix: Optional[int] = None) -> Cell:
    ours = None
    if summary is not None and summary.get("sr") is not None:
        ours = {m: (summary[KEYS[m]], summary[KEYS[m] + "_se"]) for m in METRICS}
    return Cell(row, group, ours, values.parse(paper) if paper else None,
                seeds=int(summary["seeds"]) if summary else 0, llm=summary["llm"] if summary else "",
                simulated=bool(summary and summary["simulated"]), outcomes=_outcomes(summary) if ours else None,
                tasks=(task,), method=method, mix=mix)


def run_cell(row: str, group: str, rows: list[dict], task: str, method: str) -> Cell:
    """The cell of `method` on `task` from one run's summary rows, without a paper value (a table
    the paper does not have: readjax.paper.proposer)."""
    return _cell(row, group, _find(rows, task, method), None, task, method)


def _average(cells: list[Cell], row: str, group: str, paper: Optional[str]) -> Cell:
    """The average over levels: mean of the levels' means, ± the standard error of that mean;
    its outcomes are the levels' pooled, each keyed by (level, seed) (for the paired tests)."""
    ours, pooled = None, None
    if cells and all(c.ours for c in cells):
        ours = {m: (sum(c.ours[m][0] for c in cells) / len(cells),
                    stats.se_of_mean_of_means([c.ours[m][1] for c in cells])) for m in METRICS}
        if all(c.outcomes for c in cells):
            pooled = {m: [x for c in cells for x in c.outcomes[m]] for m in METRICS}
            pooled["seed"] = [(c.tasks[0], s) for c in cells for s in c.outcomes["seed"]]
    return Cell(row, group, ours, values.parse(paper) if paper else None,
                seeds=min((c.seeds for c in cells), default=0), llm=cells[0].llm if cells else "",
                simulated=any(c.simulated for c in cells), outcomes=pooled,
                tasks=tuple(t for c in cells for t in c.tasks), method=cells[0].method if cells else "")


# Each table's reference method, and the axis of the cell that names it ("group": the column
# group, "row": the row); the single-step variants are compared with their multi-step method.
REFERENCE = {"roco": ("group", "Central Plan"), "open-llm": ("group", "Central Plan"),
             "overcooked": ("row", "Central Plan"), "disturbance": ("group", "ReAd-S"),
             "data-mix": ("row", "100%:0%"), "single-step": ("row", None), "proposer": ("group", "Central Plan")}


def reference_of(table: Table, c: Cell) -> Optional[Cell]:
    """The cell `c` is tested against (None for the reference itself or where there is none)."""
    axis, name = REFERENCE.get(table.name, (None, None))
    if axis == "row" and name is None:           # single-step: "ReAd-J (single-step)" vs "ReAd-J"
        name = c.row.removesuffix(" (single-step)")
    if axis is None or (c.group if axis == "group" else c.row) == name:
        return None
    return table.cell(name, c.group) if axis == "row" else table.cell(c.row, name)


def _series(table: Table, c: Cell) -> str:
    """The name of the compared thing a cell belongs to (a method, a mix): its group or its row,
    whichever axis names the table's reference."""
    return c.group if REFERENCE.get(table.name, ("group",))[0] == "group" else c.row


def _position(table: Table, c: Cell) -> str:
    """The other axis: the task (or average, or disturbance) the cell is on."""
    return c.row if REFERENCE.get(table.name, ("group",))[0] == "group" else c.group


def mark_copies(table: Table) -> Table:
    """Mark each cell whose per-episode outcomes equal those of another series' cell at the same
    position ("= X", `Cell.copy_of`): X is the cell's reference where that one is equal, else the
    first equal one earlier in the table; a reference cell is never marked."""
    references = {id(r) for r in (reference_of(table, c) for c in table.cells) if r is not None}
    for i, c in enumerate(table.cells):
        if not c.outcomes or id(c) in references:
            continue
        ref = reference_of(table, c)
        earlier = [o for o in table.cells[:i] if _position(table, o) == _position(table, c) and not o.copy_of]
        same = next((o for o in ([ref] if ref else []) + earlier if o.outcomes == c.outcomes), None)
        if same is not None:
            c.copy_of = _series(table, same)
    return table


def compare_cells(table: Table) -> Table:
    """Every cell's `comparison` with its reference, where both have per-seed outcomes; the copies
    marked (`mark_copies`), and Holm's adjustment over the family of every other comparison's tests."""
    mark_copies(table)
    for c in table.cells:
        ref = reference_of(table, c)
        if c.outcomes and ref is not None and ref.outcomes:
            name = ref.group if REFERENCE[table.name][0] == "group" else ref.row
            c.comparison = stats.compare(c.outcomes, ref.outcomes, name)
    family = [(c, m) for c in table.cells if c.comparison and not c.copy_of for m in table.metrics
              if c.comparison.p.get(m) is not None]
    adjusted = stats.holm([c.comparison.p[m] for c, m in family])
    by_cell: dict[int, dict[str, Optional[float]]] = {}
    for (c, m), p in zip(family, adjusted):
        by_cell.setdefault(id(c), {})[m] = p
    for c in table.cells:
        if c.comparison and id(c) in by_cell:
            c.comparison = dataclasses.replace(c.comparison, p_adjusted=by_cell[id(c)])
    table.family = len(family)
    return table


def mark_gate(table: Table, failing: dict[tuple[str, Optional[int]], str], needs_critic: Collection[str]) -> Table:
    """Mark † (`Cell.gate`) each cell of a method in `needs_critic` whose critic fails its quality
    gate: `failing` maps a critic's (task, mix) to why; an average is marked by its levels'."""
    for c in table.cells:
        if c.method in needs_critic:
            why = [f"{t}: {failing[(t, c.mix)]}" for t in c.tasks if (t, c.mix) in failing]
            c.gate = "; ".join(why)
    return table


def pool(views: list[Table], needs_critic: Collection[str]) -> Table:
    """The table over K critics from each critic's view (the same cells in the same order: `build`,
    `compare_cells` and `mark_gate` with critic i's ReAd cells beside the cells of the methods
    without a critic, which every view shares): each cell pooled (`pooled_cell`), its * only where
    every critic's holds (`every_critic_claim`). One view is the table as it is."""
    if len(views) == 1:
        return views[0]
    first = views[0]
    if any([(c.row, c.group) for c in v.cells] != [(c.row, c.group) for c in first.cells] for v in views):
        raise ValueError("the critics' views of a table hold different cells")
    cells = [pooled_cell([v.cells[i] for v in views], [reference_of(v, v.cells[i]) for v in views],
                         c.method in needs_critic) for i, c in enumerate(first.cells)]
    return Table(first.name, cells, first.metrics, first.unit, first.notes, views=list(views))


def pooled_cell(members: list[Cell], references: list[Optional[Cell]], per_critic: bool) -> Cell:
    """One cell over K critics: the mean of their means ± the mean of their standard errors; with
    `per_critic` (a ReAd cell) the min, max and SD (ddof 1) of their means; a copy where every
    critic's is a copy of the same method; the gates of the critics that fail it."""
    c0, ours, spread = members[0], None, {}
    if all(m.ours for m in members):
        ours = {}
        for metric in c0.ours:
            means, ses = [m.ours[metric][0] for m in members], [m.ours[metric][1] for m in members]
            if any(x is None for x in means):
                ours[metric] = (None, None)
                continue
            ours[metric] = (float(np.mean(means)), None if any(x is None for x in ses) else float(np.mean(ses)))
            if per_critic:
                spread[metric] = (min(means), max(means), float(np.std(means, ddof=1)))
    copy = c0.copy_of if all(m.copy_of == c0.copy_of for m in members) else ""
    gate = "; ".join(f"critic {i}: {m.gate}" for i, m in enumerate(members) if m.gate)
    claims = {metric: every_critic_claim(members, references, metric) for metric in stats.TESTS}
    return dataclasses.replace(c0, ours=ours, outcomes=None, comparison=None, copy_of=copy, gate=gate,
                               seeds=min(m.seeds for m in members), members=list(members), spread=spread,
                               claims=claims)


def every_critic_claim(members: list[Cell], references: list[Optional[Cell]], metric: str) -> bool:
    """A pooled cell's * on `metric`: every critic's test against its reference holds (Holm-adjusted
    p < ALPHA in that critic's family) and every critic's difference from it has the same sign."""
    signs = set()
    for c, ref in zip(members, references):
        if c.comparison is None or not c.comparison.differs(metric) or ref is None or not ref.ours:
            return False
        signs.add(float(np.sign(c.ours[metric][0] - ref.ours[metric][0])))
    return len(signs) == 1 and 0.0 not in signs


def threshold_suffix(run) -> str:
    """A Run's column-group suffix: its fixed alpha (the ablation), else nothing."""
    return "" if run.threshold is None else f" (alpha = {run.threshold:g})"


def build(name: str, results: dict[str, list[dict]]) -> Table:
    """The Table of one TABLE (not tokens: `tokens_table`) from its runs' summary rows."""
    cells: list[Cell] = []
    if name == "roco":
        for run in runs_of(name):
            rows = results.get(run.name, [])
            for method in run.methods:
                group = NAMES[method] + threshold_suffix(run)
                level_cells = [_cell(t, group, _find(rows, t, method), values.ROCO[method][t], t, method)
                               for t in ROCO_LEVELS]
                cells += level_cells
                cells.append(_average(level_cells, "average", group, values.ROCO[method]["average"]))
        order = runs_of(name)[0].methods             # an ablation's columns beside its method's
        cells.sort(key=lambda c: order.index(c.method))
    elif name == "overcooked":
        rows = results["runs"]
        for method in runs_of(name)[0].methods:
            layout_cells = [_cell(NAMES[method], t.split("/")[1], _find(rows, t, method),
                                  values.OVERCOOKED[method][t], t, method) for t in OVERCOOKED]
            cells += layout_cells
            cells.append(_average(layout_cells, NAMES[method], "average", values.OVERCOOKED[method]["average"]))
    elif name == "disturbance":
        for run in runs_of(name):
            for method in run.methods:
                cells.append(_cell(f"n = {run.disturb_at}", NAMES[method], _find(results[run.name], run.tasks[0], method),
                                   values.DISTURBANCE[run.disturb_at][method], run.tasks[0], method))
    elif name == "single-step":
        run = runs_of(name)[0]
        for method in run.methods:
            cells.append(_cell(NAMES[method], run.tasks[0], _find(results[run.name], run.tasks[0], method),
                               values.SINGLE_STEP[method], run.tasks[0], method))
    elif name == "data-mix":
        for run, x in zip(runs_of(name), MIXES):
            for method in run.methods:
                cells.append(_cell(f"{x}%:{100 - x}%", NAMES[method], _find(results[run.name], run.tasks[0], method),
                                   values.DATA_MIX.get(x, {}).get(method), run.tasks[0], method, run.mix))
    elif name == "open-llm":
        run = runs_of(name)[0]
        for method in run.methods:
            cells.append(_cell(run.tasks[0], NAMES[method], _find(results[run.name], run.tasks[0], method),
                               values.OPEN_LLM[method], run.tasks[0], method))
    else:
        raise ValueError(f"no table {name!r}")
    notes = ()
    if name == "roco":
        notes = (f"(alpha = {PAPER_ALPHA:g}): ReAd with the paper's rule (a proposal passes when its advantage score "
                 f"is >= {PAPER_ALPHA:g}; Section 3.3) in place of each critic's calibrated thresholds (critics.md); "
                 "the paper's values beside it are its ReAd rows, made with that rule.",)
    if name == "data-mix":
        notes = ("Rows: LLM-policy % : expert %. The paper reports three mixes; its rows printed \"0%:100%\" are "
                 "shown here at 100%:0% (all LLM data): they equal its Table 2 multi-step rows and main-table Y3_G3 "
                 "cells, whose critic was trained on LLM data only, and its text says added optimal data did not help "
                 "(readjax/paper/values.py has the full argument).",)
    return compare_cells(Table(name, cells, notes=notes))


def tokens_table(sources: dict[str, list[list[dict]]], data_tokens: dict[str, Optional[int]],
                 paper: dict[str, dict[str, tuple]]) -> Table:
    """Tables 8 and 9: millions of tokens (prompt + completion) per method over a benchmark's whole
    evaluation (the per-episode mean x the episodes counted), and for the critics' data (ReAd rows).
    `sources`: per benchmark, its summary rows once per critic (K views: a ReAd method's planning
    tokens are the mean over them; a method without a critic has the same rows in each)."""
    cells = []
    for bench, views in sources.items():
        for method, (paper_plan, paper_data) in paper[bench].items():
            per_view = [[r for r in view if r["method"] == method and r["sr"] is not None] for view in views]
            mine = per_view[0] if per_view else []
            plan = float(np.mean([sum(((r["prompt_tokens"] or 0) + (r["completion_tokens"] or 0)) * r["seeds"]
                                      for r in rows) for rows in per_view])) / 1e6 if mine else 0.0
            data = data_tokens.get(bench) / 1e6 if method.startswith("read") and data_tokens.get(bench) else None
            ours = {"planning": (plan, None) if mine else (None, None), "critic data": (data, None),
                    "total": (plan + (data or 0.0), None) if mine else (None, None)}
            ref = {"planning": (paper_plan, None), "total": (paper_plan + (paper_data or 0), None)}
            if paper_data is not None:
                ref["critic data"] = (paper_data, None)
            cells.append(Cell(bench, NAMES[method], ours, ref, seeds=min((r["seeds"] for r in mine), default=0),
                              llm=mine[0]["llm"] if mine else "", simulated=any(r["simulated"] for r in mine)))
    return Table("tokens", cells, metrics=("planning", "critic data", "total"), unit=" (M)",
                 notes=(f"Tokens = prompt + completion tokens, {token_counter_text(sources)}; the paper's are "
                        "GPT-4-Turbo's over its whole evaluation (10 seeds per cell)."
                        + (" A ReAd method's planning tokens: the mean over its critics' evaluations."
                           if any(len(v) > 1 for v in sources.values()) else ""),))


def token_counter_text(sources: dict[str, list[list[dict]]]) -> str:
    """Who counted the tokens of these summary rows: the counter each names (summary.json's
    llm_settings "token_counter": a backend that reports none), else the backend."""
    counters = sorted({r.get("token_counter") or "the backend's own count" for views in sources.values()
                       for view in views for r in view})
    return "counted by " + (" and by ".join(counters) if counters else "the backend")


def critics_markdown(dirs: list[Path]) -> str:
    """critics.md: each critic a table used — its data (source, episodes, samples, LLM tokens), fit
    (held-out R^2 of the joint head and the worst head, the ranking check's accuracy on the gate states
    and the policy its rollouts followed with whose states the gate read (an LLM-policy critic's
    own logged states where its run collected them), the quality gate,
    the selected training step), threshold (calibrated alpha and its seeds, the expert's and other
    legal actions' score percentiles; ReAd-S's alpha per agent) and cost (wall seconds, device).
    Critic i of a `--seeds K` run (DIR/seed_i) takes its data from its run's config.json."""
    lines = ["| critic | data | samples | data tokens | joint R^2 | min R^2 (heads <= gate) | ranking accuracy [95%] | checked under "
             "| gate | best step | alpha (calibration seeds) | expert p10 / p50 | other p10 / p50 / p90 | ReAd-S alphas "
             "| wall s | device |", "|---" * 16 + "|"]
    for d in dirs:
        d = Path(d)
        m = json.loads((d / "metrics.json").read_text())
        member = not (d / "config.json").exists()        # critic i of a --seeds K run: its run's config
        cfg = json.loads(((d.parent if member else d) / "config.json").read_text())
        meta = json.loads((d / "critic.json").read_text())
        cal = meta.get("calibration") or {}
        pe, po = (cal.get("percentiles") or {}).get("expert", {}), (cal.get("percentiles") or {}).get("other", {})
        data = cfg.get("mix") or meta.get("behavior")
        r2 = (m.get("r2") or [None])[-1]
        local = ((cal.get("local") or {}).get("agents") or {})
        local_text = ", ".join(f"{who} {_fmt(c.get('alpha'), 'g')}" for who, c in local.items()) or "-"
        q = meta.get("quality") or {}
        gate = "-" if not q else ("passed" if q.get("passed") else "**FAILED**")
        seeds = cal.get("seeds")
        lines.append(" | ".join([
            f"| {d.parent.parent.name + '/' if member else ''}{d.parent.name}/{d.name}", str(data), str(m.get("dataset_steps")), str(m.get("data_tokens", "-")),
            _fmt(r2), f"{_fmt(q.get('min_r2'))} ({q.get('heads_below', '-')})", _rank_text(q),
            _checked_under(q, m), gate,
            str(m.get("best_step", "-")),
            f"{_fmt(cal.get('alpha'), 'g')} ({seeds[0]}-{seeds[-1]})" if seeds else _fmt(cal.get("alpha"), "g"),
            f"{_fmt(pe.get('p10'))} / {_fmt(pe.get('p50'))}",
            f"{_fmt(po.get('p10'))} / {_fmt(po.get('p50'))} / {_fmt(po.get('p90'))}", local_text,
            _fmt(m.get("wall_seconds"), ".0f"), f"{m.get('device')} |"]))
    return "\n".join(lines) + "\n"


def _checked_under(q: dict, m: dict) -> str:
    """The policy of the ranking check's rollouts and whose states the gate read."""
    policy = str(q.get("check_policy") or m.get("agreement_policy") or "-")
    states = q.get("gate_states")
    if not states:
        return policy
    return policy + (", the LLM's logged states" if states.startswith("the LLM") else ", the data policy's states")


def _rank_text(q: dict) -> str:
    ci = q.get("rank_accuracy_ci")
    return _fmt(q.get("rank_accuracy")) + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")


def _fmt(x, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)

"""Selection by the ranking check against selection by held-out MSE, from finished train_critic runs.

Every run under ROOT (a folder holding metrics.json and critic.json, e.g. each OUT/TASK of
`train_critic --task '*' --out ROOT`) carries, in metrics.json's "selection_comparison", the
ranking accuracy of its ranking-selected, MSE-selected and final params on the ranking check's
*comparison* states (used neither for training, selection nor the gate), and exact McNemar p's on
the same pairs. This prints one markdown row per run (the accuracies, the kept steps, McNemar's
ranking vs MSE, Holm-adjusted across the runs), the pooled McNemar over every run's pairs (the
discordant counts added: runs are independent), the gate's verdict, and the run's seconds.

    python benchmarks/critic_selection.py --root ROOT
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from readjax import stats
from readjax.config import arg, guard, parse
from readjax.errors import UserError


@dataclasses.dataclass(frozen=True)
class Config:
    """Ranking- against MSE-selection, and the gate, of every finished train_critic run under a folder."""

    root: str = arg(help="a folder of finished train_critic runs (metrics.json + critic.json), e.g. train_critic --task '*' --out ROOT")


def runs(root: Path) -> list[tuple[str, dict, dict]]:
    """(name, metrics, quality) of every finished run under `root`, in path order."""
    out = []
    for m in sorted(root.rglob("metrics.json")):
        if "checkpoints" in m.parts:
            continue
        metrics = json.loads(m.read_text())
        critic = m.parent / "critic.json"
        q = json.loads(critic.read_text()).get("quality", {}) if critic.exists() else {}
        out.append((str(m.parent.relative_to(root)) or ".", metrics, q))
    return out


def fmt(x, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(rows: list[tuple[str, dict, dict]]) -> str:
    have = [(n, m, q) for n, m, q in rows if m.get("selection_comparison")]
    ps = [m["selection_comparison"].get("mcnemar_mse_vs_ranking", 1.0) for _, m, _ in have]
    lines = ["| run | pairs | ranking-selected | MSE-selected | final | steps kept (ranking / MSE / last) | McNemar p "
             "| Holm p | gate (rank acc [95%]) | passed | seconds (data / ranking / train / all) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (name, m, q), p, hp in zip(have, ps, stats.holm(ps)):
        c = m["selection_comparison"]
        steps = m.get("best_steps", {})
        ci = q.get("rank_accuracy_ci") or [None, None]
        lines.append(
            f"| {name} | {c['ranking']['rank_pairs']} | {fmt(c['ranking']['rank_accuracy'])} | "
            f"{fmt(c['mse']['rank_accuracy'])} | {fmt(c['final']['rank_accuracy'])} | {steps.get('ranking')} / "
            f"{steps.get('mse')} / {m.get('train_steps')} | {p:.3g} | {hp:.3g} | {fmt(q.get('rank_accuracy'))} "
            f"[{fmt(ci[0])}, {fmt(ci[1])}] | {q.get('passed')} | {fmt(m.get('data_seconds'), 0)} / "
            f"{fmt(m.get('ranking_seconds'), 0)} / {fmt(m.get('train_seconds'), 0)} / {fmt(m.get('wall_seconds'), 0)} |")
    return "\n".join(lines)


def pooled(rows: list[tuple[str, dict, dict]]) -> str:
    """The pooled exact McNemar of ranking- vs MSE-selection over every run's comparison pairs,
    from each run's discordant counts (`discordant_mse_vs_ranking`)."""
    better = worse = 0
    for _, m, _ in rows:
        d = (m.get("selection_comparison") or {}).get("discordant_mse_vs_ranking")    # [MSE only, ranking only]
        if d:
            better, worse = better + d[1], worse + d[0]
    if better + worse == 0:
        return "pooled McNemar: no discordant pairs"
    p = stats.mcnemar_p([1] * better + [0] * worse, [0] * better + [1] * worse)
    return (f"pooled over {len(rows)} runs: ranking-selected right where MSE-selected wrong on {better} pairs, "
            f"the reverse on {worse}; exact McNemar p = {p:.3g}")


def main(argv=None) -> list:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    if not Path(cfg.root).is_dir():
        raise UserError(f"--root {cfg.root}: no such folder")
    found = runs(Path(cfg.root))
    print(table(found))
    print()
    print(pooled(found))
    print(f"gate: {sum(1 for _, _, q in found if q.get('passed'))} of {len(found)} runs pass")
    return found


if __name__ == "__main__":
    guard(main)

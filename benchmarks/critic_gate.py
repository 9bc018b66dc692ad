"""The quality gate of every critic under a folder (e.g. `train_critic --task '*' --out ROOT`): one
markdown row per critic with its data, selected step, worst head's held-out R^2, sign agreement,
gate verdict, wall time and device, read from each critic's critic.json and metrics.json.

    python benchmarks/critic_gate.py --root ROOT [--json FILE]

Reads files only (no jax): run it where the critics were trained or on a copy of their folders.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

from readjax.config import arg, guard, parse


@dataclasses.dataclass(frozen=True)
class Config:
    """The quality gate of every critic under a folder, as one table."""

    root: str = arg(help="a folder holding critic folders (critic.json + metrics.json), e.g. train_critic --task '*' --out ROOT")
    json: Optional[str] = arg(None, help="also write the rows as JSON here")


def rows(root: Path) -> list[dict]:
    """One dict per critic folder under `root` (critic.json and metrics.json), sorted by task."""
    out = []
    for meta_file in sorted(root.rglob("critic.json")):
        d = meta_file.parent
        if not (d / "metrics.json").exists():
            continue
        meta, m = json.loads(meta_file.read_text()), json.loads((d / "metrics.json").read_text())
        q = meta.get("quality") or {}
        curve = m.get("heldout_curve") or []
        out.append({"task": meta["task"], "dir": str(d.relative_to(root)), "behavior": meta.get("behavior"),
                    "samples": m.get("dataset_steps"), "episodes": m.get("dataset_episodes"),
                    "train_steps": m.get("train_steps"), "best_step": m.get("best_step"),
                    "r2": m.get("r2"), "min_r2": q.get("min_r2"), "heads_below": q.get("heads_below"),
                    "last_chunk_r2_min": curve[-1]["r2_min"] if curve else None,
                    "sign_agreement": m.get("sign_agreement"), "pairs_with_sign": m.get("pairs_with_sign"),
                    "sign_agreement_legal": m.get("sign_agreement_legal"),
                    "legal_pairs_with_sign": m.get("legal_pairs_with_sign"), "legal_pairs": m.get("legal_pairs"),
                    "pairs": m.get("pairs"), "rollouts": m.get("rollouts"), "passed": q.get("passed"),
                    "failures": q.get("failures"), "wall_seconds": m.get("wall_seconds"),
                    "train_seconds": m.get("train_seconds"), "device": m.get("device")})
    return out


def _f(x, spec=".3f") -> str:
    return "-" if x is None else format(x, spec)


def markdown(found: list[dict]) -> str:
    lines = ["| task | data | samples (episodes) | best step / steps | min R^2 over heads (heads <= 0) | worst head "
             "at the last chunk | sign agreement (signed pairs, rollouts) | on legal actions (resolved of found) | gate "
             "| wall s (training) | device |",
             "|---" * 11 + "|"]
    for r in found:
        lines.append(
            f"| {r['task']} | {r['behavior']} | {r['samples']} ({r['episodes']}) | {r['best_step']} / {r['train_steps']} "
            f"| {_f(r['min_r2'])} ({r['heads_below']}) | {_f(r['last_chunk_r2_min'])} "
            f"| {_f(r['sign_agreement'])} ({r['pairs_with_sign']} of {r['pairs']}, x{r['rollouts']}) "
            f"| {_f(r['sign_agreement_legal'])} ({r['legal_pairs_with_sign']} of {r['legal_pairs']}) "
            f"| {'passed' if r['passed'] else 'FAILED'} | {_f(r['wall_seconds'], '.0f')} ({_f(r['train_seconds'], '.0f')}) "
            f"| {r['device']} |")
    passed = sum(bool(r["passed"]) for r in found)
    return "\n".join(lines) + f"\n\n{passed} of {len(found)} critics pass the gate.\n"


def main(argv=None) -> list[dict]:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    found = rows(Path(cfg.root))
    print(markdown(found))
    if cfg.json:
        Path(cfg.json).write_text(json.dumps(found, indent=1))
    return found


if __name__ == "__main__":
    guard(main)

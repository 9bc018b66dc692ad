"""A critic's quality gate, on what ReAd asks of a critic: does it order the planner's candidate
actions as Monte-Carlo rollouts do (the ranking check, readjax.critic.ranking, on its *gate*
states: pairwise accuracy at least RANK_ACCURACY and the lower end of its 95% bootstrap interval
above RANK_LOW, chance being 0.5; an LLM-policy critic's gate states are the LLM's logged states
where the run collected them, `gate_states` says which), and does it fit the returns (R^2 above `gate_r2` on every
head, on the half of the held-out episodes that selection never read)? Both are measured on data
used neither for training nor for selection; the thresholds were fixed before any critic was
measured against them (docs/critic.md). The advantage-sign check against WAIT
(readjax.critic.agreement) is recorded beside them, a diagnostic that no longer gates.

The record goes into critic.json under "quality"; a failed gate is a WARNING from train_critic,
evaluate (summary.md too) and reproduce (critics.md and the table's header), and the commands
still run: a critic that fails is named, not hidden.

Host-side, no jax.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from readjax import jsonio

RANK_ACCURACY = 0.7     # the gate's least pairwise ordering accuracy on the gate states
RANK_LOW = 0.5          # ... and the least lower end of its 95% interval (better than chance)


def record(metrics: dict, gate_r2: float, gate_sign_agreement: float) -> dict:
    """The "quality" record of a critic's metrics (gate-half `r2` per head, "ranking", the sign
    check's `sign_agreement` and `sign_agreement_legal` as diagnostics: `gate_sign_agreement` is
    reported beside them, not gated on)."""
    r2 = metrics.get("r2") or []
    min_r2 = float(np.min(r2)) if len(r2) else None
    rank = metrics.get("ranking") or {}
    acc, ci = rank.get("rank_accuracy"), rank.get("rank_accuracy_ci")
    failures = []
    if min_r2 is None or not min_r2 > gate_r2:
        failures.append(f"held-out R^2 {_text(min_r2)} on its worst head (needs > {gate_r2:g} on every head)")
    if acc is None or not acc >= RANK_ACCURACY:
        failures.append(f"ranking accuracy {_text(acc)} on {rank.get('rank_pairs', 0)} candidate pairs "
                        f"(needs >= {RANK_ACCURACY:g})")
    elif ci is None or not ci[0] > RANK_LOW:
        failures.append(f"ranking accuracy's 95% interval from {_text(ci[0] if ci else None)} (needs > {RANK_LOW:g})")
    return {"min_r2": min_r2, "heads_below": int(np.sum(np.asarray(r2) <= gate_r2)) if len(r2) else None,
            "rank_accuracy": acc, "rank_accuracy_ci": ci, "rank_pairs": rank.get("rank_pairs"),
            "rank_accuracy_joint": rank.get("rank_accuracy_joint"),
            "rank_accuracy_sequential": rank.get("rank_accuracy_sequential"),
            "sign_agreement": metrics.get("sign_agreement"), "sign_agreement_legal": metrics.get("sign_agreement_legal"),
            "legal_pairs_with_sign": metrics.get("legal_pairs_with_sign"),
            "thresholds": {"r2": gate_r2, "rank_accuracy": RANK_ACCURACY, "rank_low": RANK_LOW,
                           "sign_agreement (diagnostic)": gate_sign_agreement},
            "best_step": metrics.get("best_step"), "selected_by": metrics.get("selected_by"),
            "check_policy": metrics.get("agreement_policy"), "gate_states": rank.get("gate_states"),
            "passed": not failures, "failures": failures}


def _text(x: Optional[float]) -> str:
    return "unmeasured" if x is None else f"{x:.3f}"


def failure(q: Optional[dict]) -> Optional[str]:
    """Why a critic with quality record `q` fails its gate (no record: trained before the gate), or
    None when it passes."""
    if q is None:
        return "no quality record (trained before the gate)"
    if "rank_accuracy" not in q:
        return "gated before the ranking check"
    return None if q.get("passed") else "; ".join(q["failures"])


def warning(task: str, where: str, q: Optional[dict]) -> Optional[str]:
    """One WARNING line for a critic that failed its gate (or has no record, or one made before the
    ranking check), else None."""
    head = f"WARNING: the critic of {task} ({where})"
    if q is None:
        return f"{head} has no quality record (trained before the gate)"
    if "rank_accuracy" not in q:
        return (f"{head} was gated before the ranking check (retrain it: train_critic selects and gates on "
                f"the ranking check now)")
    if q.get("passed"):
        return None
    return f"{head} fails its quality gate: {failure(q)}"


def store(directory, q: dict) -> Path:
    """critic.json with "quality" set (every other key kept), replaced atomically."""
    path = Path(directory).absolute() / "critic.json"
    meta = json.loads(path.read_text())
    meta["quality"] = q
    jsonio.save_json(path, meta)
    return path

"""A critic's quality gate: does it fit the returns (held-out R^2 above `gate_r2` on every head)
and rank actions as Monte-Carlo rollouts do (advantage-sign agreement of at least
`gate_sign_agreement`, both on uniform random joint actions and on legal ones:
readjax.critic.agreement)? The thresholds are the task profile's (0 and 0.8 unless a profile says
otherwise). The record goes into critic.json under "quality"; a failed gate is a WARNING from
train_critic, evaluate (summary.md too) and reproduce (critics.md and the table's header), and the
commands still run: a critic that fails is named, not hidden.

Host-side, no jax.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from readjax import jsonio


def record(metrics: dict, gate_r2: float, gate_sign_agreement: float) -> dict:
    """The "quality" record of a critic's metrics (held-out `r2` per head, `sign_agreement`,
    `sign_agreement_legal`)."""
    r2 = metrics.get("r2") or []
    min_r2 = float(np.min(r2)) if len(r2) else None
    sign = metrics.get("sign_agreement")
    failures = []
    if min_r2 is None or not min_r2 > gate_r2:
        failures.append(f"held-out R^2 {_text(min_r2)} on its worst head (needs > {gate_r2:g} on every head)")
    if sign is None or not sign >= gate_sign_agreement:
        failures.append(f"advantage-sign agreement {_text(sign)} (needs >= {gate_sign_agreement:g})")
    legal = metrics.get("sign_agreement_legal")
    if legal is None or not legal >= gate_sign_agreement:
        failures.append(f"advantage-sign agreement on legal joint actions {_text(legal)} "
                        f"(needs >= {gate_sign_agreement:g})")
    return {"min_r2": min_r2, "heads_below": int(np.sum(np.asarray(r2) <= gate_r2)) if len(r2) else None,
            "sign_agreement": sign, "sign_agreement_legal": legal,
            "legal_pairs_with_sign": metrics.get("legal_pairs_with_sign"), "thresholds": {"r2": gate_r2, "sign_agreement": gate_sign_agreement},
            "best_step": metrics.get("best_step"), "passed": not failures, "failures": failures}


def _text(x: Optional[float]) -> str:
    return "unmeasured" if x is None else f"{x:.3f}"


def failure(q: Optional[dict]) -> Optional[str]:
    """Why a critic with quality record `q` fails its gate (no record: trained before the gate), or
    None when it passes."""
    if q is None:
        return "no quality record (trained before the gate)"
    return None if q.get("passed") else "; ".join(q["failures"])


def warning(task: str, where: str, q: Optional[dict]) -> Optional[str]:
    """One WARNING line for a critic that failed its gate (or has no record, or one made before the
    sign check's legal-action part), else None."""
    head = f"WARNING: the critic of {task} ({where})"
    if q is None:
        return f"{head} has no quality record (trained before the gate)"
    old, again = "sign_agreement_legal" not in q, "train_critic with the same --out checks it again"
    if q.get("passed"):
        return f"{head} was gated before the sign check's legal-action part ({again})" if old else None
    note = f" (gated before the sign check's legal-action part: {again})" if old else ""
    return f"{head} fails its quality gate: {failure(q)}{note}"


def store(directory, q: dict) -> Path:
    """critic.json with "quality" set (every other key kept), replaced atomically."""
    path = Path(directory).absolute() / "critic.json"
    meta = json.loads(path.read_text())
    meta["quality"] = q
    jsonio.save_json(path, meta)
    return path

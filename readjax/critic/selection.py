"""Model selection for critic training: after every chunk the held-out split is measured, and the
parameters of the chunk with the lowest held-out MSE (the mean over heads) are kept; a held-out
split of more than ROWS rows is measured on a fixed uniform sample of ROWS of them (the final
metrics use the whole split). With a long
schedule on a small dataset the last step has overfit (sort/sort2's ~3k samples at 9e5 steps:
held-out R^2 below 0 on 7 of 8 heads); the selected step has not.

Selection reads the held-out split, so the held-out R^2 reported for the selected step is that of
the split it was chosen on (optimistic by the selection); the advantage-sign check of the quality
gate (readjax.critic.quality) draws fresh Monte-Carlo rollouts and is independent of it.

A stopped run resumes its selection: the best parameters so far and the held-out curve are saved
beside every training checkpoint (OUT/best_params, OUT/selection.json) and read back on resume.
Host-side; one tracker serves one run or the stacked runs of several seeds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from readjax import jsonio, sharding
from readjax.critic import checkpoint

PARAMS, RECORD = "best_params", "selection.json"
ROWS = 32_768      # held-out rows measured after each chunk (a fixed uniform sample of larger splits)


def score(heldout: dict) -> float:
    """The selection criterion of held-out metrics (`train.make_evaluate`): mean MSE over heads."""
    return float(np.mean(heldout["mse"]))


class Selection:
    """The best step so far of each of `n` seeds, its params (host arrays) and the held-out curve."""

    def __init__(self, n: int):
        self.best_step = [None] * n
        self.best_score = [float("inf")] * n
        self.params = [None] * n
        self.curve = [[] for _ in range(n)]    # per seed: {"step", "mse", "r2_min"} after each chunk

    def update(self, step: int, params: Callable[[int], Any], heldout: list[dict]) -> None:
        """Record one chunk's held-out metrics of every seed; keep the params (`params(i)`: seed i's,
        on the host; called only for a seed that improved) of those that improve the best."""
        for i, m in enumerate(heldout):
            s = score(m)
            self.curve[i].append({"step": int(step), "mse": s, "r2_min": float(np.min(m["r2"]))})
            if s < self.best_score[i]:
                self.best_step[i], self.best_score[i], self.params[i] = int(step), s, params(i)

    def since_best(self, i: int) -> int:
        """Chunks measured after seed i's best one (0 before any)."""
        return sum(1 for c in self.curve[i] if self.best_step[i] is not None and c["step"] > self.best_step[i])

    def stalled(self, patience: int) -> bool:
        """Whether every seed's held-out MSE has gone `patience` chunks without improving."""
        return all(self.since_best(i) >= patience for i in range(len(self.curve)))

    def chosen(self, i: int, last):
        """Seed i's selected params (the last ones when no chunk was measured)."""
        return last if self.params[i] is None else self.params[i]

    def save(self, out: Path, stacked: bool) -> None:
        """OUT/best_params (one pytree; stacked on a leading seed axis when `stacked`) and selection.json."""
        if any(p is None for p in self.params):
            return
        tree = jax.tree.map(lambda *x: np.stack(x), *self.params) if stacked else self.params[0]
        checkpoint.save_params(Path(out) / PARAMS, tree)     # collective: every process joins, process 0 writes
        if sharding.is_main():
            jsonio.save_json(Path(out) / RECORD, {"best_step": self.best_step, "best_score": self.best_score,
                                                  "curve": self.curve})

    @classmethod
    def resume(cls, out: Path, n: int, template, stacked: bool, step: int) -> "Selection":
        """The selection saved with the checkpoint of `step` in `out` (a fresh one when there is none
        or it is of another step: `template`, the state's params, gives the shapes)."""
        sel = cls(n)
        record = Path(out) / RECORD
        if step == 0 or not record.exists() or not (Path(out) / PARAMS).exists():
            return sel
        saved = json.loads(record.read_text())
        if len(saved["best_step"]) != n or not saved["curve"][0] or saved["curve"][0][-1]["step"] != step:
            return sel
        tree = checkpoint.load_params(Path(out) / PARAMS, jax.device_get(template))
        sel.best_step, sel.best_score, sel.curve = saved["best_step"], saved["best_score"], saved["curve"]
        sel.params = [jax.tree.map(lambda x: np.asarray(x)[i], tree) for i in range(n)] if stacked else [tree]
        return sel

    def metrics(self, i: int) -> dict:
        """Seed i's numbers for metrics.json: best_step and the held-out curve."""
        return {"best_step": self.best_step[i], "heldout_curve": self.curve[i]}

"""Model selection for critic training: after every chunk the chunk's params are measured and the
best chunk's are kept, by two criteria side by side:

- "ranking" (the kept critic's, when a ranking set is given): the pairwise ordering accuracy of
  the planner-like candidate actions of the ranking check's *selection* states
  (readjax.critic.ranking), what ReAd asks of a critic; ties broken by the lower held-out MSE;
- "mse": the lowest held-out MSE of the returns (the mean over heads), on the selection half of the
  held-out episodes (a held-out split of more than ROWS rows is measured on a fixed uniform sample of
  ROWS of them). Kept without a ranking set, and beside it for the comparison of the two.

The gate (readjax.critic.quality) reads neither: its R^2 is measured on the other half of the
held-out episodes and its ranking accuracy on the ranking check's *gate* states.

A stopped run resumes its selection: the record (best steps, scores, curve) and the best params of
each criterion are saved *in* every training checkpoint, as items of the same orbax step
(readjax.critic.checkpoint), so a run killed between two writes cannot resume a checkpoint without
its selection. A checkpoint made before that (its selection in OUT/selection.json and
OUT/best_params beside it) is read when the two agree on the step; when they do not, the selection
starts afresh with a WARNING naming what was lost. Host-side; one tracker serves one run or the
stacked runs of several seeds.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from readjax.critic import checkpoint
from readjax.critic.dataset import Dataset

LEGACY_PARAMS, LEGACY_RECORD = "best_params", "selection.json"   # beside the checkpoints, before they held it
ROWS = 32_768      # held-out rows measured after each chunk (a fixed uniform sample of larger splits)
CRITERIA = ("ranking", "mse")


def halves(test: Dataset, seed: int) -> tuple[Dataset, Dataset]:
    """(selection half, gate half) of the held-out episodes: the first measured after every chunk,
    the second only for the kept params' reported R^2. A split of one episode serves both."""
    if len(np.unique(test.episode)) < 2:
        return test, test
    gate, select = test.split(0.5, seed=seed + 1)
    return select, gate


def split_sizes(select: Dataset, gate: Dataset, test: Dataset) -> dict:
    """metrics.json's record of the held-out halves."""
    return {"selection_size": len(select), "gate_size": len(gate), "gate_split_shared": select is test}


def measured(heldout: Callable[[Any], dict], ranking: Callable[[Any], dict] | None) -> Callable[[Any], dict]:
    """fn(params) -> the held-out numbers, with the ranking ones when `ranking` is given."""
    if ranking is None:
        return heldout
    return lambda params: {**heldout(params), **ranking(params)}


def score(heldout: dict, criterion: str) -> tuple[float, float]:
    """The sort key (lower is better) of one chunk's measurement by `criterion`: (-ranking
    accuracy, held-out MSE) for "ranking" (a chunk without resolved pairs counts as accuracy 0),
    (held-out MSE, 0) for "mse"."""
    mse = float(np.mean(heldout["mse"]))
    if criterion == "mse":
        return mse, 0.0
    acc = heldout.get("rank_accuracy")
    return -(acc if acc is not None else 0.0), mse


class Selection:
    """The best step so far of each of `n` seeds by each criterion, their params (host arrays) and
    the held-out curve. `kept` is the criterion whose params the run returns ("ranking" when the
    measurements carry a ranking accuracy, else "mse")."""

    def __init__(self, n: int, kept: str = "mse"):
        if kept not in CRITERIA:
            raise ValueError(f"selection criterion must be one of {CRITERIA}, got {kept!r}")
        self.kept = kept
        self.criteria = (kept,) if kept == "mse" else CRITERIA
        self.best_step = {c: [None] * n for c in self.criteria}
        self.best_score = {c: [None] * n for c in self.criteria}
        self.params = {c: [None] * n for c in self.criteria}
        self.curve = [[] for _ in range(n)]    # per seed: {"step", "mse", "r2_min"[, "rank_accuracy"]} per chunk
        self.warning = None                    # set when a resumed run's selection was lost

    def update(self, step: int, params: Callable[[int], Any], heldout: list[dict]) -> None:
        """Record one chunk's measurements of every seed; keep the params (`params(i)`: seed i's, on
        the host; called once per seed that improved on some criterion) of those that improve."""
        for i, m in enumerate(heldout):
            point = {"step": int(step), "mse": float(np.mean(m["mse"])), "r2_min": float(np.min(m["r2"]))}
            if "rank_accuracy" in m:
                point["rank_accuracy"] = m["rank_accuracy"]
            self.curve[i].append(point)
            host = None
            for c in self.criteria:
                s = list(score(m, c))
                if self.best_score[c][i] is None or s < self.best_score[c][i]:
                    host = params(i) if host is None else host
                    self.best_step[c][i], self.best_score[c][i], self.params[c][i] = int(step), s, host

    def since_best(self, i: int) -> int:
        """Chunks measured after seed i's best one by the kept criterion (0 before any)."""
        best = self.best_step[self.kept][i]
        return sum(1 for c in self.curve[i] if best is not None and c["step"] > best)

    def stalled(self, patience: int) -> bool:
        """Whether every seed has gone `patience` chunks without improving on the kept criterion."""
        return all(self.since_best(i) >= patience for i in range(len(self.curve)))

    def chosen(self, i: int, last, criterion: str | None = None):
        """Seed i's selected params by `criterion` (default: the kept one; the last params when no
        chunk was measured)."""
        p = self.params[criterion or self.kept][i]
        return last if p is None else p

    def ready(self) -> bool:
        return all(p is not None for c in self.criteria for p in self.params[c])

    def record(self) -> dict:
        """What a checkpoint stores of the selection besides the params (JSON)."""
        return {"kept": self.kept, "best_step": self.best_step, "best_score": self.best_score, "curve": self.curve}

    def tree(self, stacked: bool) -> dict:
        """The best params of every criterion as one pytree, {criterion: params}; each stacked on a
        leading seed axis when `stacked`."""
        def one(ps):
            return jax.tree.map(lambda *x: np.stack(x), *ps) if stacked else ps[0]
        return {c: one(self.params[c]) for c in self.criteria}

    def restore(self, record: dict, tree: dict, stacked: bool) -> "Selection":
        """This tracker set from a saved `record` and `tree` (`record`, `tree`)."""
        n = len(self.curve)
        self.best_step, self.best_score, self.curve = record["best_step"], record["best_score"], record["curve"]
        self.params = {c: [jax.tree.map(lambda x: np.asarray(x)[i], tree[c]) for i in range(n)] if stacked
                       else [tree[c]] for c in self.criteria}
        return self

    def metrics(self, i: int) -> dict:
        """Seed i's numbers for metrics.json: best_step (the kept criterion's), each criterion's
        best step, and the held-out curve."""
        out = {"best_step": self.best_step[self.kept][i], "selected_by": self.kept,
               "best_steps": {c: self.best_step[c][i] for c in self.criteria}, "heldout_curve": self.curve[i]}
        return out if self.warning is None else dict(out, selection_warning=self.warning)

    @classmethod
    def resume(cls, ckpt, out: Path, n: int, kept: str, template, stacked: bool, step: int) -> "Selection":
        """The selection saved in the checkpoint of `step` (`ckpt`: the run's TrainCheckpoints); one
        of a checkpoint made before the checkpoints held it, from OUT's legacy files when their step
        is `step`; else a fresh one, with `warning` set when a trained step's selection is lost.
        `template`: the state's params (the shapes)."""
        sel = cls(n, kept)
        if step == 0:
            return sel
        saved = ckpt.restore_selection(step, {c: jax.device_get(template) for c in sel.criteria})
        if saved is not None and saved[0].get("kept") == kept and len(saved[0]["curve"]) == n:
            return sel.restore(*saved, stacked)
        legacy = cls._legacy(out, n, template, step)
        if legacy is not None and kept == "mse":
            return sel.restore(legacy[0], {"mse": legacy[1]}, stacked)
        what = "saved with another selection criterion" if saved is not None or legacy is not None else "not found"
        sel.warning = (f"WARNING: {out}: the model selection of the checkpoint at step {step} is {what}; the kept "
                       f"step is chosen among the steps after {step} only (train into a fresh --out to choose among all)")
        print(sel.warning, file=sys.stderr)
        return sel

    @staticmethod
    def _legacy(out: Path, n: int, template, step: int):
        """(record, params) of OUT/selection.json and OUT/best_params when they are of `step`, else None."""
        record, params = Path(out) / LEGACY_RECORD, Path(out) / LEGACY_PARAMS
        if not record.exists() or not params.exists():
            return None
        saved = json.loads(record.read_text())
        if len(saved["best_step"]) != n or not saved["curve"][0] or saved["curve"][0][-1]["step"] != step:
            return None
        tree = checkpoint.load_params(params, jax.device_get(template))
        return {"kept": "mse", "best_step": {"mse": saved["best_step"]},
                "best_score": {"mse": [[s, 0.0] for s in saved["best_score"]]}, "curve": saved["curve"]}, tree

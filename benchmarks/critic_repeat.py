"""Compare the runs benchmarks/critic_repeat.sh made: per setting (default, autotune0, deterministic), whether
its repeats' held-out curves, kept steps and parameters are equal bit for bit to its first run's,
the largest parameter difference, and each run's training seconds. With --labels: the collecting
run's ranking labels (made beside its collection, in $READJAX_CACHE) against the same label sets
made now, in turn, into an empty cache.

    python benchmarks/critic_repeat.py --out OUT --task TASK [--labels true] [--json FILE]"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional

from readjax.config import guard, lazy_import, parse

jax, np = lazy_import("jax"), lazy_import("numpy")


@dataclasses.dataclass
class Config:
    """Compare the repeated critic trainings of benchmarks/critic_repeat.sh."""
    out: str                            # the folder critic_repeat.sh wrote (collect/, SETTING-I/)
    task: str = "overcooked/cramped_room"   # the runs' task
    labels: bool = False                # also compare the collecting run's ranking labels with ones made in turn
    json: Optional[str] = None          # also write the comparison as JSON here


def run_record(d: Path, env) -> dict:
    from readjax.critic import score
    m = json.loads((d / "metrics.json").read_text())
    leaves = [np.asarray(x) for x in jax.tree.leaves(score.load(d, env).params)]
    return {"curve": m["heldout_curve"], "kept": m["best_step"], "train_seconds": m["train_seconds"],
            "rank_accuracy": m.get("rank_accuracy"), "leaves": leaves}


def compare(first: dict, other: dict) -> dict:
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(first["leaves"], other["leaves"]))
    return {"curve_equal": first["curve"] == other["curve"], "kept_equal": first["kept"] == other["kept"],
            "params_equal": diff == 0.0, "max_param_difference": diff}


def labels_in_turn(collected: Path, env) -> dict:
    """The collecting run's label sets against those made in turn into an empty cache: equal arrays?"""
    from readjax.critic import pipeline, ranking, training_run
    from readjax.critic.collect import CollectConfig
    from readjax.critic.config import TrainCriticConfig
    metrics = json.loads((collected / "metrics.json").read_text())
    fields = TrainCriticConfig.__dataclass_fields__
    cfg = TrainCriticConfig(**{k: tuple(v) if isinstance(v, list) else v
                               for k, v in json.loads((collected / "config.json").read_text()).items() if k in fields})
    p = env.profile       # the collection's config as train_critic builds it for an expert-data run
    coll = CollectConfig(*pipeline.rollout_policy(cfg, pipeline.behavior_name(cfg, env, None), None), cfg.random_start,
                         cfg.explore, cfg.gamma, p.refused_as_wait, p.explore_legal)
    os.environ["READJAX_CACHE"] = tempfile.mkdtemp()
    again, _ = training_run.ranking_sets(dataclasses.replace(cfg, progress=False), env, coll)
    out = {"beside_data": metrics.get("ranking_beside_data")}
    for split, meta in metrics["ranking"]["label_sets"].items():
        with np.load(meta["cache"]) as z:
            out[split] = all(np.array_equal(z[f], getattr(again[split], f)) for f in ranking.FIELDS)
    return out


def main(argv=None) -> int:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    import readjax.envs
    env, out, report = readjax.envs.make_task(cfg.task), Path(cfg.out), {"device": jax.devices()[0].device_kind}
    for setting in ("default", "autotune0", "deterministic"):
        runs = sorted((d for d in out.glob(f"{setting}-*") if d.is_dir() and d.name.rsplit("-", 1)[1].isdigit()),
                      key=lambda p: int(p.name.rsplit("-", 1)[1]))
        recs = [run_record(d, env) for d in runs if (d / "metrics.json").exists()]
        if not recs:
            continue
        report[setting] = {"runs": len(recs), "train_seconds": [r["train_seconds"] for r in recs],
                           "kept": [r["kept"] for r in recs], "rank_accuracy": [r["rank_accuracy"] for r in recs],
                           "against_first": [compare(recs[0], r) for r in recs[1:]]}
    if cfg.labels:
        report["labels_equal_in_turn"] = labels_in_turn(out / "collect", env)
    print(json.dumps(report, indent=1))
    if cfg.json:
        Path(cfg.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(guard(main))

"""The critic's scores of one tree, for comparing two trees bit for bit: the joint and local scores
and head values (cramped_room, random params), the sign check (tiny game), a ranking label set with
its predictions and measure, calibration's measures and state identities (sort/sort1).

  PYTHONPATH=OLD python benchmarks/critic_same_scores.py --dump old.pkl
  PYTHONPATH=NEW python benchmarks/critic_same_scores.py --dump new.pkl
  python benchmarks/critic_same_scores.py --old old.pkl --new new.pkl
"""

from __future__ import annotations

import dataclasses
import pickle
import sys
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from readjax.config import guard, parse

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


@dataclasses.dataclass(frozen=True)
class Config:
    """The critic's numbers of a tree, or two trees' compared."""
    dump: Optional[str] = None   # write this tree's numbers to this file
    old: Optional[str] = None    # with --new: compare two files written by --dump
    new: Optional[str] = None    # with --old: the other file


def dump(path):
    import readjax.envs
    from readjax.critic import agreement, collect, model, ranking, text_encoder
    from readjax.critic.score import Critic
    from readjax.planning import calibration
    from tiny_mdp import GAMMA, TinyGame
    print(readjax.__file__)
    out = {}
    env = readjax.envs.make("overcooked/cramped_room")
    table = text_encoder.action_table(env)
    F = int(env.features(env.reset(jax.random.key(0))).shape[0])
    rng = np.random.default_rng(0)
    state = env.reset(jax.random.key(0))
    cands = rng.integers(0, len(env.action_names(0)), (7, 2)).astype(np.int32)
    for s in (1, 2):
        for depth in (1, 2):
            p = model.init_params(env.n_agents, F, table.shape[-1], model.ModelConfig(hidden=32, depth=depth), seed=s)
            c = Critic(env, p, table, 0.8)
            out[("oc", s, depth)] = dict(
                joint=np.asarray(c.joint_advantages(state, cands)), one=c.joint_advantage(state, cands[0]),
                local0=np.asarray(c.local_advantages(state, [], cands[:, 0])),
                local1=np.asarray(c.local_advantages(state, [3], cands[:, 1])),
                local10=np.asarray(c.local_advantages(state, [2], cands[:, 0], order=(1, 0))),
                values=np.asarray(c.values(state, cands[0])))
    tiny = TinyGame()
    ttable = np.random.default_rng(0).normal(size=(2, 4, 8)).astype(np.float32)
    cfg = collect.CollectConfig(behavior="random", random_start=0.0, explore=0.0, gamma=GAMMA)
    for s in (1, 2):
        c = Critic(tiny, model.init_params(2, 3, 8, model.ModelConfig(hidden=16), seed=s), ttable, GAMMA)
        out[("sign", s)] = agreement.sign_agreement(c, cfg, jax.random.key(3), 16, 4, progress=False)
        p, legal = agreement.mc_pairs(c, cfg, jax.random.key(3), 16, 4, progress=False, legal=True)
        out[("pairs", s)] = (p.pred, legal.pred, p.mc, legal.mc)
    rcfg = ranking.RankingConfig(states=8, candidates=4, rollouts=4)
    ls = ranking.build(tiny, cfg, rcfg, jax.random.key(4), progress=False)
    out["ls"] = (ls.features, ls.actions, ls.returns, ls.head)
    pt = model.init_params(2, 3, 8, model.ModelConfig(hidden=16), seed=1)
    out["predict"] = ranking.make_predict(model.subset_masks(2), jnp.asarray(ttable), ls)(pt)
    out["measure"] = ranking.make_measure(model.subset_masks(2), jnp.asarray(ttable), ls, 0.01, interval=True)(pt)
    # calibration on sort/sort1
    senv = readjax.envs.make("sort/sort1")
    stable = text_encoder.action_table(senv)
    SF = int(senv.features(senv.reset(jax.random.key(0))).shape[0])
    sc = Critic(senv, model.init_params(senv.n_agents, SF, stable.shape[-1], model.ModelConfig(hidden=32), seed=3), stable, 0.8)
    m = calibration.measure(sc, [1000, 1001], max_candidates=64, progress=False, starts="reset_random")
    ml = calibration.measure_local(sc, [1000, 1001], progress=False, starts="reset_random")
    out["calib"] = (m, ml, calibration.start_ids(senv, range(5)), calibration.state_id(senv, senv.reset(jax.random.key(7))))
    out["calib_oc"] = (calibration.start_ids(env, range(3)), calibration.state_id(env, state))
    with open(path, "wb") as f:
        pickle.dump(out, f)


def same(a, b) -> str:
    if jax.tree.structure(a) != jax.tree.structure(b):
        return "other structure"
    diff = [np.abs(np.asarray(x, float) - np.asarray(y, float)).max() for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))
            if not np.array_equal(np.asarray(x), np.asarray(y))]
    return "identical" if not diff else f"{len(diff)} leaves differ, by at most {max(diff):.3g}"


def compare(old, new):
    o, n = (pickle.load(open(p, "rb")) for p in (old, new))
    for k in o:
        print(k, same(o[k], n[k]))


def main(argv=None):
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    if cfg.dump:
        dump(cfg.dump)
    if cfg.old and cfg.new:
        compare(cfg.old, cfg.new)


if __name__ == "__main__":
    guard(main)

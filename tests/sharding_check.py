"""Run by tests/test_sharding.py in a subprocess with 8 simulated CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=8 set before jax is imported): each computation
runs on one device (READJAX_DEVICES=1) and on all 8 (readjax.sharding), and the largest
differences are printed as one JSON line."""

import json
import os
import sys

import jax
import numpy as np

import readjax.envs
from readjax import compilation_cache, sharding
from readjax.critic import agreement, collect, model, seeds
from readjax.critic.score import Critic
from readjax.critic.train import TrainConfig, fit


def both(fn):
    os.environ["READJAX_DEVICES"] = "1"
    one = fn()
    assert sharding.mesh() is None
    os.environ["READJAX_DEVICES"] = ""
    assert sharding.size() == 8
    return one, fn()


def diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def main(out_dir: str) -> dict:
    assert len(jax.devices()) == 8, jax.devices()
    compilation_cache.enable()       # as the commands do
    env = readjax.envs.make("overcooked/cramped_room")
    coll = collect.CollectConfig(behavior="expert")
    # 24 episodes: 3 per device (the sign check below pads 6 states and 12 rollouts to 8 and 16).
    d1, d8 = both(lambda: collect.collect(env, jax.random.key(0), 24, coll, progress=False))
    fields = ("features", "actions", "reward", "done", "ret", "episode")
    r = {"dataset_rows": [len(d1), len(d8)], "dataset_diff": max(diff(getattr(d1, f), getattr(d8, f)) for f in fields),
         "meta_equal": d1.meta == d8.meta}

    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    mcfg, cfg = model.ModelConfig(hidden=32), TrainConfig(steps=30, chunk=15, batch=64)
    runs = iter(range(100))
    (p1, m1), (p8, m8) = both(lambda: fit(d1, table, mcfg, cfg, f"{out_dir}/fit{next(runs)}", progress=False))
    r.update(params_diff=diff(p1, p8), loss=[m1["final_loss"], m8["final_loss"]],
             r2_diff=diff(m1["r2"], m8["r2"]))
    # --seeds 8 on 8 devices: the seed axis split (a critic per device); --seeds 3: the batch rows.
    for k in (8, 3):
        (q1, n1), (q8, n8) = both(lambda: seeds.fit_seeds(d1, table, mcfg, cfg, list(range(k)),
                                                          f"{out_dir}/seeds{next(runs)}", progress=False))
        r[f"seeds{k}_params_diff"] = diff(q1, q8)
        r[f"seeds{k}_loss_diff"] = diff([m["final_loss"] for m in n1], [m["final_loss"] for m in n8])
    r["seeds3_vs_fit_params_diff"] = diff(q8[0], p8)

    # Scores: the same critic, its advantages of held-out states and the Monte-Carlo sign check.
    critic = Critic(env, p1, table, coll.gamma)
    states = jax.vmap(env.reset_random)(jax.random.split(jax.random.key(5), 16))
    acts = collect.random_joint_action(env, jax.random.key(6), (16,))
    score = jax.jit(jax.vmap(lambda s, a: critic.joint_advantages(s, a[None])[0]))
    (s1, a1), (s8, a8) = both(lambda: (agreement.sign_agreement(critic, coll, jax.random.key(7), 6, 2, progress=False),
                                       np.asarray(score(*sharding.shard_leading((states, acts))))))
    r.update(scores_diff=diff(a1, a8), agreement=[s1["sign_agreement"], s8["sign_agreement"]],
             agreement_pairs=[s1["pairs_with_sign"], s8["pairs_with_sign"]],
             agreement_mc_diff=abs(s1["mc_advantage_abs_mean"] - s8["mc_advantage_abs_mean"]))
    return r


if __name__ == "__main__":
    print("RESULT " + json.dumps(main(sys.argv[1])))

"""The advantage-sign check of one critic, split by what its random joint actions are: refused by
the task's rules (or all WAIT), whose Monte-Carlo advantage is exactly -(1 - gamma) / gamma * Q(s, w)
under common random numbers (the state stays as it is, the time advances, as after WAIT), and
legal ones. Prints the share of each, the agreement on each and the mean Monte-Carlo and critic
advantages; then the check's legal pairs (one legal, not all-WAIT joint action per state, the pairs
whose Monte-Carlo sign is resolved at 2 SE): agreement, the shares that Monte-Carlo and the critic
call positive, the two ways of disagreeing, means, medians and the correlation.

    python benchmarks/sign_check_breakdown.py --critic DIR [--states 256] [--rollouts 16] [--seed 7]

The pairs are `readjax.critic.agreement.mc_pairs`, those of the critic's sign check (eps-expert states and
rollouts, uniform random joint actions), from the key `--seed`, not the critic's own check key.
"""

from __future__ import annotations

import dataclasses

from readjax.config import arg, guard, parse


@dataclasses.dataclass(frozen=True)
class Config:
    """The sign check of one critic, split into rule-refused and legal joint actions."""

    critic: str = arg(help="a critic directory (train_critic --out)")
    states: int = arg(256, lo=1, help="held-out states, one random joint action each")
    rollouts: int = arg(16, lo=1, help="Monte-Carlo rollouts per state and branch")
    seed: int = arg(7, lo=0, help="the key of the states, actions and rollouts")
    eps: float = arg(0.2, lo=0.0, hi=1.0, help="the eps-expert behaviour of the states and rollouts")


def breakdown(cfg: Config) -> dict:
    import jax
    import numpy as np

    from readjax.critic import agreement, score
    from readjax.critic.collect import CollectConfig

    critic = score.load(cfg.critic)
    env, coll = critic.env, CollectConfig(behavior="eps-expert", eps=cfg.eps, gamma=critic.gamma)
    p, legal = agreement.mc_pairs(critic, coll, jax.random.key(cfg.seed), cfg.states, cfg.rollouts, progress=False,
                                  legal=True)
    ok = np.asarray(jax.vmap(env.verify)(p.states, p.actions)) == 0
    refused = ~ok.all(1) | (p.actions == env.wait_action).all(1)
    signed = np.abs(p.mc) > 0.01
    out = {"task": env.name, "pairs": cfg.states, "rollouts": cfg.rollouts,
           "refused_equal_wait": float(np.mean(np.isclose(p.q_a[refused], p.q_w[refused]))) if refused.any() else None}
    for name, part in (("refused", refused), ("legal", ~refused)):
        s = part & signed
        out[name] = {"pairs": int(part.sum()), "signed": int(s.sum()),
                     "agreement": float(np.mean(np.sign(p.pred[s]) == np.sign(p.mc[s]))) if s.any() else None,
                     "critic_positive": float(np.mean(p.pred[s] > 0)) if s.any() else None,
                     "mc_mean": float(p.mc[s].mean()) if s.any() else None,
                     "critic_mean": float(p.pred[s].mean()) if s.any() else None}
    out["agreement"] = float(np.mean(np.sign(p.pred[signed]) == np.sign(p.mc[signed]))) if signed.any() else None
    out["legal_check"] = legal_part(legal, agreement.resolved_signs(legal))
    return out


def legal_part(p, r) -> dict:
    """The figures of the legal pairs `p` over those whose sign is resolved (`r`)."""
    import numpy as np
    mc, pred = p.mc[r], p.pred[r]
    if not r.any():
        return {"found": int(p.found.sum()), "resolved": 0}
    return {"found": int(p.found.sum()), "resolved": int(r.sum()),
            "agreement": float(np.mean(np.sign(pred) == np.sign(mc))),
            "mc_positive": float(np.mean(mc > 0)), "critic_positive": float(np.mean(pred > 0)),
            "mc_above_critic_below": float(np.mean((mc > 0) & (pred < 0))),
            "mc_below_critic_above": float(np.mean((mc < 0) & (pred > 0))),
            "mc_mean": float(mc.mean()), "critic_mean": float(pred.mean()),
            "mc_median": float(np.median(mc)), "critic_median": float(np.median(pred)),
            "correlation": float(np.corrcoef(pred, mc)[0, 1]) if len(mc) > 1 and mc.std() > 0 else None}


def main(argv=None) -> dict:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    result = breakdown(cfg)
    print(f"{result['task']}: {result['pairs']} pairs x{result['rollouts']} rollouts, agreement {result['agreement']}")
    for name in ("refused", "legal"):
        print(f"  {name}: {result[name]}")
    print(f"  refused pairs whose two branches' returns are equal: {result['refused_equal_wait']}")
    print(f"  the check's legal pairs: {result['legal_check']}")
    return result


if __name__ == "__main__":
    guard(main)

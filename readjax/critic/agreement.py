"""Does the critic's advantage have the right sign? Checked against Monte-Carlo estimates.

For held-out states (reached by the behaviour policy from the same start distribution as the
training data, with fresh keys) and random candidate joint actions, the Monte-Carlo advantage
is Q(s, a) - Q(s, w) / gamma with each Q the mean discounted return of `rollouts` episodes that
take that action and then follow the behaviour policy, all run by the same episode engine as
collection. Pairs whose Monte-Carlo advantage is within `tol` of zero have no sign and are left
out (their share is reported). Both branches of a pair use the same rollout keys (common random
numbers), so the exploration noise of the behaviour policy cancels in the difference.

Uniform random joint actions are mostly refused by the DV-RoCoBench rules (sort1: all but 2 of 256),
and a refused action is WAIT with the time spent, so the random pairs alone check little more than
"refused below WAIT". The check therefore also draws, for the same states, one legal joint action
that is not all WAIT (`rollout.legal_joint_action`: what a planner executes) and reports the
agreement on those (`sign_agreement_legal`), counting only the pairs whose Monte-Carlo sign the
rollouts resolve (|advantage| above `tol` and above twice its standard error); the quality gate
needs both.

A pair whose action the task reports as changing nothing but the time (`env.step`'s
info["as_wait"]: refused by the rules, or all WAIT) has exactly WAIT's rollouts under common random
numbers (the same next state, reward and keys), so its returns are WAIT's and its rollouts are not
run: on DV-RoCoBench that is 99-100% of the random pairs. The rollouts that are run (WAIT's, then the
other pairs') go through one compiled program in chunks of one size.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from readjax.critic import score
from readjax.critic.collect import CollectConfig, behavior_policy, behavior_rollouts, reward_scale
from readjax.envs import base, rollout
from readjax.envs.base import Task
from readjax.envs.compiled import compiled
from readjax.envs.rollout import Starts, legal_joint_action, random_joint_action
from readjax.progress import bar as progress_bar


# The Monte-Carlo episodes' work queue (rollout.returns_runner): episodes stepped at once (MJX's
# throughput is saturated from batch 4,096 on a GPU: docs/benchmarks.md), and QUEUE_CAPACITY times
# that per compiled call (a step of the checks' progress bars).
GPU_SLOTS, CPU_SLOTS = 4096, 512
QUEUE_CAPACITY = 8


def slots() -> int:
    return GPU_SLOTS if jax.default_backend() == "gpu" else CPU_SLOTS


def pairs_per_call(rollouts: int) -> int:
    """The pairs of `rollouts` episodes each that fill one call of the work queue."""
    return max(1, QUEUE_CAPACITY * slots() // rollouts)


def episode_returns(env: Task, cfg: CollectConfig) -> Callable:
    """fn(starts) -> (episodes,) the discounted returns (critic units) of behaviour-policy episodes
    from `starts` (`rollout.returns_runner`: a work queue on one device). One per `Programs`: every
    number of rollouts and every check of the task share its compiled program."""
    run = rollout.returns_runner(env, behavior_policy(env, cfg.behavior, cfg.eps), cfg.gamma, slots(),
                                 QUEUE_CAPACITY * slots())
    return lambda starts: run(starts) * np.float32(reward_scale(env))


def mc_q(env: Task, run: Callable, rollouts: int) -> Callable:
    """fn(keys (n,), states (n, ...), joint actions (n, n_agents), or one per rollout (n, rollouts,
    n_agents)) -> (n, rollouts) the discounted returns (critic units) of taking each action in its
    state, then following the behaviour policy:
    `rollouts` episodes of 1 + horizon steps per pair (their mean is the estimate of Q), run by
    `run` (`episode_returns`); with k_i the i-th of `split(key, rollouts)`, episode i's policy keys
    after its first step are `split(k_i, horizon)`. Built once per `Programs` and number of
    rollouts (`Programs.q`)."""
    horizon = env.params.horizon

    def q(keys, states, actions):
        s = pair_starts(keys, states, jnp.asarray(actions, jnp.int32), rollouts, horizon)
        return run(s).reshape(-1, rollouts)

    return q


@functools.partial(jax.jit, static_argnums=(3, 4))
def pair_starts(keys, states, actions, rollouts: int, horizon: int) -> Starts:
    """The `Starts` of `mc_q`'s rollouts, `rollouts` per pair (pair-major): each pair's state, the
    rollouts' keys and first actions (`mc_q`)."""

    def pair(key, state, action):
        ks = jax.random.split(key, rollouts)
        # Step 0 takes `action`: its policy key (the rollout's own) is never used.
        keys = jax.vmap(lambda k: jnp.concatenate([k[None], jax.random.split(k, horizon)]))(ks)
        first = action if action.ndim == 2 else jnp.broadcast_to(action, (rollouts,) + action.shape)
        return Starts(jax.tree.map(lambda x: jnp.broadcast_to(x, (rollouts,) + x.shape), state), keys,
                      jnp.zeros((rollouts,), jnp.int32), first)

    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), jax.vmap(pair)(keys, states, actions))


def held_out_states(env: Task, cfg: CollectConfig, key, n: int, made: Programs | None = None):
    """`n` live states visited by the behaviour policy (fresh episodes, random time steps); `made`:
    the `Programs` of (env, cfg) to run them with (built anew without)."""
    k_run, k_pick = jax.random.split(key)
    episodes = max(1, n)
    out = programs_of(env, cfg, made).held_out(k_run, episodes)
    valid = np.asarray(out.kept)
    rng = np.random.default_rng(int(jax.random.randint(k_pick, (), 0, 2 ** 30)))
    t = np.array([rng.choice(np.flatnonzero(v)) for v in valid])
    return jax.tree.map(lambda x: x[np.arange(episodes), t], out.steps.state)


def as_wait_fn(env: Task) -> Callable:
    """fn(states (n, ...), joint actions (n, n_agents)) -> (n,) bool (one jitted call): whether `env.step` reports
    each pair's action as changing nothing but the time (info["as_wait"]); all False for a task whose
    step does not report it, or that steps on the host (checks motions). A task with `as_wait`
    (`base.AsWaitTask`) answers from its rules: its physics is not traced (on a CPU, ~15 s a task)."""

    def one(state, action):     # a task without `as_wait`: its physics traced, unused, compiled away
        if isinstance(env, base.AsWaitTask):
            return jnp.asarray(env.as_wait(state, action), bool)
        reported = env.step(state, action)[3].get("as_wait")
        return jnp.zeros((), bool) if reported is None else jnp.asarray(reported, bool)

    step = jax.jit(jax.vmap(one))

    def fn(states, actions):
        if base.checks_motion(env):
            return np.zeros(actions.shape[0], bool)
        return np.asarray(step(states, actions))

    return fn


@dataclasses.dataclass(frozen=True)
class Programs:
    """The Monte-Carlo checks' jitted programs of one task object and collection config: the
    held-out states' behaviour rollouts, the legal-action draw, `as_wait_fn`, the Monte-Carlo
    episodes' returns (`returns`), `mc_q` per number of rollouts (`q`) and any other program of the checks (`get`), each built on first use. The caller
    that checks several critics of one task (a run's K seeds, the ranking check's label sets) makes
    one and passes it to each check, which then compiles its rollouts once; they close over the
    task, so they live and die with this object."""
    env: Task
    cfg: CollectConfig
    built: dict = dataclasses.field(default_factory=dict)

    def get(self, name, make: Callable) -> Callable:
        """The program `make()` built the first time `name` (hashable) is asked for."""
        if name not in self.built:
            self.built[name] = make()
        return self.built[name]

    @property
    def held_out(self) -> Callable:
        return self.get("held_out", lambda: behavior_rollouts(self.env, dataclasses.replace(self.cfg, explore=0.0),
                                                              states=True))

    @property
    def legal(self) -> Callable:
        return self.get("legal", lambda: jax.jit(jax.vmap(lambda k, s: legal_joint_action(self.env, k, s))))

    @property
    def as_wait(self) -> Callable:
        return self.get("as_wait", lambda: as_wait_fn(self.env))

    @property
    def returns(self) -> Callable:
        return self.get("returns", lambda: episode_returns(self.env, self.cfg))

    def q(self, rollouts: int) -> Callable:
        return self.get(("q", rollouts), lambda: mc_q(self.env, self.returns, rollouts))


def programs(env: Task, cfg: CollectConfig) -> Programs:
    """New `Programs` of (env, cfg)."""
    return Programs(env, cfg)


def programs_of(env: Task, cfg: CollectConfig, made: Programs | None) -> Programs:
    """`made`, checked to be the programs of (env, cfg), or new ones when None."""
    if made is None:
        return programs(env, cfg)
    if made.env is not env or made.cfg != cfg:
        raise ValueError(f"the check's programs were made for {made.env.name} and {made.cfg}, not for {env.name} "
                         f"and {cfg}")
    return made


def in_chunks(q: Callable, keys, states, actions, size: int, bar) -> np.ndarray:
    """`q` over the pairs, `size` at a time (a step of `bar` each; `q`'s episode engine keeps its
    compiled shapes whatever the size): every pair's estimate is its own, so the result is that of
    one call."""
    n = keys.shape[0]
    out = []
    for lo in range(0, n, size):
        idx = np.arange(lo, min(lo + size, n))
        out.append(np.asarray(q(*rollout.take((keys, states, actions), idx))))
        bar.update(len(idx))
    return np.concatenate(out)


def returns(q: Callable, keys, states, branches: list, same: list, size: int, bar) -> list[np.ndarray]:
    """Per-rollout returns (n, rollouts) of each branch's actions (branches[0]: WAIT), by one stream
    of `in_chunks` calls: WAIT's for every state, then each other branch's where `same` (its (n,)
    bool) is False; where it is True the pair's returns are WAIT's (module docstring)."""
    n = keys.shape[0]
    run = [np.arange(n)] + [np.flatnonzero(~m) for m in same]
    idx = np.concatenate(run)
    acts = jnp.concatenate([b[r] for b, r in zip(branches, run)])
    bar.update(int(sum(m.sum() for m in same)))
    r = in_chunks(q, keys[idx], jax.tree.map(lambda x: x[idx], states), acts, size, bar)
    out, at = [r[:n]], n
    for m, ran in zip(same, run[1:]):
        got = r[:n].copy()
        got[ran] = r[at:at + len(ran)]
        out.append(got)
        at += len(ran)
    return out


@dataclasses.dataclass(frozen=True)
class Pairs:
    """The check's (state, joint action) pairs: their Monte-Carlo returns of the action and of WAIT
    (`q_a`, `q_w`), the Monte-Carlo advantage `mc`, its standard error `se` (of the mean of the
    rollouts' paired differences) and the critic's `pred`; `found` is False where no action of the
    kind asked for was found (`legal_joint_action`)."""
    states: object
    actions: np.ndarray
    q_a: np.ndarray
    q_w: np.ndarray
    mc: np.ndarray
    se: np.ndarray
    pred: np.ndarray
    found: np.ndarray


def mc_pairs(critic, cfg: CollectConfig, key, n_states: int = 512, rollouts: int = 32, chunk: int | None = None,
             progress: bool = True, legal: bool = False, made: Programs | None = None) -> tuple[Pairs, Pairs | None]:
    """(random pairs, legal pairs or None): the pairs of `sign_agreement` (module docstring), one
    uniform random joint action per state, and with `legal` one legal, not all-WAIT joint action
    per state of the same states (`rollout.legal_joint_action`, its own key), whose WAIT branch is
    the random pairs' (the same rollouts). The rollouts run `chunk` pairs at a time (default
    `pairs_per_call(rollouts)`; the same estimates either way); a pair whose action
    changes nothing but the time takes WAIT's (module docstring). `made`: the `Programs` of
    (critic.env, cfg) to run them with (built anew without)."""
    env = critic.env
    made = programs_of(env, cfg, made)
    if chunk is None:
        chunk = pairs_per_call(rollouts)
    k_states, k_act, k_mc = jax.random.split(key, 3)
    states = held_out_states(env, cfg, k_states, n_states, made)
    actions = random_joint_action(env, k_act, (n_states,))
    waits = jnp.full(actions.shape, env.wait_action, jnp.int32)
    keys = jax.random.split(k_mc, n_states)    # common random numbers: the same rollout keys for both branches
    branches, found = [waits, actions], [np.ones(n_states, bool)]
    if legal:
        legal_actions, ok = made.legal(jax.random.split(jax.random.fold_in(key, 1), n_states), states)
        branches.append(legal_actions)
        found.append(np.asarray(ok))
    same = [made.as_wait(states, a) for a in branches[1:]]
    with progress_bar(f"sign-agreement rollouts (x{rollouts})", len(branches) * n_states, unit="pair",
                      enabled=progress) as bar:
        r = returns(made.q(rollouts), keys, states, branches, same, min(chunk, n_states), bar)
    parts = [_pairs(critic, cfg, states, a, r_a, r[0], f) for a, r_a, f in zip(branches[1:], r[1:], found)]
    return parts[0], (parts[1] if legal else None)


def _pairs(critic, cfg: CollectConfig, states, actions, r_a: np.ndarray, r_w: np.ndarray, found: np.ndarray) -> Pairs:
    """Pairs from per-rollout returns of the action and of WAIT ((n, rollouts) each, the same keys)."""
    diff = r_a - r_w / cfg.gamma
    se = diff.std(1, ddof=1) / np.sqrt(diff.shape[1]) if diff.shape[1] > 1 else np.full(len(diff), np.inf)
    features = jax.vmap(compiled(critic.env).features)(states)
    pred = np.asarray(score.pair_advantages(critic.arrays, features, jnp.asarray(actions, jnp.int32)))
    return Pairs(states, np.asarray(actions), r_a.mean(1), r_w.mean(1), diff.mean(1), se, pred, found)


def sign_agreement(critic, cfg: CollectConfig, key, n_states: int = 512, rollouts: int = 32,
                   tol: float = 0.01, chunk: int | None = None, progress: bool = True,
                   made: Programs | None = None) -> dict:
    """The share of (state, random joint action) pairs whose critic advantage has the sign of the
    Monte-Carlo one (`mc_pairs`), pairs within `tol` of zero left out; and `sign_agreement_legal`,
    the same share over one legal, not all-WAIT joint action per state (the actions a planner
    executes), where only the pairs whose Monte-Carlo sign is resolved, |advantage| > max(tol, 2 SE),
    count. `made`: as `mc_pairs`'s."""
    p, legal = mc_pairs(critic, cfg, key, n_states, rollouts, chunk, progress, legal=True, made=made)
    signed = np.abs(p.mc) > tol
    resolved = resolved_signs(legal, tol)
    return {"sign_agreement": _agreement(p, signed),
            "pairs": int(n_states), "pairs_with_sign": int(signed.sum()), "tol": tol, "rollouts": rollouts,
            "mc_advantage_abs_mean": float(np.abs(p.mc).mean()),
            "critic_vs_mc_correlation": _correlation(p.pred, p.mc),
            "sign_agreement_legal": _agreement(legal, resolved), "legal_pairs": int(legal.found.sum()),
            "legal_pairs_with_sign": int(resolved.sum()),
            "legal_critic_vs_mc_correlation": _correlation(legal.pred[legal.found], legal.mc[legal.found])}


def resolved_signs(p: Pairs, tol: float = 0.01) -> np.ndarray:
    """The pairs whose Monte-Carlo sign the rollouts resolve: found, |advantage| > max(tol, 2 SE)."""
    return p.found & (np.abs(p.mc) > np.maximum(tol, 2 * p.se))


def _agreement(p: Pairs, mask: np.ndarray) -> float | None:
    return float(np.mean(np.sign(p.pred[mask]) == np.sign(p.mc[mask]))) if mask.any() else None


def _correlation(pred: np.ndarray, mc: np.ndarray) -> float | None:
    return float(np.corrcoef(pred, mc)[0, 1]) if len(mc) > 1 and mc.std() > 0 else None

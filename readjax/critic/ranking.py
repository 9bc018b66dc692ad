"""The ranking check: does the critic order the actions a planner proposes as Monte-Carlo
rollouts do? This is what ReAd asks of it (the sign and order of A(s, a) among the proposals of
one state), and what the critic is selected and gated on (readjax.critic.selection, quality).

A label set, per task, collection config and split:
- states: `states` live states of the data policy (`agreement.held_out_states`: fresh episodes of
  the collection's start mix, `reset` and `reset_random`, at random time steps), drawn from a key of
  the split's own (`split_key`), disjoint from the training data's keys (`jax.random.key(seed)`),
  from evaluation (`env.reset` of seeds 0..N) and from calibration (expert episodes of seeds
  1000..);
- candidates: `candidates` proposals per state from `collect.noisy_oracle_policy`, a jitted copy of the SIMULATED
  noisy oracle (readjax.planning.llm.noisy_oracle), which reads only the state: each agent takes
  the expert's action with probability 1 - eps, else one mistake drawn uniformly from a wrong legal
  action, an impossible one (`env.verify` refuses it) and a premature WAIT. Departure: the oracle's
  fourth mistake, a malformed line, gives the planner no action to score and is redrawn here.
  Duplicates within a state are dropped;
- ReAd-S rows: a fraction `sequential` of the states asks for one agent's candidates after a
  prefix (ReAd-S's question): agent i drawn uniformly in the planning order, the prefix a^{1:i-1}
  taken from the state's first proposal, the candidates a^i from all of them; the critic orders
  them by its head of agents 1..i (Q^{1:i}, which orders them as the local advantage does), and
  the Monte-Carlo label lets agents after i act as the data policy does in that first step;
- labels: Q of each candidate by `rollouts` Monte-Carlo episodes under the data policy
  (`agreement.mc_q`, the episode engine of collection), all candidates of a state with the same
  rollout keys (common random numbers). A pair of candidates counts when the rollouts resolve its
  order: |mean paired difference| > max(tol, SE_RESOLVED standard errors) (3: a tie in Q is
  resolved by the rollouts' noise about 1% of the time at 16 rollouts).

Measures (`measure`): pairwise ordering accuracy over the resolved pairs (a tie of the critic
counts as wrong), Kendall's tau over them ((concordant - discordant) / pairs) and a 95% interval of
the accuracy by a bootstrap over states (the pairs of one state are not independent).

An LLM-policy critic's gate states (`logged_label_set`, split LOGGED): the states the LLM policy
was in, replayed from its logged check episodes (readjax.critic.llm_data.replay_states), with the
same candidates and labels; the rollouts follow the data policy's jitted copy where there is one
(the SIMULATED noisy oracle reads only the state), else a named stand-in (the CollectConfig's
behaviour).

Label sets are cached on disk (`$READJAX_CACHE/ranking`), keyed by everything that makes them, and
reused by every seed, chunk and later run.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from readjax import user_cache
from readjax.critic import agreement, collect, model
from readjax.critic.collect import CollectConfig, behavior_policy
from readjax.envs import rollout
from readjax.envs.base import Task
from readjax.envs.compiled import compiled
from readjax.progress import bar as progress_bar

SPLITS = ("select", "gate", "compare")    # selection, the quality gate, selection-criteria comparison
LOGGED = "logged"                         # the gate of an LLM-policy critic: the LLM's logged states
VERSION = 2                               # of the label sets' making: part of the cache key
BOOTSTRAP = 2000
SE_RESOLVED = 3.0                         # a resolved pair's least |Q difference| in standard errors


@dataclasses.dataclass(frozen=True)
class RankingConfig:
    states: int = 128        # states per split
    candidates: int = 6      # proposals drawn per state (duplicates dropped)
    rollouts: int = 16       # Monte-Carlo rollouts per candidate
    eps: float = 0.3         # the proposer's mistake rate (the noisy oracle's default)
    sequential: float = 0.5  # the fraction of states asking ReAd-S's question (one agent after a prefix)
    tol: float = 0.01        # a resolved pair's least |Q difference| (critic units)


@dataclasses.dataclass(frozen=True)
class LabelSet:
    """Candidates and their Monte-Carlo returns: features (n, F), actions (n, K, n_agents) (agents
    outside a row's head read 0), head (n,) the head that orders row i's candidates, valid (n, K)
    (distinct candidates), returns (n, K, R) per-rollout discounted returns, sequential (n,) bool."""
    features: np.ndarray
    actions: np.ndarray
    head: np.ndarray
    valid: np.ndarray
    returns: np.ndarray
    sequential: np.ndarray
    meta: dict

    def pairs(self, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(state, j, k, sign of Q_j - Q_k) of every pair j < k whose order the rollouts resolve."""
        n, k = self.valid.shape
        j, kk = np.triu_indices(k, 1)
        diff = self.returns[:, j] - self.returns[:, kk]                      # (n, P, R)
        mean = diff.mean(-1)
        r = diff.shape[-1]
        se = diff.std(-1, ddof=1) / np.sqrt(r) if r > 1 else np.full(mean.shape, np.inf)
        ok = self.valid[:, j] & self.valid[:, kk] & (np.abs(mean) > np.maximum(tol, SE_RESOLVED * se))
        s, p = np.nonzero(ok)
        return s, j[p], kk[p], np.sign(mean[s, p])


def split_key(split: str) -> jax.Array:
    """The key of a split's states and rollouts: its own stream, none of training's, evaluation's
    or calibration's."""
    return jax.random.fold_in(jax.random.key(0x52414E4B), (SPLITS + (LOGGED,)).index(split))     # "RANK"


def _candidates(env: Task, rcfg: RankingConfig) -> Callable:
    """jit(fn(key, states)) -> (actions (n, K, n_agents), head (n,), sequential (n,), agent (n,)):
    the rows of a label set (module docstring)."""
    propose, n = collect.noisy_oracle_policy(env, rcfg.eps), env.n_agents

    def one(key, state):
        k_prop, k_seq, k_agent = jax.random.split(key, 3)
        props = jax.vmap(propose, (0, None))(jax.random.split(k_prop, rcfg.candidates), state)   # (K, n)
        seq = jax.random.uniform(k_seq) < rcfg.sequential
        agent = jnp.where(seq, jax.random.randint(k_agent, (), 0, n), n - 1)
        idx = jnp.arange(n)
        rows = jnp.where(idx[None] < agent, props[:1], jnp.where(idx[None] == agent, props, 0))
        actions = jnp.where(seq, rows, props)
        return actions, (2 ** (agent + 1) - 1).astype(jnp.int32), seq, agent

    return jax.jit(lambda key, states: jax.vmap(one)(jax.random.split(key, jax.tree.leaves(states)[0].shape[0]),
                                                    states))


def _first_actions(env: Task, coll: CollectConfig, rollouts: int) -> Callable:
    """jit(fn(keys (n,), states, actions (n, K, n_agents), agent (n,), sequential (n,))) ->
    (n, K, R, n_agents): each rollout's first joint action; in ReAd-S rows the agents after the
    asked one act as the data policy does, drawn per rollout (the same draw for every candidate)."""
    policy, n = behavior_policy(env, coll.behavior, coll.eps), env.n_agents

    def one(key, state, actions, agent, seq):
        ks = jax.random.split(jax.random.fold_in(key, 1), rollouts)
        later = jax.vmap(policy, (0, None))(ks, state)                        # (R, n)
        mine = (jnp.arange(n) <= agent) | ~seq
        return jnp.where(mine[None, None], actions[:, None], later[None])   # (K, R, n)

    return jax.jit(jax.vmap(one))


def distinct(actions: np.ndarray) -> np.ndarray:
    """(n, K) bool: each candidate not equal to an earlier one of its state."""
    same = (actions[:, :, None] == actions[:, None, :]).all(-1)                # (n, K, K)
    return ~np.tril(same, -1).any(-1)


@dataclasses.dataclass(frozen=True)
class Rows:
    """A label set's rows before their rollouts: the states, candidates (`_candidates`), the distinct
    ones (`valid`), each state's rollout key and each candidate's rollouts' first joint actions."""
    states: object
    actions: np.ndarray
    head: np.ndarray
    sequential: np.ndarray
    valid: np.ndarray
    keys: jax.Array
    first: np.ndarray


def draw(env: Task, coll: CollectConfig, rcfg: RankingConfig, key, made: agreement.Programs,
         states=None) -> Rows:
    """The rows of the label set drawn from `key` (module docstring), at `states` (a batch) where
    given, else at `rcfg.states` held-out states of the data policy."""
    k_states, k_cand, k_mc = jax.random.split(key, 3)
    if states is None:
        states = agreement.held_out_states(env, coll, k_states, rcfg.states, made)
    propose = made.get(("ranking candidates", rcfg), lambda: _candidates(env, rcfg))
    actions, head, seq, agent = (np.asarray(x) for x in propose(k_cand, states))
    keys = jax.random.split(k_mc, len(head))
    first_actions = made.get(("ranking first actions", rcfg.rollouts), lambda: _first_actions(env, coll, rcfg.rollouts))
    first = np.asarray(first_actions(keys, states, jnp.asarray(actions), jnp.asarray(agent), jnp.asarray(seq)))
    return Rows(states, actions, head, seq, distinct(actions), keys, first)


def build_many(env: Task, coll: CollectConfig, rcfg: RankingConfig, keys: list, progress: bool = True,
               made: agreement.Programs | None = None, states: list | None = None) -> list[LabelSet]:
    """The label sets drawn from each of `keys` (module docstring; at `states[i]` where given), their
    rollouts in one stream of the work queue (each episode's return is its own: the sets are those
    built one by one); `made`: the checks' `agreement.Programs` of (env, coll) to run them with
    (built anew without)."""
    made = agreement.programs_of(env, coll, made)
    rows = [draw(env, coll, rcfg, k, made, None if states is None else states[i]) for i, k in enumerate(keys)]
    picks = [np.nonzero(r.valid) for r in rows]
    q_keys, q_states = rollout.take_concat(tuple((r.keys, r.states) for r in rows), tuple(s for s, _ in picks))
    q_first = np.concatenate([r.first[s, c] for r, (s, c) in zip(rows, picks)])
    with progress_bar(f"ranking rollouts (x{rcfg.rollouts})", len(q_first), unit="candidate", enabled=progress) as bar:
        ret = agreement.in_chunks(made.q(rcfg.rollouts), q_keys, q_states, q_first,
                                  agreement.pairs_per_call(rcfg.rollouts), bar)
    out, at = [], 0
    for r, (s, c) in zip(rows, picks):
        returns = np.zeros(r.actions.shape[:2] + (rcfg.rollouts,), np.float32)
        returns[s, c] = ret[at:at + len(s)]
        at += len(s)
        features = np.asarray(jax.vmap(compiled(env).features)(r.states), np.float32)
        out.append(LabelSet(features, r.actions.astype(np.int32), r.head, r.valid, returns, r.sequential,
                            {"states": int(len(r.head))}))
    return out


def build(env: Task, coll: CollectConfig, rcfg: RankingConfig, key, progress: bool = True,
          made: agreement.Programs | None = None) -> LabelSet:
    """The label set drawn from `key` (`build_many` of one)."""
    return build_many(env, coll, rcfg, [key], progress, made)[0]


def cache_key(env: Task, coll: CollectConfig, rcfg: RankingConfig, split: str, task_config: dict) -> str:
    """The hash of everything that makes a label set."""
    what = {"version": VERSION, "task": env.name, "task_config": task_config, "collect": dataclasses.asdict(coll),
            "ranking": dataclasses.asdict(rcfg), "split": split}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:20]


def cache_path(env: Task, key: str, split: str) -> Path:
    return user_cache.root() / "ranking" / f"{env.name.replace('/', '_').replace(':', '+')}-{split}-{key}.npz"


FIELDS = ("features", "actions", "head", "valid", "returns", "sequential")


def label_sets(env: Task, coll: CollectConfig, rcfg: RankingConfig, splits, task_config: dict,
               progress: bool = True, made: agreement.Programs | None = None) -> dict[str, LabelSet]:
    """{split: the cached label set of each of `splits`}, the missing ones built together
    (`build_many`, with `made`) and cached."""
    keys = {s: cache_key(env, coll, rcfg, s, task_config) for s in splits}
    paths = {s: cache_path(env, keys[s], s) for s in splits}
    out = {}
    for s in splits:
        if paths[s].exists():
            with np.load(paths[s]) as z:
                out[s] = LabelSet(*(z[f] for f in FIELDS), {"cache": str(paths[s]), "cached": True, "key": keys[s]})
    missing = [s for s in splits if s not in out]
    for s, ls in zip(missing, build_many(env, coll, rcfg, [split_key(s) for s in missing], progress, made)
                     if missing else []):
        save(ls, paths[s])
        out[s] = dataclasses.replace(ls, meta={"cache": str(paths[s]), "cached": False, "key": keys[s]})
    return out


def pick_states(states: list, n: int) -> list:
    """`n` of `states` drawn uniformly without replacement (the LOGGED split's own stream), in their
    order; all of them when there are no more than `n`."""
    if len(states) <= n:
        return list(states)
    rng = np.random.default_rng(int(jax.random.randint(split_key(LOGGED), (), 0, 2 ** 31 - 1)))
    return [states[i] for i in np.sort(rng.choice(len(states), n, replace=False))]


def logged_label_set(env: Task, coll: CollectConfig, rcfg: RankingConfig, states: list, task_config: dict,
                     source: str, progress: bool = True, made: agreement.Programs | None = None) -> LabelSet:
    """The LOGGED label set: the candidates and Monte-Carlo labels (as every split's) at `states`,
    states an LLM policy was in (`llm_data.replay_states`; at most `rcfg.states` of them,
    `pick_states`), cached under the hash of their features beside everything else that makes a
    label set; `source` names them in its meta."""
    states = pick_states(states, rcfg.states)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    feats = np.asarray(jax.vmap(compiled(env).features)(batch), np.float32)
    key = cache_key(env, coll, rcfg, LOGGED, dict(task_config, states=hashlib.sha256(feats.tobytes()).hexdigest()))
    path = cache_path(env, key, LOGGED)
    meta = {"cache": str(path), "key": key, "source": source, "states": len(states)}
    if path.exists():
        with np.load(path) as z:
            return LabelSet(*(z[f] for f in FIELDS), dict(meta, cached=True))
    ls = build_many(env, coll, rcfg, [split_key(LOGGED)], progress, made, [batch])[0]
    save(ls, path)
    return dataclasses.replace(ls, meta=dict(meta, cached=False))


def save(ls: LabelSet, path: Path) -> None:
    """`ls`'s arrays at `path` (.npz), written whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **{f: getattr(ls, f) for f in FIELDS})
    tmp.replace(path)


def label_set(env: Task, coll: CollectConfig, rcfg: RankingConfig, split: str, task_config: dict,
              progress: bool = True, made: agreement.Programs | None = None) -> LabelSet:
    """The cached label set of `split` (`label_sets` of one)."""
    return label_sets(env, coll, rcfg, (split,), task_config, progress, made)[split]


def make_predict(masks, table, ls: LabelSet) -> Callable:
    """fn(params) -> (n, K) the critic's value of each candidate by its row's head (`predict`; the
    rows on the device once); `masks` are every head's (`model.subset_masks`)."""
    n, k, a = ls.actions.shape
    if not np.array_equal(np.asarray(masks), model.subset_masks(a)):
        raise ValueError(f"make_predict scores by every head of a critic of {a} agents (model.subset_masks({a}))")
    feats = jax.device_put(np.repeat(ls.features, k, 0))
    acts = jax.device_put(ls.actions.reshape(n * k, a))
    rows = jax.device_put(np.repeat(ls.head, k))
    table = jnp.asarray(table)
    return lambda params: np.asarray(predict(params, table, feats, acts, rows, a)).reshape(n, k)


@functools.partial(model.jit, static_argnums=5)
def predict(params, table, features, actions, heads, n_agents: int) -> jax.Array:
    """(B,) the value of row i's head `heads[i]` at (features[i], actions[i]), over every head of a
    critic of `n_agents` agents; compiled once per row count and critic shape."""
    q = model.apply(params, features, actions, table, model.subset_masks(n_agents))      # (H, B)
    return q[heads, jnp.arange(heads.shape[0])]


def make_measure(masks, table, ls: LabelSet, tol: float, interval: bool = False) -> Callable[[object], dict]:
    """fn(params) -> the ranking numbers of `ls` (`score_pairs`)."""
    values, pairs = make_predict(masks, table, ls), ls.pairs(tol)
    return lambda params: score_pairs(values(params), pairs, ls.sequential, interval)


def correct(pred: np.ndarray, pairs) -> np.ndarray:
    """(P,) bool: the critic orders each resolved pair as the rollouts do (a tie is wrong)."""
    s, j, k, sign = pairs
    return np.sign(pred[s, j] - pred[s, k]) == sign


def score_pairs(pred: np.ndarray, pairs, sequential: np.ndarray, interval: bool = False) -> dict:
    """rank_accuracy, rank_tau and rank_pairs over the resolved `pairs`, the accuracy of the ReAd-J
    and ReAd-S rows apart, and with `interval` the bootstrap interval of the accuracy."""
    s, _, _, sign = pairs
    ok = correct(pred, pairs)
    tie = np.sign(pred[pairs[0], pairs[1]] - pred[pairs[0], pairs[2]]) == 0
    out = {"rank_accuracy": float(ok.mean()) if ok.size else None,
           "rank_tau": float((ok.sum() - (~ok & ~tie).sum()) / ok.size) if ok.size else None,
           "rank_pairs": int(ok.size), "rank_states": int(len(np.unique(s)))}
    for name, rows in (("joint", ~sequential[s]), ("sequential", sequential[s])):
        out[f"rank_accuracy_{name}"] = float(ok[rows].mean()) if rows.any() else None
        out[f"rank_pairs_{name}"] = int(rows.sum())
    if interval:
        out["rank_accuracy_ci"] = bootstrap_interval(ok, s)
    return out


def bootstrap_interval(ok: np.ndarray, state: np.ndarray, level: float = 0.95, seed: int = 0) -> list | None:
    """The percentile interval of the accuracy over `BOOTSTRAP` resamples of the states (with
    their pairs), or None without pairs."""
    if not ok.size:
        return None
    ids, inv = np.unique(state, return_inverse=True)
    right, total = np.bincount(inv, ok, len(ids)), np.bincount(inv, None, len(ids))
    draw = np.random.default_rng(seed).integers(0, len(ids), (BOOTSTRAP, len(ids)))
    acc = right[draw].sum(1) / total[draw].sum(1)
    lo, hi = np.quantile(acc, [(1 - level) / 2, (1 + level) / 2])
    return [float(lo), float(hi)]

"""The critic's data: episodes of a behaviour policy run by the one episode engine
(`readjax.envs.rollout`), cut into a flat Dataset.

Behaviour policies: ``expert``, ``random`` (uniform over each agent's actions) and
``eps-expert`` (each agent follows the expert with probability 1 - eps, else acts at random;
the default). A fraction ``random_start`` of the episodes starts from ``env.reset_random``:
the paper's resets to states the behaviour policy would not reach, for coverage. A fraction
``explore`` of the episodes takes one uniformly random joint action at a random step and follows
the behaviour policy before and after it; only the steps from that one on are kept (Monte-Carlo
"exploring starts" at on-policy states and times): every return in the data is still a sample of
Q^mu, and the critic sees what non-behaviour actions lead to, which scoring an LLM's proposal needs.

With ``refused_as_wait`` (the DV-RoCoBench profiles' default, a departure from the paper's data), every
kept step whose joint action changed nothing but the time (refused by the rules, the env's
``info["as_wait"]``) is also recorded as an all-WAIT step with the same features and return: WAIT
would have left the same state, so the return is a sample of Q^mu(s, WAIT) as well, and the critic
sees the refused action and WAIT with the same target at the same state (docs/critic.md).

With ``explore_legal`` (opt-in, `train_critic --explore-legal F`; a departure from the paper's data), the
exploring action of a fraction F of the episodes is a legal, not all-WAIT joint action
(`rollout.legal_joint_action`) instead of a uniform random one, which the Sort rules refuse 99-100% of
the time: the data then holds what legal non-behaviour moves lead to, the actions a planner executes,
and (0 < F < 1) what refused ones lead to as well (docs/critic.md). At F = 0 and F = 1 the draw is the
one of a plain uniform or legal exploring action; in between, which kind an episode takes is drawn
from a key of its own, so the start states, steps and keys stay those of the uniform draw.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from readjax.critic.dataset import Dataset
from readjax.envs import rollout
from readjax.envs.base import Task
from readjax.envs.compiled import host_stepping
from readjax.envs.rollout import Starts, Transition, random_joint_action, returns_to_go
from readjax.progress import bar as progress_bar

# "llm": an LLM planner's episodes (`readjax.critic.llm_data`, run by the episode runner, not here)
Behavior = Literal["eps-expert", "expert", "random", "llm"]
BEHAVIORS = ("eps-expert", "expert", "random")      # the policies `collect` rolls out


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    behavior: str = "eps-expert"   # a Behavior, or "noisy-oracle": the checks' stand-in for the SIMULATED LLM
    eps: float = 0.2             # eps-expert: chance that an agent acts at random instead
    random_start: float = 0.5    # fraction of episodes started from reset_random
    explore: float = 1.0         # fraction of episodes with one uniformly random joint action (see above)
    gamma: float = 0.8           # see docs/critic.md: 0.95 hid one-step delays in the fit error
    refused_as_wait: bool = False  # also record each refused step as an all-WAIT step (see above)
    explore_legal: float = 0.0     # the fraction of exploring actions drawn legal, not uniform (see above)


def noisy_oracle_policy(env: Task, eps: float) -> rollout.Policy:
    """policy(key, state) -> joint action: a jitted copy of the SIMULATED noisy oracle
    (readjax.planning.llm.noisy_oracle), which reads only the state: each agent takes the expert's
    action with probability 1 - eps, else one mistake drawn uniformly from a wrong legal action
    (`env.verify` lets it run with the others at the expert's), an impossible one (it refuses it)
    and a premature WAIT. Departures: the oracle's fourth mistake, a malformed line, is redrawn
    (it leaves the planner no action), and a refused proposal is executed (as WAIT) rather than
    sent back for a re-plan."""
    n = env.n_agents
    n_actions = jnp.array([len(env.action_names(i)) for i in range(n)])
    width, wait = int(max(len(env.action_names(i)) for i in range(n))), env.wait_action
    ids = jnp.arange(width, dtype=jnp.int32)

    def mistake(key, state, expert, i):
        a = expert[i]
        legal = jax.vmap(lambda b: env.verify(state, expert.at[i].set(b))[i] == 0)(jnp.minimum(ids, n_actions[i] - 1))
        other = (ids < n_actions[i]) & (ids != a)
        legal, illegal = legal & other, ~legal & other
        k_kind, k_pick = jax.random.split(key)
        kind = jax.random.randint(k_kind, (), 0, 3)         # 0 wrong, 1 impossible, 2 premature WAIT
        pool = jnp.where((kind == 1) & illegal.any(), illegal, jnp.where(legal.any(), legal, illegal))
        pick = jax.random.categorical(k_pick, jnp.where(pool, 0.0, -jnp.inf)).astype(jnp.int32)
        drawn = jnp.where(pool.any(), pick, a)
        return jnp.where((kind == 2) & (a != wait), wait, drawn)

    def policy(key, state):
        expert = jnp.asarray(env.expert(state), jnp.int32)
        k_err, k_mis = jax.random.split(key)
        err = jax.random.uniform(k_err, (n,)) < eps
        wrong = jnp.stack([mistake(k, state, expert, i) for i, k in enumerate(jax.random.split(k_mis, n))])
        return jnp.where(err, wrong, expert)

    return policy


def behavior_policy(env: Task, behavior: str, eps: float = 0.2) -> rollout.Policy:
    """policy(key, state) -> joint action; "noisy-oracle" (`noisy_oracle_policy` at `eps`) is the
    checks' stand-in for the SIMULATED LLM's policy, not a collection behaviour."""
    if behavior == "noisy-oracle":
        return noisy_oracle_policy(env, eps)
    if behavior not in BEHAVIORS:
        raise ValueError(f"unknown behavior {behavior!r}; choose one of {', '.join(BEHAVIORS)}")

    def policy(key, state):
        if behavior == "random":
            return random_joint_action(env, key)
        expert = env.expert(state)
        if behavior == "expert":
            return expert
        k_explore, k_act = jax.random.split(key)
        explore = jax.random.uniform(k_explore, (env.n_agents,)) < eps
        return jnp.where(explore, random_joint_action(env, k_act), expert)

    return policy


def reward_scale(env: Task) -> float:
    """Rewards are scaled so that one unit of task progress is 1 (the task profile's; Overcooked's
    delivery is 20)."""
    return float(env.profile.reward_scale)


@struct.dataclass
class Rollouts:
    """A batch of behaviour episodes, (episodes, horizon, ...) arrays."""

    steps: Transition    # rewards in critic units (times `reward_scale`)
    kept: jax.Array      # bool: valid steps from the episode's exploring action on (the Q^mu samples)
    ret: jax.Array       # discounted returns-to-go of the scaled rewards


def behavior_starts(env: Task, cfg: CollectConfig) -> Callable[[jax.Array, int], Starts]:
    """jit(fn(key, n)) -> Starts of n behaviour episodes: each one's start state (reset or
    reset_random), whether and when it takes its one random joint action (and which), and the
    per-step keys of the behaviour policy."""
    horizon = env.params.horizon

    def one(key):
        k_start, k_which, k_explore, k_first, k_steps = jax.random.split(key, 5)
        random_start = jax.random.uniform(k_which) < cfg.random_start
        s0 = jax.tree.map(lambda r, s: jnp.where(random_start, r, s), env.reset_random(k_start), env.reset(k_start))
        k_explore, k_when = jax.random.split(k_explore)
        explore = jax.random.uniform(k_explore) < cfg.explore
        t_explore = jnp.where(explore, jax.random.randint(k_when, (), 0, horizon), horizon)
        return Starts(s0, jax.random.split(k_steps, horizon), t_explore, exploring_action(env, cfg.explore_legal, k_first, s0))

    return jax.jit(lambda key, n: jax.vmap(one)(jax.random.split(key, n)), static_argnums=1)


def exploring_action(env: Task, legal: float, key: jax.Array, state) -> jax.Array:
    """One episode's exploring joint action: legal (`rollout.legal_joint_action`) with probability
    `legal`, else uniform random, both drawn from `key`; which one from a key folded from it (only
    when 0 < legal < 1, so that the two ends draw exactly what a single kind draws)."""
    if legal <= 0.0:
        return random_joint_action(env, key)
    if legal >= 1.0:
        return rollout.legal_joint_action(env, key, state)[0]
    pick = jax.random.uniform(jax.random.fold_in(key, 1)) < legal
    return jnp.where(pick, rollout.legal_joint_action(env, key, state)[0], random_joint_action(env, key))


@jax.jit
def rollouts_of(starts: Starts, steps: Transition, scale, gamma) -> Rollouts:
    """The Rollouts of the engine's `steps` from `starts`: rewards times `scale`, the steps kept
    (all valid ones, or those from the forced exploring action on) and the returns-to-go."""
    steps = steps.replace(reward=steps.reward * scale)
    n_steps = starts.keys.shape[1]
    t, forced = jnp.arange(n_steps)[None], starts.forced_step[:, None]
    kept = steps.valid & ((t >= forced) | (forced >= n_steps))   # before the random action: not Q^mu samples
    return Rollouts(steps, kept, returns_to_go(steps.reward, steps.done, gamma))


def behavior_rollouts(env: Task, cfg: CollectConfig, states: bool = False) -> Callable[[jax.Array, int], Rollouts]:
    """fn(key, n) -> Rollouts of n behaviour episodes (features recorded; the states too with
    `states`), on the device or the host as the engine decides."""
    starts = behavior_starts(env, cfg)
    run = rollout.runner(env, behavior_policy(env, cfg.behavior, cfg.eps), states=states)

    def rollouts(key, n):
        s = starts(key, n)
        return rollouts_of(s, run(s), reward_scale(env), cfg.gamma)

    return rollouts


def with_wait_twins(rows: tuple, as_wait: np.ndarray, wait: int) -> tuple:
    """The rows (features, actions, reward, done, ret, episode) with an all-WAIT copy right after each
    row whose step changed nothing but the time (`as_wait`) and whose joint action is not all WAIT
    already."""
    actions = rows[1]
    twin = as_wait & ~(actions == wait).all(-1)
    idx = np.repeat(np.arange(len(actions)), 1 + twin)
    out = [x[idx] for x in rows]
    out[1][np.r_[False, idx[1:] == idx[:-1]]] = wait      # the second of each repeated row
    return tuple(out)


def padded_width(env: Task, episodes: int, chunk: int) -> int | None:
    """The episodes `collect` runs per chunk when its last chunk is padded (None: each chunk as it
    is). On the device a shorter last chunk would compile the start-state and rollout programs
    again at its shape (300,000 episodes in chunks of 4,096 end with 992: on the 2-core CPU two
    programs, 6.6 s of XLA); run at `chunk` episodes and cut back to its own, it reuses them. Its
    episodes are those of an unpadded call: a chunk's episode i starts from the i-th key of
    `split(k, n)`, the same for every n when JAX's threefry keys are partitionable (its default),
    so padding is skipped where they are not. On the host (`host_stepping`) the padding episodes
    would be stepped one by one, so the last chunk runs as it is."""
    if episodes <= chunk or host_stepping(env) or not jax.config.jax_threefry_partitionable:
        return None
    return chunk


def collect(env: Task, key: jax.Array, episodes: int, cfg: CollectConfig = CollectConfig(), task: str | None = None,
            chunk: int = 4096, progress: bool = True) -> Dataset:
    """Roll out `episodes` episodes (in chunks of at most `chunk`, each a step of the progress bar;
    on the device the last one padded to `chunk` and cut back, `padded_width`) into a flat Dataset.
    Each chunk is cut to its kept steps as it arrives: the padded (episodes, horizon) arrays of a
    large collection would be several times the dataset's size."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"collect needs a whole number of episodes >= 1, got {episodes!r}")
    run = behavior_rollouts(env, cfg)
    width = padded_width(env, episodes, chunk)
    parts, solved, twinned = [], [], False
    with progress_bar(f"collecting {cfg.behavior} episodes", episodes, unit="episode", enabled=progress) as bar:
        for start in range(0, episodes, chunk):
            n = min(chunk, episodes - start)
            key, k = jax.random.split(key)
            out = jax.tree.map(lambda x: x[:n], jax.device_get(run(k, width or n)))
            m, s = out.kept, out.steps
            ep = np.broadcast_to(np.arange(start, start + n)[:, None], m.shape)
            rows = (s.features[m].astype(np.float32), s.action[m].astype(np.int32),
                    s.reward[m].astype(np.float32), s.done[m].astype(bool), out.ret[m].astype(np.float32),
                    ep[m].astype(np.int32))
            if cfg.refused_as_wait and s.as_wait is not None:      # a task whose step reports as_wait
                rows, twinned = with_wait_twins(rows, np.asarray(s.as_wait)[m], env.wait_action), True
            parts.append(rows)
            solved.append(np.asarray(s.success).any(1))   # the env's own success, kept steps or not
            bar.update(n)
    feats, acts, rew, done, ret, ep = (np.concatenate([p[i] for p in parts]) for i in range(6))
    meta = dict(task=task or env.name, behavior=cfg.behavior, eps=cfg.eps, random_start=cfg.random_start,
                explore=cfg.explore, refused_as_wait=twinned, explore_legal=cfg.explore_legal,
                gamma=cfg.gamma, reward_scale=reward_scale(env), episodes=episodes, steps=len(ret),
                success_rate=float(np.concatenate(solved).mean()))   # the env's own success, within the horizon
    return Dataset(feats, acts, rew, done, ret, ep, meta)

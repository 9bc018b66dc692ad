"""Advantage scores from a trained critic, jitted, for the host-side planners.

- ReAd-J: ``joint_advantage(s, a) = Q(s, a) - Q(s, w) / gamma`` with w the all-WAIT action
  (WAIT changes nothing and earns 0, so Q(s, w) = gamma * V(s)).
- ReAd-S: ``local_advantage(s, prefix, a_i) = Q^{1:i}(s, a^{1:i-1}, a_i) - Q^{1:i-1}(s, a^{1:i-1})``
  for agent i = len(prefix) in the planning order (any order works: every subset has a head).

A critic is data: `CriticArrays` (a pytree: the params, the embedding table and the heads'
first-layer kernel as leaves, the agent count, WAIT's id and gamma as static data), and the scores
are module-level jitted functions of (critic arrays, a state's features, actions). Two critics of
one task and model size have one tree structure and the same leaf shapes, so a score compiles once
per candidate count and prefix length for all of them. `Critic` binds the arrays to the task they
score (its `env`, its critic.json `meta`): its methods take a state, compute its features with the
task's jitted `features` (readjax.envs.compiled) and call the jitted scores.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import readjax.envs
from readjax import jsonio
from readjax.critic import checkpoint, model
from readjax.envs.base import Task
from readjax.envs.compiled import compiled
from readjax.errors import UserError


def _static():
    return dataclasses.field(metadata={"static": True})


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)     # arrays: compared and hashed by identity
class CriticArrays:
    """What the jitted scores take: the stacked heads' `params`, the action-embedding `table` (n, A, d)
    and every head's first-layer `kernel` (`model.first_layer_kernel`, computed once: the params are
    fixed) as leaves; `n_agents`, `wait_action` and `gamma` as the pytree's static data (hashable;
    gamma is a constant of the compiled scores, as it was of the per-critic ones)."""
    params: dict
    table: jax.Array
    kernel: jax.Array
    n_agents: int = _static()
    wait_action: int = _static()
    gamma: float = _static()

    @classmethod
    def build(cls, params, table, gamma: float, n_agents: int, wait_action: int) -> "CriticArrays":
        table = jnp.asarray(table)
        return cls(params, table, first_layer_kernel(params, table, n_agents), int(n_agents), int(wait_action),
                   float(gamma))

    @property
    def masks(self) -> np.ndarray:
        """(2**n, n) numpy: the heads' agent subsets (`model.subset_masks`)."""
        return model.subset_masks(self.n_agents)


@functools.partial(jax.jit, static_argnums=2)
def first_layer_kernel(params, table, n_agents: int) -> jax.Array:
    """Every head's first-layer kernel (`model.first_layer_kernel`) of a critic of `n_agents` agents."""
    return model.first_layer_kernel(params, table, model.subset_masks(n_agents))


def head_values(critic: CriticArrays, heads: tuple[int, ...], features, actions) -> jax.Array:
    """(len(heads), B) values of the given heads (a static tuple of head ids) at features (B, F) and
    joint actions (B, n), from the critic's precomputed kernel (traced inside the scores below)."""
    kernel, hidden = critic.kernel, critic.params["bias"].shape[-1]
    cols = kernel.reshape(kernel.shape[0], -1, hidden)[:, np.array(heads)].reshape(kernel.shape[0], -1)
    return model.heads_forward(model.select(critic.params, heads), cols,
                               model.first_layer_input(features, actions, critic.table))


@jax.jit
def joint_advantages(critic: CriticArrays, features, joint_actions) -> jax.Array:
    """(K,) ReAd-J scores of K joint actions (K, n_agents) at a state's features (F,)."""
    n = critic.n_agents
    joint_actions = jnp.asarray(joint_actions, jnp.int32).reshape(-1, n)
    k = joint_actions.shape[0]
    f = jnp.broadcast_to(features, (k + 1,) + features.shape)
    acts = jnp.concatenate([joint_actions, jnp.full((1, n), critic.wait_action, jnp.int32)], 0)
    q = head_values(critic, (2 ** n - 1,), f, acts)[0]
    return q[:k] - q[k] / critic.gamma


@jax.jit
def pair_advantages(critic: CriticArrays, features, joint_actions) -> jax.Array:
    """(n,) the ReAd-J score of each pair of a state's features (n, F) and a joint action (n, n_agents)."""
    return jax.vmap(lambda f, a: joint_advantages(critic, f, a[None])[0])(features, joint_actions)


@functools.partial(jax.jit, static_argnames="order")
def local_advantages(critic: CriticArrays, features, prefix, actions, order: tuple[int, ...]) -> jax.Array:
    """(K,) ReAd-S scores of K candidate actions (K,) of agent order[len(prefix)] after the earlier
    agents' actions `prefix` (in `order`, a static permutation of the agents), at features (F,)."""
    prefix, actions = jnp.asarray(prefix, jnp.int32).reshape(-1), jnp.asarray(actions, jnp.int32).reshape(-1)
    i, k = prefix.shape[0], actions.shape[0]
    agent = order[i]
    before = model.subset_index(order[:i])
    after = before | (1 << agent)
    joint = jnp.zeros((k, critic.n_agents), jnp.int32)
    for j, a in enumerate(order[:i]):
        joint = joint.at[:, a].set(prefix[j])
    joint = joint.at[:, agent].set(actions)
    q = head_values(critic, (after, before), jnp.broadcast_to(features, (k,) + features.shape), joint)
    return q[0] - q[1]


@jax.jit
def values(critic: CriticArrays, features, joint_action) -> jax.Array:
    """(2**n,) every head's value at features (F,) and one joint action (n,): V(s) first, the joint Q last."""
    q = head_values(critic, tuple(range(2 ** critic.n_agents)), features[None],
                    jnp.asarray(joint_action, jnp.int32)[None])
    return q[:, 0]


def action_ids(x):
    """Action ids for the jitted scores: host values as an int32 numpy array (no device op before the
    call), jax arrays and tracers as they are (the scores cast them)."""
    if isinstance(x, jax.Array):
        return x
    try:
        return np.asarray(x, np.int32)
    except jax.errors.TracerArrayConversionError:        # a list holding tracers
        return jnp.asarray(x, jnp.int32)


class Critic:
    """A critic bound to the task it scores: `arrays` (CriticArrays, what the jitted scores take),
    `env` and critic.json's `meta`. The methods take a state and call the module-level scores."""

    def __init__(self, env: Task, params, table: np.ndarray, gamma: float, meta: dict | None = None):
        self.env = env
        self.meta = meta or {}
        self.arrays = CriticArrays.build(params, table, gamma, env.n_agents, env.wait_action)
        self.order = tuple(range(env.n_agents))   # the env's planning order

    params = property(lambda self: self.arrays.params)
    table = property(lambda self: self.arrays.table)
    gamma = property(lambda self: self.arrays.gamma)
    masks = property(lambda self: self.arrays.masks)
    n_agents = property(lambda self: self.arrays.n_agents)

    def features(self, state) -> jax.Array:
        return compiled(self.env).features(state)

    def joint_advantages(self, state, joint_actions) -> jax.Array:
        """(K,) ReAd-J scores of K joint actions (K, n_agents)."""
        return joint_advantages(self.arrays, self.features(state), action_ids(joint_actions))

    def joint_advantage(self, state, joint_action) -> float:
        return float(np.asarray(self.joint_advantages(state, joint_action))[0])

    def local_advantages(self, state, prefix_actions, actions, order=None) -> jax.Array:
        """(K,) ReAd-S scores of K candidate actions for agent order[len(prefix_actions)]."""
        order = tuple(int(a) for a in (order if order is not None else self.order))
        if sorted(order) != list(range(self.n_agents)):
            raise ValueError(f"order must be a permutation of the agents 0..{self.n_agents - 1}, got {order}")
        prefix = action_ids(prefix_actions)
        if prefix.size >= self.n_agents:
            raise ValueError(f"{prefix.size} earlier actions given, but there are only {self.n_agents} agents")
        return local_advantages(self.arrays, self.features(state), prefix, action_ids(actions), order=order)

    def local_advantage(self, state, prefix_actions, action, order=None) -> float:
        return float(np.asarray(self.local_advantages(state, prefix_actions, [action], order))[0])

    def values(self, state, joint_action) -> np.ndarray:
        """(2**n,) every head's value of (state, joint action): V(s) first, the joint Q last."""
        return np.asarray(values(self.arrays, self.features(state), action_ids(joint_action)))


def _finite(tree) -> bool:
    return all(bool(np.isfinite(np.asarray(x)).all()) for x in jax.tree.leaves(tree))


def save(directory: str | os.PathLike, params, table: np.ndarray, meta: dict) -> None:
    """The scoring bundle beside the training checkpoints: final params, the embedding table, meta.
    critic.json (strict JSON) is written last, so a directory with one holds a whole critic; NaN or
    infinite params or embeddings are refused (a diverged training run is no critic)."""
    if not _finite(params) or not np.isfinite(np.asarray(table)).all():
        raise ValueError(f"refusing to save a critic with NaN or infinite parameters or embeddings into {directory}")
    d = Path(directory).absolute()
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / "action_embeddings.tmp.npy"
    np.save(tmp, np.asarray(table))
    os.replace(tmp, d / "action_embeddings.npy")
    checkpoint.save_params(d / "params", params)
    jsonio.save_json(d / "critic.json", meta)


class CriticMismatch(UserError, ValueError):
    """A critic trained on another task, or on the same task with other parameters, actions,
    feature or agent counts."""


class CriticFileError(UserError, ValueError):
    """A critic directory's file that is damaged (truncated, not what train_critic writes) or missing."""


def task_config(env: Task) -> dict:
    """What a critic's inputs depend on: the task name, its parameters and every agent's action texts
    (saved in critic.json; `load(DIR, env)` checks them against the task it will score)."""
    return {"task": env.name, "env_params": dataclasses.asdict(env.params),
            "actions": [list(env.action_names(i)) for i in range(env.n_agents)]}


def check_task(meta: dict, env: Task, where: str = "the critic") -> None:
    """Raise CriticMismatch naming the first field in which `env` differs from the critic's task."""
    mine = task_config(env)
    if meta.get("task") != mine["task"]:
        raise CriticMismatch(f"{where} was trained on {meta.get('task')!r}, not {mine['task']!r}")
    if "actions" in meta and len(meta["actions"]) != env.n_agents:
        raise CriticMismatch(f"{where} was trained for {len(meta['actions'])} agents; {mine['task']} has "
                             f"{env.n_agents} ({', '.join(env.agents)})")
    for name, value in meta.get("env_params", {}).items():
        if mine["env_params"].get(name, "(none)") != value:
            raise CriticMismatch(f"{where} was trained on {mine['task']} with {name}={value!r}; the task "
                                 f"scored has {name}={mine['env_params'].get(name, '(none)')!r}")
    for i, (old, new) in enumerate(zip(meta.get("actions", mine["actions"]), mine["actions"])):
        if old != new:
            raise CriticMismatch(f"{where} was trained on other action texts for {env.agents[i]} "
                                 f"({len(old)} actions, now {len(new)})")


def _retrain(directory, task: str | None = None) -> str:
    return (f"retrain the critic into a fresh --out (python -m experiments.train_critic --task {task or 'TASK'} "
            f"--out NEW_DIR) or restore {directory} from a copy")


def _damaged(path: Path, directory, e: Exception, task: str | None = None) -> CriticFileError:
    if isinstance(e, FileNotFoundError) or not path.exists():
        return CriticFileError(f"{path} is missing, so {directory} holds no whole critic; {_retrain(directory, task)}")
    text = " ".join(str(e).split())
    return CriticFileError(f"{path} is damaged or not a readjax critic file ({type(e).__name__}: "
                           f"{text[:300]}{'...' if len(text) > 300 else ''}); {_retrain(directory, task)}")


def read_meta(directory: str | os.PathLike) -> dict:
    """A critic directory's critic.json (task, its parameters and actions, gamma, model, features);
    CriticFileError naming the file when it is not valid JSON or lacks a field."""
    f = Path(directory).absolute() / "critic.json"
    if not f.exists() and (f.parent / "seeds.json").exists():
        raise FileNotFoundError(f"{f.parent} holds the critics of a --seeds run: load one with "
                                f"readjax.critic.load(DIR, seed=i) or from {f.parent}/seed_i")
    if not f.exists():
        raise FileNotFoundError(f"{f.parent} holds no trained critic (critic.json is missing); "
                                f"train one with: python -m experiments.train_critic --task TASK --out {directory}")
    try:
        meta = json.loads(f.read_text())
        if not isinstance(meta, dict):
            raise ValueError(f"a JSON {type(meta).__name__}, not an object")
        missing = [k for k in ("task", "feature_dim", "gamma", "model") if k not in meta]
        if missing:
            raise KeyError(f"no {', '.join(missing)}")
        meta["model"] = dataclasses.asdict(model.ModelConfig(**meta["model"]))
        meta["feature_dim"], meta["gamma"] = int(meta["feature_dim"]), float(meta["gamma"])
        if not 0 < meta["gamma"] <= 1 or meta["feature_dim"] < 1:
            raise ValueError(f"gamma {meta['gamma']} (must be in (0, 1]) or feature_dim {meta['feature_dim']} (>= 1)")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise _damaged(f, directory, e) from e
    return meta


def feature_dim(env: Task) -> int:
    """The length of `env.features` of a reset state (from shapes alone where the task traces; by the
    task's jitted functions, traced once per task object)."""
    fns = compiled(env)
    try:
        return int(jax.eval_shape(fns.features, jax.eval_shape(fns.reset, jax.random.key(0))).shape[0])
    except Exception:      # a task whose reset does not trace
        return int(np.asarray(env.features(env.reset(jax.random.key(0)))).shape[0])


def check_inputs(meta: dict, env: Task, where: str = "the critic") -> None:
    """Raise CriticMismatch when the critic's state features (critic.json's feature_dim) are not the
    task's (`env.features` of a reset state)."""
    mine = feature_dim(env)
    if meta["feature_dim"] != mine:
        raise CriticMismatch(f"{where} takes {meta['feature_dim']} state features, but {env.name} gives {mine} "
                             f"(a critic of another task or of an older version of it); train one for this task")


def check_table(table: np.ndarray, env: Task, path, directory) -> None:
    """CriticMismatch when the embedding table is not (agents, most actions of an agent, d) of `env`."""
    want = (env.n_agents, max(len(env.action_names(i)) for i in range(env.n_agents)))
    if table.ndim != 3 or table.shape[:2] != want:
        raise CriticMismatch(f"{path} holds an action table of shape {table.shape}; {env.name} needs "
                             f"({want[0]} agents, {want[1]} actions, embedding size); {_retrain(directory, env.name)}")
    if not np.isfinite(table).all():
        raise CriticFileError(f"{path} holds NaN or infinite embeddings; {_retrain(directory, env.name)}")


def load(directory: str | os.PathLike, env: Task | None = None, seed: int | None = None) -> Critic:
    """`readjax.critic.load(DIR)` for a directory written by `python -m experiments.train_critic`;
    `load(DIR, seed=i)` loads the i-th critic of a `--seeds K` run (DIR/seed_i, i in 0..K-1).

    With `env`, the critic scores that task object (the planner's own, so both share its compiled
    functions) after checking that it is the task the critic was trained on (CriticMismatch says
    which field differs: task, parameters, actions, agents, features, the embedding table's shape);
    without, the task is made from critic.json. A file that cannot be read (critic.json,
    action_embeddings.npy, params) is a CriticFileError naming it."""
    if seed is not None:
        directory = Path(directory) / f"seed_{int(seed)}"
        if not directory.is_dir():
            raise FileNotFoundError(f"{directory} does not exist: {directory.parent} holds no critic of seed index "
                                    f"{seed} (a --seeds K run writes seed_0 .. seed_K-1)")
    d = Path(directory).absolute()
    meta = read_meta(directory)
    if env is None:
        env = readjax.envs.make(meta["task"], **meta.get("env_params", {}))
    where = f"the critic in {directory}"
    check_task(meta, env, where)
    check_inputs(meta, env, where)
    path = d / "action_embeddings.npy"
    try:
        table = np.load(path, allow_pickle=False)
    except Exception as e:
        raise _damaged(path, directory, e, env.name) from e
    check_table(table, env, path, directory)
    template = model.init_params(env.n_agents, meta["feature_dim"], table.shape[-1],
                                 model.ModelConfig(**meta["model"]))
    path = d / "params"
    try:
        params = checkpoint.load_params(path, template)
    except Exception as e:
        raise _damaged(path, directory, e, env.name) from e
    if not _finite(params):
        raise CriticFileError(f"{path} holds NaN or infinite parameters; {_retrain(directory, env.name)}")
    return Critic(env, params, table, meta["gamma"], meta)

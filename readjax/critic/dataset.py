"""The critic's dataset: per step state features, one action id per agent, reward, done and the
discounted Monte-Carlo return-to-go, saved as one ``.npz`` with its metadata.

Sources: batched rollouts of a behaviour policy (`readjax.critic.collect`) and logged episodes
of LLM planners (`episodes.jsonl` written by `python -m experiments.evaluate`: one JSON object
per episode with ``task`` and ``steps``, each step holding ``features``, ``joint_action`` and
``reward``), so an LLM planner's own data (the paper's mu) can train a critic.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from readjax import jsonio
from readjax.envs.rollout import returns_to_go
from readjax.errors import UserError


class DatasetError(UserError, ValueError):
    """A dataset file that is missing, malformed or does not match the task; the message names the
    file and, for bad values, the first bad row."""


CHECK_ROWS = 1 << 16
FIX = "fix or drop it, or collect fresh data (train_critic without --data)"


def check_rows(features, actions, reward, ret, where: Callable[[int], str], source: str,
               n_actions: Sequence[int] | None = None, feature_dim: int | None = None) -> None:
    """Raise DatasetError at the first row of these arrays that a critic cannot train on: shapes
    that do not agree, a feature, reward or return that is NaN or infinite, an action id outside
    its agent's vocabulary (`n_actions[i]` ids for agent i), or another feature or agent count than
    the task's. `where(row)` names a row (file and row, or file:line and step)."""
    features, actions = np.asarray(features), np.asarray(actions)
    reward, ret = np.asarray(reward), np.asarray(ret)
    n = len(reward)
    if features.ndim != 2 or actions.ndim != 2:
        raise DatasetError(f"{source}: features must be (rows, features) and actions (rows, agents); got "
                           f"{features.shape} and {actions.shape}; {FIX}")
    for name, a in (("features", features), ("actions", actions), ("returns", ret)):
        if a.shape[0] != n:
            raise DatasetError(f"{source}: {n} rewards but {a.shape[0]} rows of {name}; {FIX}")
    if feature_dim is not None and features.shape[1] != feature_dim:
        raise DatasetError(f"{source}: {features.shape[1]} features per row, the task has {feature_dim} "
                           f"(data of another task?); {FIX}")
    if n_actions is not None and actions.shape[1] != len(n_actions):
        raise DatasetError(f"{source}: actions of {actions.shape[1]} agents per row, the task has "
                           f"{len(n_actions)} (data of another task?); {FIX}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise DatasetError(f"{source}: action ids must be integers, got {actions.dtype}; {FIX}")
    for start in range(0, n, CHECK_ROWS):    # in blocks: a large dataset's mask would be a copy of it
        bad = ~np.isfinite(features[start:start + CHECK_ROWS])
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise DatasetError(f"{where(start + int(row))}: feature column {col} is {features[start + row, col]} "
                               f"(features must be finite numbers); {FIX}")
    for name, a in (("reward", reward), ("return", ret)):
        bad = ~np.isfinite(a)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DatasetError(f"{where(row)}: the {name} is {a[row]} (it must be a finite number); {FIX}")
    if n_actions is None and len(actions) and actions.min() < 0:
        row, agent = np.argwhere(actions < 0)[0]
        raise DatasetError(f"{where(int(row))}: agent {agent}'s action id {actions[row, agent]} is negative; {FIX}")
    if n_actions is not None:
        limit = np.asarray(n_actions)[None]
        bad = (actions < 0) | (actions >= limit)
        if bad.any():
            row, agent = np.argwhere(bad)[0]
            raise DatasetError(f"{where(int(row))}: agent {agent}'s action id {actions[row, agent]} is outside its "
                               f"{n_actions[agent]} actions (ids 0..{n_actions[agent] - 1}); {FIX}")


def collected_episodes(path: str | os.PathLike) -> int | None:
    """The behaviour policy's collected episodes of the dataset saved at `path` (the expert part's in
    a mix), read from its metadata alone; None when there is no such file, it cannot be read, or its
    data were not collected by `readjax.critic.collect` (logged LLM episodes)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error):
        return None
    part = meta.get("parts", {}).get("expert") if isinstance(meta, dict) and "mix" in meta else meta
    collected = isinstance(part, dict) and "random_start" in part and isinstance(part.get("episodes"), int)
    return part["episodes"] if collected else None


def _logged_episodes(path: Path, task: str | None, arms: bool | None):
    """(line number, episode record) of each line of an episodes.jsonl that `Dataset.from_episodes`
    reads: of `task` when given, run with (without) the arms when `arms` is True (False), not
    recorded as incomplete (`"complete": false`: its queries failed for server reasons, so its
    actions are not the planner's)."""
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                ep = json.loads(line)
                if task is not None and ep.get("task") != task:
                    continue
                if arms is not None and bool(ep.get("arms", False)) != arms:
                    continue
                if ep.get("complete") is False:     # evaluate's incomplete episode: rerun, not data
                    continue
            except (json.JSONDecodeError, AttributeError) as e:
                raise DatasetError(f"{path}:{lineno}: not a logged episode ({type(e).__name__}: {e})") from e
            yield lineno, ep


def _episode_rows(ep: dict, where: str, reward_scale: float, n_actions, feature_dim):
    """One logged episode's (features, int32 joint actions, scaled rewards), checked (`check_rows`);
    None for an episode of no steps. `where` names its line in errors."""
    try:
        steps = ep["steps"]
        f = np.asarray([s["features"] for s in steps], np.float32)
        a = np.asarray([s["joint_action"] for s in steps])
        r = np.asarray([s["reward"] for s in steps], np.float32) * reward_scale
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise DatasetError(f"{where}: not a logged episode ({type(e).__name__}: {e})") from e
    if not len(steps):
        return None
    if f.ndim != 2 or a.ndim != 2:
        raise DatasetError(f"{where}: every step needs a list of features and a joint_action "
                           f"list (got features {f.shape}, joint actions {a.shape})")
    if a.dtype.kind == "f" and np.isfinite(a).all() and (a == np.round(a)).all():
        a = a.astype(np.int64)      # ids written as 3.0
    if a.dtype.kind not in "iu":
        raise DatasetError(f"{where}: joint_action ids must be integers, got {a.dtype} values; {FIX}")
    check_rows(f, a, r, r, lambda step: f"{where} (step {step})", where, n_actions, feature_dim)
    return f, a.astype(np.int32), r


def _check_same_shapes(path: Path, feats: list, acts: list, lines: list) -> None:
    """Every episode with the first one's features and agents per step (checked after reading all
    of them: a line that cannot be read is named first)."""
    for f, a, line in zip(feats, acts, lines):
        if f.shape[1] != feats[0].shape[1] or a.shape[1] != acts[0].shape[1]:
            raise DatasetError(f"{path}:{int(line[0])}: {f.shape[1]} features and {a.shape[1]} agents per step, "
                               f"the first episode (line {int(lines[0][0])}) has {feats[0].shape[1]} and "
                               f"{acts[0].shape[1]} (episodes of several tasks? pass the task)")


@dataclasses.dataclass
class Dataset:
    features: np.ndarray   # (N, F) float32
    actions: np.ndarray    # (N, n_agents) int32
    reward: np.ndarray     # (N,) float32, already scaled for the critic
    done: np.ndarray       # (N,) bool: the episode ended after this step
    ret: np.ndarray        # (N,) float32 discounted return-to-go from this step
    episode: np.ndarray    # (N,) int32 episode index (for train / held-out splits by episode)
    meta: dict[str, Any]   # task, behaviour, gamma, counts, ...
    source: str | None = dataclasses.field(default=None, compare=False)   # the file it was read from

    def __len__(self) -> int:
        return len(self.reward)

    def validate(self, n_actions: Sequence[int] | None = None, feature_dim: int | None = None) -> "Dataset":
        """Check that a critic can train on this data (see `check_rows`; also: at least one row and one
        episode, one reward, done flag and episode id per row); raise DatasetError naming the file and
        the first bad row. `n_actions` (each agent's number of actions) and `feature_dim` are the
        task's; without them only what needs no task is checked. Returns the dataset."""
        source = self.source or "the dataset"
        if len(self) == 0:
            raise DatasetError(f"{source} holds no rows (no steps, no episodes); collect data or pass other --data")
        for name in ("done", "episode"):
            if np.shape(getattr(self, name)) != (len(self),):
                raise DatasetError(f"{source}: {len(self)} rewards but {np.shape(getattr(self, name))} {name} "
                                   f"values; {FIX}")
        check_rows(self.features, self.actions, self.reward, self.ret, lambda row: f"{source}: row {row}",
                   source, n_actions, feature_dim)
        return self

    def check_split(self, held_out: float) -> "Dataset":
        """DatasetError when `split(held_out)` would leave no episode to train on."""
        n = len(np.unique(self.episode))
        if max(1, int(round(held_out * n))) >= n:
            raise DatasetError(f"{self.source or 'the dataset'} holds {n} episode(s): the held-out split "
                               f"(--held-out {held_out:g} of the episodes, at least one) leaves none to train on; "
                               f"give more episodes or a smaller --held-out")
        return self

    def split(self, held_out: float, seed: int = 0) -> tuple["Dataset", "Dataset"]:
        """Split by whole episodes, so held-out steps come from episodes never trained on."""
        episodes = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        test_eps = rng.choice(episodes, size=max(1, int(round(held_out * len(episodes)))), replace=False)
        test = np.isin(self.episode, test_eps)
        return self._subset(~test), self._subset(test)

    def sample(self, rows: int, seed: int = 0) -> "Dataset":
        """At most `rows` rows drawn uniformly without replacement (all of them when fewer), in order."""
        if len(self) <= rows:
            return self
        mask = np.zeros(len(self), bool)
        mask[np.random.default_rng(seed).choice(len(self), rows, replace=False)] = True
        return self._subset(mask)

    def _subset(self, mask) -> "Dataset":
        return Dataset(self.features[mask], self.actions[mask], self.reward[mask], self.done[mask],
                       self.ret[mask], self.episode[mask], dict(self.meta, steps=int(mask.sum())), self.source)

    def save(self, path: str | os.PathLike) -> str:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, features=self.features, actions=self.actions, reward=self.reward, done=self.done,
                            ret=self.ret, episode=self.episode, meta=np.array(jsonio.dumps(self.meta, indent=None)))
        os.replace(tmp, path)
        self.source = str(path)
        return str(path)

    def save_in_background(self, path: str | os.PathLike) -> Future:
        """`save` on a thread of its own, so that training starts meanwhile (compressing 1.9M
        Overcooked rows took 12.3 s of a cold critic's run on an H200); the file appears whole (a
        rename) when it is done, and a run stopped before that collects again. The future's
        result is the path; `source` is the path at once."""
        self.source = str(path)
        pool = ThreadPoolExecutor(1, thread_name_prefix="dataset-save")
        future = pool.submit(self.save, path)
        pool.shutdown(wait=False)
        return future

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Dataset":
        """The dataset saved at `path`, checked (`validate`, without the task's sizes)."""
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"no dataset at {path} (check the --data path)")
        if path.suffix == ".jsonl":
            raise DatasetError(f"{path} is logged episodes: use Dataset.from_episodes(path, gamma=...)")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = cls(z["features"], z["actions"], z["reward"], z["done"], z["ret"], z["episode"],
                           json.loads(str(z["meta"])), source=str(path))
        except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
            raise DatasetError(f"{path} is not a readjax dataset or is damaged ({type(e).__name__}: {e}); "
                               f"save it again, or delete it to collect fresh data") from e
        if not isinstance(data.meta, dict):
            raise DatasetError(f"{path} is not a readjax dataset (its meta is not a JSON object)")
        return data.validate()

    @classmethod
    def concatenate(cls, parts: list["Dataset"]) -> "Dataset":
        if not parts:
            raise DatasetError("no datasets given")
        if len({p.features.shape[1] for p in parts}) > 1 or len({p.actions.shape[1] for p in parts}) > 1:
            shapes = ", ".join(f"{p.source or 'dataset'}: {p.features.shape[1]} features, {p.actions.shape[1]} agents"
                               for p in parts)
            raise DatasetError(f"datasets of different tasks (feature or agent counts differ) cannot be joined ({shapes})")
        if len(parts) == 1:
            return parts[0]
        offset, episodes = 0, []
        for p in parts:
            episodes.append(p.episode + offset)
            offset += int(p.episode.max()) + 1 if len(p) else 0
        meta = dict(parts[0].meta, sources=[p.meta for p in parts], steps=sum(len(p) for p in parts),
                    episodes=offset)
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("features", "actions", "reward", "done", "ret")), np.concatenate(episodes), meta,
                   " + ".join(str(p.source) for p in parts) if all(p.source for p in parts) else None)

    @classmethod
    def from_episodes(cls, path: str | os.PathLike, gamma: float, reward_scale: float = 1.0,
                      task: str | None = None, n_actions: Sequence[int] | None = None,
                      feature_dim: int | None = None, arms: bool | None = None) -> "Dataset":
        """Logged LLM episodes (`episodes.jsonl`); lines of other tasks are skipped when `task` is given,
        those run with (without) the robot arms when `arms` is False (True; a record without "arms"
        ran without them), and so are episodes that evaluate recorded as incomplete (`"complete": false`: their queries
        failed for server reasons, so their actions are not the planner's).
        Each episode is checked as it is read (`check_rows`, with the task's `n_actions` and
        `feature_dim` when given): a DatasetError names the line and the step."""
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"no episodes file at {path}")
        feats, acts, rews, dones, eps, lines = [], [], [], [], [], []
        for lineno, ep in _logged_episodes(path, task, arms):
            rows = _episode_rows(ep, f"{path}:{lineno}", reward_scale, n_actions, feature_dim)
            if rows is None:
                continue
            f, a, r = rows
            d = np.zeros(len(r), bool)
            d[-1] = True
            feats.append(f), acts.append(a), rews.append(r), dones.append(d)
            eps.append(np.full(len(r), len(eps), np.int32))
            lines.append(np.full(len(r), lineno))
        n_eps = len(eps)
        if not n_eps:
            raise DatasetError(f"{path} holds no episodes" + (f" of task {task}" if task else "")
                               + ("" if arms is None else f" run {'with' if arms else 'without'} the robot arms"
                                  f" (evaluate --arms {str(arms).lower()})"))
        _check_same_shapes(path, feats, acts, lines)
        reward, done = np.concatenate(rews), np.concatenate(dones)
        meta = dict(task=task, behavior="logged", source=str(path), gamma=gamma, reward_scale=reward_scale,
                    episodes=n_eps, steps=int(len(reward)))
        ret = np.asarray(returns_to_go(reward, done, gamma), np.float32)
        if not np.isfinite(ret).all():     # finite rewards whose discounted sum overflows float32
            row = int(np.flatnonzero(~np.isfinite(ret))[0])
            line = int(np.concatenate(lines)[row])
            raise DatasetError(f"{path}:{line}: the return-to-go overflows ({ret[row]}): the rewards are too large; "
                               f"{FIX}")
        return cls(np.concatenate(feats), np.concatenate(acts), reward, done, ret, np.concatenate(eps), meta,
                   source=str(path))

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
from pathlib import Path
from typing import Any

import numpy as np

from readjax.errors import UserError

from readjax.envs.rollout import returns_to_go


class DatasetError(UserError, ValueError):
    """A dataset file that is missing, malformed or does not match the task."""


@dataclasses.dataclass
class Dataset:
    features: np.ndarray   # (N, F) float32
    actions: np.ndarray    # (N, n_agents) int32
    reward: np.ndarray     # (N,) float32, already scaled for the critic
    done: np.ndarray       # (N,) bool: the episode ended after this step
    ret: np.ndarray        # (N,) float32 discounted return-to-go from this step
    episode: np.ndarray    # (N,) int32 episode index (for train / held-out splits by episode)
    meta: dict[str, Any]   # task, behaviour, gamma, counts, ...

    def __len__(self) -> int:
        return len(self.reward)

    def split(self, held_out: float, seed: int = 0) -> tuple["Dataset", "Dataset"]:
        """Split by whole episodes, so held-out steps come from episodes never trained on."""
        episodes = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        test_eps = rng.choice(episodes, size=max(1, int(round(held_out * len(episodes)))), replace=False)
        test = np.isin(self.episode, test_eps)
        return self._subset(~test), self._subset(test)

    def _subset(self, mask) -> "Dataset":
        return Dataset(self.features[mask], self.actions[mask], self.reward[mask], self.done[mask],
                       self.ret[mask], self.episode[mask], dict(self.meta, steps=int(mask.sum())))

    def save(self, path: str | os.PathLike) -> str:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, features=self.features, actions=self.actions, reward=self.reward, done=self.done,
                            ret=self.ret, episode=self.episode, meta=np.array(json.dumps(self.meta)))
        os.replace(tmp, path)
        return str(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Dataset":
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"no dataset at {path}")
        if path.suffix == ".jsonl":
            raise DatasetError(f"{path} is logged episodes: use Dataset.from_episodes(path, gamma=...)")
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["features"], z["actions"], z["reward"], z["done"], z["ret"], z["episode"],
                           json.loads(str(z["meta"])))
        except (KeyError, ValueError, OSError) as e:
            raise DatasetError(f"{path} is not a readjax dataset ({e})") from e

    @classmethod
    def concatenate(cls, parts: list["Dataset"]) -> "Dataset":
        if len({p.features.shape[1] for p in parts}) > 1 or len({p.actions.shape[1] for p in parts}) > 1:
            raise DatasetError("datasets of different tasks (feature or agent counts differ) cannot be joined")
        offset, episodes = 0, []
        for p in parts:
            episodes.append(p.episode + offset)
            offset += int(p.episode.max()) + 1 if len(p) else 0
        meta = dict(parts[0].meta, sources=[p.meta for p in parts], steps=sum(len(p) for p in parts),
                    episodes=offset)
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("features", "actions", "reward", "done", "ret")), np.concatenate(episodes), meta)

    @classmethod
    def from_episodes(cls, path: str | os.PathLike, gamma: float, reward_scale: float = 1.0,
                      task: str | None = None) -> "Dataset":
        """Logged LLM episodes (`episodes.jsonl`); lines of other tasks are skipped when `task` is given."""
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"no episodes file at {path}")
        feats, acts, rews, dones, eps = [], [], [], [], []
        n_eps = 0
        with open(path) as fh:
            for lineno, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                try:
                    ep = json.loads(line)
                    if task is not None and ep.get("task") != task:
                        continue
                    steps = ep["steps"]
                    f = np.asarray([s["features"] for s in steps], np.float32)
                    a = np.asarray([s["joint_action"] for s in steps], np.int32)
                    r = np.asarray([s["reward"] for s in steps], np.float32) * reward_scale
                except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
                    raise DatasetError(f"{path}:{lineno}: not a logged episode ({e})") from e
                if not len(steps):
                    continue
                d = np.zeros(len(steps), bool)
                d[-1] = True
                feats.append(f), acts.append(a), rews.append(r), dones.append(d)
                eps.append(np.full(len(steps), n_eps, np.int32))
                n_eps += 1
        if not n_eps:
            raise DatasetError(f"{path} holds no episodes" + (f" of task {task}" if task else ""))
        reward, done = np.concatenate(rews), np.concatenate(dones)
        meta = dict(task=task, behavior="logged", source=str(path), gamma=gamma, reward_scale=reward_scale,
                    episodes=n_eps, steps=int(len(reward)))
        return cls(np.concatenate(feats), np.concatenate(acts), reward, done,
                   np.asarray(returns_to_go(reward, done, gamma)), np.concatenate(eps), meta)

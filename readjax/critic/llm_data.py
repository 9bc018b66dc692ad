"""The critic's data from the LLM policy (the paper's appendix F) and its mixes with the expert's
(Table 7).

Appendix F collects the critic's data with an "LLM policy": ReAd-J with ReAd's feedback replaced by
physical verification and only the previous round of history (the planner `llm-policy`), started
from resets to states the LLM would not reach, every transition (s_t, a_t, r_t) stored.
`collect_episodes` runs its episodes through a caller's `run(seed, start)` (train_critic passes the
planning layer's episode runner, so this layer imports no planner) and appends each record to a
JSONL file as it finishes, with the writer of every episodes.jsonl line (`jsonio.append_line`, which
`readjax.planning.episode_log` reads back): a stopped collection resumes without rerunning finished
episodes.
Starts mirror `collect.behavior_starts`: a fraction `random_start` of the episodes begins in
`env.reset_random`, the rest in `env.reset`. `Dataset.from_episodes` turns the file into rows.

The ranking check's episodes (`CHECK_FIRST`): more episodes of the same policy, numbered from
CHECK_FIRST (seeds and starts of their own, never in the data), logged to a file of their own;
`replay_states` re-simulates them from their starts and logged joint actions into the states the
LLM policy was in, which the critic is gated on (readjax.critic.ranking, `logged_label_set`).

`mix` combines datasets by shares of their SAMPLE (transition) counts: the total is the largest
number both parts can fill at their shares without repeating a sample, each part's rows drawn
uniformly without replacement (a row keeps the return-to-go of its whole episode, so every kept
row is still a Monte-Carlo sample of its policy's Q).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Iterable

import jax
import numpy as np

from readjax import jsonio
from readjax.critic.dataset import Dataset
from readjax.envs.base import Task
from readjax.envs.compiled import compiled
from readjax.errors import UserError
from readjax.progress import bar as progress_bar

PARTS = ("llm", "expert")
SEED_BASE = 1_000_000       # LLM-policy episode seeds: SEED_BASE * (seed + 1) + i, apart from evaluate's 0..N
CHECK_FIRST = 500_000       # the ranking check's episodes: i = CHECK_FIRST + j (the data's are i < CHECK_FIRST)
ATOL = 2e-6                 # a replayed state's features against the logged ones (rounded to 6 decimals)
MIX_RULE = ("total = the largest sample count that every part with a share can fill without repeating a sample "
            "(min over parts of available * 100 / share); each part's rows drawn uniformly without replacement")


def parse_mix(text: str) -> dict[str, int]:
    """`llm:X,expert:Y` -> {"llm": X, "expert": Y}: whole percentages of the samples, summing to 100
    (a part left out is 0). UserError, one line, for anything else."""
    shares: dict[str, int] = {}
    for item in text.split(","):
        name, sep, value = item.strip().partition(":")
        if name not in PARTS:
            raise UserError(f"--mix {text!r}: unknown part {name!r}; the parts are {', '.join(PARTS)} "
                            f"(e.g. --mix llm:50,expert:50)")
        if name in shares:
            raise UserError(f"--mix {text!r}: {name} is given twice")
        if not sep or not value.strip().isdigit():
            raise UserError(f"--mix {text!r}: {name}'s share must be a whole percentage, e.g. {name}:50")
        shares[name] = int(value)
    if sum(shares.values()) != 100:
        raise UserError(f"--mix {text!r}: the shares sum to {sum(shares.values())}, not 100 (they are percentages "
                        f"of the samples)")
    return {p: shares.get(p, 0) for p in PARTS}


def episode_seed(seed: int, i: int) -> int:
    return SEED_BASE * (seed + 1) + i


def start_state(env: Task, key: jax.Array, i: int, random_start: float) -> Any | None:
    """Episode `i`'s start: a `reset_random` state with probability `random_start` (`behavior_starts`'s
    rule, drawn from `fold_in(key, i)`), else None (the runner's `env.reset`)."""
    k_start, k_which = jax.random.split(jax.random.fold_in(key, i))
    if float(jax.random.uniform(k_which)) < random_start:
        return compiled(env).reset_random(k_start)
    return None


def collect_episodes(env: Task, path: str | os.PathLike, episodes: int, run: Callable[[int, Any], dict],
                     key: jax.Array, random_start: float, seed: int = 0, done: Iterable[int] = (),
                     progress: bool = False, first: int = 0) -> int:
    """Run the LLM policy's episodes first..first+`episodes`-1 (seeds `episode_seed(seed, i)`) whose
    seed is not in `done`, each by `run(seed, start)` from `start_state`, appending each record to
    `path` as it finishes. Returns how many ran."""
    path, done = Path(path), set(done)
    todo = [i for i in range(first, first + episodes) if episode_seed(seed, i) not in done]
    what = "LLM-policy episodes" if first < CHECK_FIRST else "LLM-policy check episodes"
    for i in progress_bar(what, len(todo), unit="episode", enabled=progress, iterable=todo):
        jsonio.append_line(path, run(episode_seed(seed, i), start_state(env, key, i, random_start)))
    return len(todo)


def replay_states(env: Task, records: list[dict], key: jax.Array, random_start: float, seed: int = 0) -> list:
    """The state before every logged step of `records` (episodes of `collect_episodes` with these
    `key`, `random_start` and `seed`), re-simulated from each episode's start (`start_state` of its
    index, or `env.reset` of its seed) with the task's episode step (`compiled(env).step_one`, as the
    episode runner stepped it). ValueError where a replayed state's features differ from the logged
    ones by more than ATOL (the log is not of this task, key or start mix)."""
    fns, states = compiled(env), []
    for r in records:
        i = int(r["seed"]) - episode_seed(seed, 0)
        start = start_state(env, key, i, random_start)
        if (start is None) != (r.get("start", "reset") == "reset"):
            raise ValueError(f"episode seed {r['seed']}: logged start {r.get('start')!r}, this key and "
                             f"--random-start {random_start:g} draw the other kind")
        state = env.reset(jax.random.key(int(r["seed"]))) if start is None else start
        for s in r["steps"]:
            f = np.asarray(fns.features(state))
            if not np.allclose(f, s["features"], atol=ATOL, rtol=0):
                raise ValueError(f"episode seed {r['seed']} step {s['t']}: the replayed state's features differ from "
                                 f"the logged ones by {np.abs(f - np.asarray(s['features'])).max():.3g}")
            states.append(state)
            state = fns.step_one(state, np.asarray(s["joint_action"], np.int32))[0]
    return states


def totals(records: list[dict]) -> dict:
    """What collecting `records` (the episodes the dataset holds) cost and found: queries, tokens
    (`tokens` = prompt + completion, the paper's "tokens for training Q"), successes, random starts."""
    prompt = sum(int(r["prompt_tokens"]) for r in records)
    completion = sum(int(r["completion_tokens"]) for r in records)
    return {"episodes": len(records), "random_starts": sum(r.get("start") == "random" for r in records),
            "success_rate": float(np.mean([r["success"] for r in records])) if records else None,
            "nq": sum(int(r["nq"]) for r in records), "cache_hits": sum(int(r["cache_hits"]) for r in records),
            "prompt_tokens": prompt, "completion_tokens": completion, "tokens": prompt + completion}


def _rows(data: Dataset, idx: np.ndarray) -> Dataset:
    return Dataset(data.features[idx], data.actions[idx], data.reward[idx], data.done[idx], data.ret[idx],
                   data.episode[idx], dict(data.meta, steps=int(len(idx))), data.source)


def mix(parts: dict[str, Dataset], shares: dict[str, int], seed: int = 0) -> Dataset:
    """`parts` subsampled to `shares` (percent) of one total by sample count (the module's rule) and
    joined; meta["mix"] records the asked and realised shares, the samples and the rule."""
    used = [p for p in PARTS if shares.get(p)]
    missing = [p for p in used if p not in parts or not len(parts[p])]
    if missing:
        raise ValueError(f"mix: no data for the part(s) {', '.join(missing)} with a share")
    total = min(len(parts[p]) * 100 // shares[p] for p in used)
    rng = np.random.default_rng(seed)
    counts = {p: min(len(parts[p]), round(total * shares[p] / 100)) for p in used}
    chosen = [_rows(parts[p], np.sort(rng.choice(len(parts[p]), counts[p], replace=False))) for p in used]
    data = Dataset.concatenate(chosen)
    n = len(data)
    data.meta = dict(data.meta, steps=n, episodes=int(len(np.unique(data.episode))), behavior="mix" if len(used) > 1 else parts[used[0]].meta.get("behavior"),
                     mix={"asked": {p: shares.get(p, 0) for p in PARTS},
                          "samples": {p: counts.get(p, 0) for p in PARTS},
                          "realised": {p: round(100 * counts.get(p, 0) / n, 3) for p in PARTS},
                          "available": {p: len(parts[p]) for p in parts}, "rule": MIX_RULE},
                     parts={p: parts[p].meta for p in used})
    data.meta.pop("sources", None)
    return data


def check_episodes(n: int, held_out: float, flag: str) -> None:
    """UserError when `n` episodes leave none to train on after the held-out split."""
    if max(1, int(round(held_out * n))) >= n:
        raise UserError(f"{flag} {n}: the held-out split (--held-out {held_out:g} of the episodes, at least one) "
                        f"would leave none to train on; collect more episodes")


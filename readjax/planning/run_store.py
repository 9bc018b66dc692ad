"""The run store of an evaluation: the folder (`--out`) that holds one run's episodes.jsonl, its
identity (run.json), the config that created it (config.json), every invocation
(invocations.jsonl) and the lock that keeps one process per folder (.lock, flock).

A run is its result-affecting config (`RUN_IDENTITY`, and a fingerprint of each critic used,
`critic_fingerprint`). A folder holding a run of another identity is refused (`conflicts`,
`choose_run`), or the run goes to folder/run-N beside it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import os
import re
import socket
import sys
import tempfile
from contextlib import ExitStack
from pathlib import Path

from readjax import jsonio
from readjax.config import flag, lazy_import
from readjax.errors import UserError
from readjax.planning import episode_log
from readjax.planning.episode_log import EPISODES

# Imported at its first use: it imports jax (seconds), which a command's --help does not need.
prompts = lazy_import("readjax.planning.prompts")

RUN, LOCK = "run.json", ".lock"
CRITIC_FILES = ("critic.json", "action_embeddings.npy", "params")    # what a critic scores with
# The fields that decide an episode's result: equal in every episode of a run (OUT/run.json).
# Critics are in a run's identity too, by content (`critic_fingerprint`), per task.
RUN_IDENTITY = ("llm", "base_url", "temperature", "max_tokens", "top_p", "constrain", "threshold", "fallback", "max_replans",
                "disturb_at", "max_failed_fraction", "arms")
# Identity fields newer than the first run.json: a run recorded without one ran with this value.
IDENTITY_ADDED = {"max_tokens": None, "top_p": None, "prompt_version": 1, "arms": False, "fallback": "best"}
_MISSING = object()


def run_identity(cfg) -> dict:
    """The `RUN_IDENTITY` fields of an evaluation config, and the prompts' version."""
    ident = {k: getattr(cfg, k) for k in RUN_IDENTITY}
    ident["prompt_version"] = prompts.PROMPT_VERSION      # not a flag: what the prompts say
    if ident["base_url"]:
        ident["base_url"] = ident["base_url"].rstrip("/")
    return ident


def critic_fingerprint(directory: str | os.PathLike) -> str:
    """sha256 over a critic's files (critic.json, action_embeddings.npy, every file under params/):
    retraining into the same directory changes it, copying the directory does not."""
    d = Path(directory)
    h = hashlib.sha256()
    for name in CRITIC_FILES:
        p = d / name
        files = sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else [p] if p.is_file() else []
        for f in files:
            h.update(f"{f.relative_to(d).as_posix()}\0{f.stat().st_size}\0".encode())
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
    return h.hexdigest()


def critic_record(directory: str | os.PathLike) -> dict:
    """How run.json names a critic: its resolved directory and `critic_fingerprint`."""
    return {"dir": str(Path(directory).resolve()), "sha256": critic_fingerprint(directory)}


# ------------------------------------------------------------------ the lock
def _why(e: OSError) -> str:
    return e.strerror or type(e).__name__


def lock(folder: Path, stack: ExitStack) -> None:
    """Create `folder`, check it is writable and hold folder/.lock (flock) until `stack` closes."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--out {folder}: cannot create that folder ({_why(e)}); pass a folder you can write to") from None
    fh = None
    try:
        fh = open(folder / LOCK, "a+")
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        if fh is not None:
            fh.close()
        raise UserError(f"--out {folder}: cannot write in that folder ({_why(e)}); pass a folder you can write to") from None
    _flock(folder, fh)
    stack.callback(fh.close)         # closing releases the lock
    fh.seek(0)
    fh.truncate()
    fh.write(jsonio.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": episode_log.now(),
                            "argv": sys.argv}, indent=None) + "\n")
    fh.flush()


def _flock(folder: Path, fh) -> None:
    """Take the lock file `fh` of `folder`, or close it and raise a UserError naming the holder."""
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        text = fh.read()
        fh.close()
        try:
            h = json.loads(text)
            holder = f"pid {h['pid']} on {h['host']}, started {h['started']}"
        except (ValueError, KeyError, TypeError):
            holder = "its pid is not written yet"
        raise UserError(f"--out {folder} is in use by another evaluate ({holder}): wait for it to finish, "
                        f"or pass another --out") from None
    except OSError as e:
        fh.close()
        raise UserError(f"--out {folder}: cannot lock {folder / LOCK} ({_why(e)}); pass a folder on a local disk") from None


# ------------------------------------------------------------------ run identity
def _has_episodes(folder: Path) -> bool:
    return episode_log.has_episodes(folder / EPISODES)


def read_run(folder: Path):
    """run.json's content; None when there is none; "unreadable" when it is not a run record."""
    p = folder / RUN
    if not p.exists():
        return None
    try:
        run = json.loads(p.read_text())
        if isinstance(run, dict) and isinstance(run.get("identity"), dict) and isinstance(run.get("critics", {}), dict):
            return run
    except (OSError, ValueError):
        pass
    return "unreadable"


def _show(v) -> str:
    return "unset" if v is None else repr(v)


def conflicts(folder: Path, ident: dict, critics: dict) -> list[str]:
    """What differs between the run in `folder` and this one (empty: the folder can take it, as a
    continuation, or because it holds no episodes yet)."""
    if not _has_episodes(folder):
        return []
    run = read_run(folder)
    if run is None:
        return [f"its {EPISODES} was written before runs recorded their config (no {RUN})"]
    if run == "unreadable":
        return [f"its {RUN} is damaged"]
    old = {**IDENTITY_ADDED, **run["identity"]}
    diffs = [f"{flag(k) if k in RUN_IDENTITY else k} {_show(old.get(k))} there, {_show(ident.get(k))} here"
             for k in dict.fromkeys(list(ident) + list(old)) if old.get(k, _MISSING) != ident.get(k, _MISSING)]
    for task, c in critics.items():
        was = run.get("critics", {}).get(task)
        if isinstance(was, dict) and was.get("sha256") != c["sha256"]:
            same = " (retrained into the same folder?)" if was.get("dir") == c["dir"] else ""
            diffs.append(f"--critic for {task}: other critic files there ({was.get('dir')}, sha256 "
                         f"{str(was.get('sha256'))[:12]}) than here ({c['dir']}, sha256 {c['sha256'][:12]}){same}")
    return diffs


def choose_run(out: Path, ident: dict, critics: dict, new_run: bool) -> Path:
    """The folder of this invocation's run: `out` when it holds no run or one of this config; else,
    with `new_run`, the first out/run-N of this config or the next new out/run-N; else a UserError
    naming what differs."""
    diffs = conflicts(out, ident, critics)
    if not diffs:
        return out
    numbered = sorted((int(m.group(1)), p) for p in out.iterdir()
                      if p.is_dir() and (m := re.fullmatch(r"run-(\d+)", p.name)))
    match = next((p for _, p in numbered if not conflicts(p, ident, critics)), None)
    target = match or out / f"run-{max([n for n, _ in numbered], default=1) + 1}"
    if new_run:
        return target
    resume = match is not None and _has_episodes(match)
    raise UserError(f"--out {out} holds a run of another config ({'; '.join(diffs)}); its episodes, config.json "
                    f"and summary are kept as they are. Pass --new-run true to {'resume' if resume else 'start'} "
                    f"this config's run in {target} beside it, or pass another --out")


def record_run(folder: Path, cfg, ident: dict, critics: dict, alphas: dict | None = None) -> None:
    """run.json (identity and critics) and config.json (the dataclass `cfg`) when the run starts
    (a folder without episodes takes this config); later only a critic of a task new to the run is
    added. Every invocation is appended to invocations.jsonl. `alphas`: each ReAd task's starting
    alpha and its source, kept in run.json's "alpha" (it follows from the identity and critics)."""
    run = read_run(folder)
    if not _has_episodes(folder) or not isinstance(run, dict):
        _start_run(folder, cfg, ident, critics, alphas)
    else:
        new = {t: c for t, c in critics.items() if t not in run.get("critics", {})}
        new_alphas = {t: a for t, a in (alphas or {}).items() if t not in run.get("alpha", {})}
        if new or new_alphas:
            run.setdefault("critics", {}).update(new)
            if new_alphas:
                run.setdefault("alpha", {}).update(new_alphas)
            jsonio.save_json(folder / RUN, run)
    with open(folder / "invocations.jsonl", "a") as fh:
        fh.write(jsonio.dumps({"started": episode_log.now(), "pid": os.getpid(), "host": socket.gethostname(),
                                "config": dataclasses.asdict(cfg), "alpha": alphas or {}}, indent=None) + "\n")


def _start_run(folder: Path, cfg, ident: dict, critics: dict, alphas: dict | None) -> None:
    run = {"identity": ident, "critics": dict(critics), "created": episode_log.now(),
           "identity_fields": list(RUN_IDENTITY),
           "note": "a rerun into this folder with another identity or critic is refused (experiments.evaluate)"}
    if alphas:
        run["alpha"] = dict(alphas)
    jsonio.save_json(folder / RUN, run)
    jsonio.save_json(folder / "config.json", dataclasses.asdict(cfg))

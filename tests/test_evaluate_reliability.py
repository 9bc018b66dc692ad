"""`experiments.evaluate` never reports a silently wrong result: one test per finding.

Most run the SIMULATED noisy-oracle (Central Plan, cramped_room: an episode takes milliseconds);
the outage runs against tests/llm_servers.py's FaultServer on 127.0.0.1.
"""

import dataclasses
import inspect
import itertools
import json
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from experiments import evaluate
from llm_servers import FaultServer
from readjax.errors import UserError
from readjax.planning import episode_log, evaluation, run_store, summary

TASK = "overcooked/cramped_room"
REPO = Path(__file__).resolve().parents[1]


def _cfg(out, **kw):
    base = dict(task=(TASK,), method=("central",), llm="noisy-oracle", seeds=2, out=str(out), progress=False)
    base.update(kw)
    return evaluation.EvaluateConfig(**base)


def _lines(path):
    return [line for line in Path(path).read_text().splitlines() if line.strip()]


def _strict(text):
    """json.loads that refuses NaN / Infinity (what every other JSON reader does)."""
    def bad(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=bad)


# ------------------------------------------------------------------ 1. resume checks the config
@pytest.mark.slow       # 10 s on the 2-core CPU: the full suite only
def test_a_rerun_with_another_config_is_refused_or_runs_beside_the_first(tmp_path):
    cfg = _cfg(tmp_path)
    evaluation.run(cfg)
    config = (tmp_path / "config.json").read_text()
    summary = (tmp_path / "summary.json").read_text()
    for change, flag in [(dict(max_replans=2), "--max-replans"), (dict(threshold=0.5), "--threshold"),
                         (dict(temperature=0.5), "--temperature"), (dict(base_url="http://127.0.0.1:1/v1"), "--base-url"),
                         (dict(disturb_at=3), "--disturb-at"), (dict(max_failed_fraction=0.5), "--max-failed-fraction"),
                         (dict(llm="noisy-oracle:eps=0.1"), "--llm")]:
        with pytest.raises(UserError, match=f"holds a run of another config.*{flag}.*--new-run true"):
            evaluation.run(dataclasses.replace(cfg, **change))
    # Nothing of the first run was touched: its episodes, config and summary.
    assert len(_lines(tmp_path / "episodes.jsonl")) == 2
    assert (tmp_path / "config.json").read_text() == config and (tmp_path / "summary.json").read_text() == summary
    # What is not the identity: more seeds, another concurrency, timeout and retries continue the run.
    rows = evaluation.run(dataclasses.replace(cfg, seeds=3, concurrency=2, llm_timeout=5.0, llm_retries=0))
    assert rows[0]["seeds"] == 3 and len(_lines(tmp_path / "episodes.jsonl")) == 3
    assert (tmp_path / "config.json").read_text() == config
    # --new-run true: beside it in run-2; the same command again resumes run-2, never the first run.
    other = dataclasses.replace(cfg, max_replans=2, new_run=True)
    rows = evaluation.run(other)
    run2 = tmp_path / "run-2"
    assert rows[0]["seeds"] == 2 and len(_lines(run2 / "episodes.jsonl")) == 2
    assert json.loads((run2 / "config.json").read_text())["max_replans"] == 2
    assert json.loads((run2 / "run.json").read_text())["identity"]["max_replans"] == 2
    evaluation.run(other)
    assert len(_lines(run2 / "episodes.jsonl")) == 2 and not (tmp_path / "run-3").exists()
    assert len(_lines(tmp_path / "episodes.jsonl")) == 3 and (tmp_path / "config.json").read_text() == config
    with pytest.raises(UserError, match="resume this config's run in .*run-2"):
        evaluation.run(dataclasses.replace(other, new_run=False))


@pytest.mark.slow       # 25 s on the 2-core CPU: the full suite only
def test_a_critic_retrained_into_the_same_folder_is_another_run(tmp_path):
    from experiments import train_critic
    critic = tmp_path / "critic"
    train_critic.main(["--task", TASK, "--out", str(critic), "--episodes", "64", "--steps", "20", "--batch", "32",
                       "--chunk", "20", "--hidden", "16", "--ranking-states", "8", "--ranking-rollouts", "2",
                       "--progress", "false", "--wandb-mode", "disabled"])
    cfg = _cfg(tmp_path / "eval", method=("read-j-single",), critic=(str(critic),), seeds=1, max_replans=0)
    evaluation.run(cfg)
    # "Retraining": other weights in the same files (what the critic scores with changed, the path did not).
    table = np.load(critic / "action_embeddings.npy")
    np.save(critic / "action_embeddings.npy", table * 1.5)
    with pytest.raises(UserError, match=f"--critic for {TASK}: other critic files.*retrained"):
        evaluation.run(cfg)
    recorded = json.loads((tmp_path / "eval" / "run.json").read_text())["critics"][TASK]["sha256"]
    retrained = run_store.critic_fingerprint(critic)
    assert retrained != recorded
    params = next(p for p in sorted((critic / "params").rglob("*")) if p.is_file())
    with open(params, "ab") as fh:
        fh.write(b"x")
    assert run_store.critic_fingerprint(critic) not in (recorded, retrained)     # params are in it too


# ------------------------------------------------------------------ 2. outages are not results
@pytest.fixture
def switchable():
    """A FaultServer whose /switch/v1 answers as the mode in state["mode"] ("500" or "ok")."""
    server, state = FaultServer(), {"mode": "500"}
    base = server.httpd.RequestHandlerClass

    class Switch(base):
        def do_POST(self):
            self.path = f"/{state['mode']}/" + self.path.strip("/").split("/", 1)[1]
            base.do_POST(self)

    server.httpd.RequestHandlerClass = Switch
    yield server, state
    server.close()


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_a_server_outage_leaves_incomplete_episodes_that_the_rerun_runs_again(switchable, tmp_path, monkeypatch):
    server, state = switchable
    monkeypatch.delenv("READJAX_TEST_KEY", raising=False)
    argv = ["--task", TASK, "--method", "central", "--llm", "openai:fake", "--base-url", server.base_url("switch"),
            "--api-key-env", "READJAX_TEST_KEY", "--seeds", "2", "--max-replans", "0", "--llm-retries", "0",
            "--out", str(tmp_path), "--progress", "false"]
    rows = evaluate.main(argv)
    assert rows[0]["seeds"] == 0 and rows[0]["sr"] is None               # nothing measured: no SR
    eps = [json.loads(line) for line in _lines(tmp_path / "episodes.jsonl")]
    assert len(eps) == 2 and all(e["complete"] is False and e["failed_queries"] == e["nq"] == 20 for e in eps)
    # Still down: the command runs them again and exits 3 (not 0: results are missing).
    assert evaluate.cli_main(argv) == 3 and len(_lines(tmp_path / "episodes.jsonl")) == 4
    s = _strict((tmp_path / "summary.json").read_text())
    row = s["rows"][0]
    assert row["seeds"] == 0 and row["incomplete"] == 2 and row["incomplete_failed_queries"] == 40
    assert row["sr"] is None and row["es"] is None and row["nq"] is None and row["failed_queries"] == 20
    assert s["incomplete_episodes"] == 2 and {e["seed"] for e in s["incomplete"]} == {0, 1}
    assert all(e["failed_queries"] == 20 and "HTTP 500" in e["first_error"] for e in s["incomplete"])
    md = (tmp_path / "summary.md").read_text()
    assert "failed queries" in md and "parse errors" in md and "2 incomplete episode" in md
    # The server is back: the same command runs both episodes again; only complete ones count.
    state["mode"] = "ok"
    assert evaluate.cli_main(argv) == 0
    assert server.hits.get("ok") == 40
    eps = [json.loads(line) for line in _lines(tmp_path / "episodes.jsonl")]
    assert len(eps) == 6 and [e["complete"] for e in eps] == [False] * 4 + [True, True]
    s = _strict((tmp_path / "summary.json").read_text())
    row = s["rows"][0]
    assert row["seeds"] == 2 and row["incomplete"] == 0 and row["failed_queries"] == 0 and row["nq"] == 20
    assert row["sr"] is not None and s["incomplete"] == []
    assert "incomplete episode" not in (tmp_path / "summary.md").read_text()
    assert evaluate.cli_main(argv) == 0 and server.hits["ok"] == 40      # finished: nothing asked again


# ------------------------------------------------------------------ 3. duplicates, two processes
@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_duplicate_tasks_methods_and_records_are_counted_once(tmp_path):
    cfg = _cfg(tmp_path, task=(TASK, TASK), method=("central", "react", "central"), seeds=3)
    assert cfg.task == (TASK,) and cfg.method == ("central", "react")
    rows = evaluation.run(cfg)
    lines = _lines(tmp_path / "episodes.jsonl")
    assert len(lines) == 6 and {r["method"]: r["seeds"] for r in rows} == {"central": 3, "react": 3}
    # A file with a record twice (an old duplicated run): still one episode per key.
    with open(tmp_path / "episodes.jsonl", "a") as fh:
        fh.write(lines[0] + "\n")
    rows = evaluation.run(cfg)
    assert {r["method"]: r["seeds"] for r in rows} == {"central": 3, "react": 3}


@pytest.mark.slow       # 15 s on the 2-core CPU: the full suite only
def test_a_second_process_on_the_same_out_stops_at_once_naming_the_first(tmp_path):
    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "experiments.evaluate", "--task", TASK, "--method", "central", "--llm", "noisy-oracle",
           "--seeds", "100000", "--out", str(out), "--progress", "false"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=dict(os.environ, WANDB_MODE="disabled"))
    try:
        t0 = time.time()
        while time.time() - t0 < 90:
            try:
                if json.loads((out / ".lock").read_text())["pid"] == proc.pid and (out / "episodes.jsonl").exists():
                    break
            except (OSError, ValueError, KeyError):
                pass
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.2)
        with pytest.raises(UserError, match=f"in use by another evaluate \\(pid {proc.pid} on .*, started "):
            evaluation.run(_cfg(out, seeds=3))
    finally:
        proc.kill()
        proc.wait()
    # The first one died mid-run (perhaps mid-line): the next run takes over, each seed once.
    rows = evaluation.run(_cfg(out, seeds=3))
    keys = [summary.key(e) for e in episode_log.load_episodes(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) >= 3 and rows[0]["seeds"] == 3


# ------------------------------------------------------------------ 4. huge grids, disturbances
class _Stop(Exception):
    pass


@pytest.mark.slow       # 10 s on the 2-core CPU: the full suite only
def test_a_million_seeds_are_generated_lazily(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path, seeds=1_000_000)
    evaluation.run(_cfg(tmp_path / "warm", seeds=1))      # compile and trace outside the measurement
    real, calls = evaluation.episode.run_episode, []

    def three(*a, **kw):
        if len(calls) == 3:
            raise _Stop
        calls.append(a[2])
        return real(*a, **kw)

    monkeypatch.setattr(evaluation.episode, "run_episode", three)
    tracemalloc.start()
    try:
        with pytest.raises(_Stop):
            evaluation.run(cfg)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert calls == [0, 1, 2] and peak < 30e6, f"{peak / 1e6:.0f} MB for three episodes"
    assert inspect.isgenerator(evaluation.jobs(cfg, "noisy-oracle:eps=0.3"))
    # With --concurrency, a bounded window of futures: an endless job iterator still ends.
    pulled, done = [], []

    def one(job):
        if job >= 10:
            raise _Stop
        return job

    def counted():
        for j in itertools.count():
            pulled.append(j)
            yield j

    with pytest.raises(_Stop):
        evaluation.run_jobs(counted(), one, 4, done.append)
    assert len(pulled) <= 10 + 2 * 4 + 1


def test_a_disturbance_beyond_the_horizon_is_refused_before_any_work(tmp_path):
    for step in (20, 999):
        with pytest.raises(UserError, match=f"--disturb-at {step} is never reached on {TASK}: its horizon is 20"):
            evaluation.run(_cfg(tmp_path / "eval", disturb_at=step, seeds=1))
    assert not (tmp_path / "eval").exists()
    rows = evaluation.run(_cfg(tmp_path / "eval", disturb_at=19, seeds=1))
    assert rows[0]["disturb_at"] == 19


# ------------------------------------------------------------------ 6. damaged files, NaN, unwritable --out
@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_malformed_lines_are_set_aside_and_counted(tmp_path):
    cfg = _cfg(tmp_path)
    evaluation.run(cfg)
    path = tmp_path / "episodes.jsonl"
    good = _lines(path)
    no_nq = json.loads(good[0])
    del no_nq["nq"]
    bad = ["{}", "null", "[1, 2]", "not json {", json.dumps(no_nq)]
    path.write_text("\n".join([good[0]] + bad + [good[1]]) + "\n")
    rows = evaluation.run(dataclasses.replace(cfg, seeds=3))
    assert rows[0]["seeds"] == 3
    assert _lines(path)[:2] == good and len(_lines(path)) == 3          # good lines kept byte for byte
    rejected = [json.loads(line) for line in _lines(tmp_path / "episodes.rejected.jsonl")]
    assert [r["line"] for r in rejected] == [2, 3, 4, 5, 6] and [r["text"] for r in rejected] == bad
    assert "missing nq" in rejected[-1]["reason"] and rejected[3]["reason"].startswith("not JSON")
    assert _strict((tmp_path / "summary.json").read_text())["rejected_lines"] == 5
    assert "5 malformed line(s) of episodes.jsonl were set aside" in (tmp_path / "summary.md").read_text()
    evaluation.run(dataclasses.replace(cfg, seeds=3))                # nothing new to set aside
    assert len(_lines(tmp_path / "episodes.rejected.jsonl")) == 5


def test_nan_and_infinity_are_written_as_null(tmp_path, monkeypatch):
    real = evaluation.episode.run_episode

    def nan_episode(*a, **kw):
        ep = real(*a, **kw)
        ep["wall_seconds"] = float("inf")
        ep["steps"][0]["reward"] = float("nan")
        ep["steps"][0]["scores"] = [float("nan"), float("-inf")]
        return ep

    monkeypatch.setattr(evaluation.episode, "run_episode", nan_episode)
    evaluation.run(_cfg(tmp_path))
    for line in _lines(tmp_path / "episodes.jsonl"):
        ep = _strict(line)
        assert ep["wall_seconds"] is None and ep["steps"][0]["reward"] is None and ep["steps"][0]["scores"] == [None, None]
    for name in ("summary.json", "config.json", "run.json", ".lock"):
        _strict((tmp_path / name).read_text())
    for line in _lines(tmp_path / "invocations.jsonl"):
        _strict(line)


def test_an_unwritable_out_is_one_line_naming_it(tmp_path):
    if os.geteuid() == 0:
        target = "/proc/self"              # root writes anywhere a mode allows; not in /proc
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        target = str(ro)
    cmd = [sys.executable, "-m", "experiments.evaluate", "--task", TASK, "--method", "central", "--llm", "openai:m",
           "--base-url", "http://127.0.0.1:9/v1", "--seeds", "1", "--out", target, "--progress", "false"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=dict(os.environ, WANDB_MODE="disabled"))
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and p.stderr.startswith(f"error: --out {target}: cannot ")


def test_an_invalid_wandb_mode_fails_before_any_episode(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "bogus")
    with pytest.raises(UserError, match="WANDB_MODE is 'bogus'.*offline, online, disabled"):
        evaluate.main(["--llm", "noisy-oracle", "--method", "central", "--seeds", "1", "--out", str(tmp_path / "o"),
                       "--progress", "false"])
    assert not (tmp_path / "o").exists()


def test_a_run_with_older_prompts_is_not_continued(tmp_path):
    """run.json records the prompts' version; a run written before it (version 1: one history line
    per step) is refused, naming prompt_version, instead of mixing two kinds of prompts."""
    from readjax.planning import prompts
    out = tmp_path / "eval"
    cfg = evaluation.EvaluateConfig(task=("overcooked/cramped_room",), method=("central",), llm="noisy-oracle:eps=0",
                                    seeds=1, out=str(out), progress=False, max_replans=0)
    evaluation.run(cfg)
    run = json.loads((out / "run.json").read_text())
    assert run["identity"]["prompt_version"] == prompts.PROMPT_VERSION
    del run["identity"]["prompt_version"]                  # as written before the field existed
    (out / "run.json").write_text(json.dumps(run))
    with pytest.raises(UserError, match=f"prompt_version 1 there, {prompts.PROMPT_VERSION} here"):
        evaluation.run(cfg)

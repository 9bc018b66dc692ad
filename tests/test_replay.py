"""`python -m experiments.replay`: a logged episode re-simulated from its seed and joint actions
matches the log (and a corrupted log is caught at the step it was corrupted), the verdicts read
from the log account for every feedback turn, the GIF has a frame per step, bad input is one line.

The evaluations are tiny and SIMULATED (noisy-oracle LLM): one seed of ReAd-J, ReAd-S and Central
Plan on overcooked/cramped_room with a critic trained for seconds, one of Central Plan with a
reset at step 3, and one of Central Plan and RoCo on the MuJoCo task sandwich/recipe1.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import experiments.replay
import readjax.envs
from experiments import evaluate, train_critic
from readjax.planning import replay

CRAMPED, SANDWICH = "overcooked/cramped_room", "sandwich/recipe1"
ORACLE = "noisy-oracle:eps=0.3"          # a SIMULATED LLM
# test_report.py reads the same runs: both files run on one xdist worker (conftest.py), which makes them once.
pytestmark = pytest.mark.xdist_group("critic_runs")
_RUNS: dict = {}


def logged_runs(tmp_path_factory) -> dict:
    """The evaluations every test of test_replay.py and test_report.py reads (made once a session)."""
    if not _RUNS:
        base = tmp_path_factory.mktemp("logged")
        critic = base / "critic"
        train_critic.main(["--task", CRAMPED, "--episodes", "24", "--steps", "300", "--batch", "64",
                           "--ranking-states", "8", "--ranking-rollouts", "2", "--out", str(critic),
                           "--wandb-mode", "disabled", "--progress", "false"])
        common = ["--llm", ORACLE, "--seeds", "1", "--progress", "false", "--wandb", "disabled"]
        evaluate.main(["--task", CRAMPED, "--method", "read-j", "read-s", "central", "--critic", str(critic),
                       "--out", str(base / "cramped"), *common])
        evaluate.main(["--task", CRAMPED, "--method", "central", "--disturb-at", "3",
                       "--out", str(base / "disturbed"), *common])
        evaluate.main(["--task", SANDWICH, "--method", "central", "roco", "--out", str(base / "sandwich"), *common])
        _RUNS.update(cramped=base / "cramped", disturbed=base / "disturbed", sandwich=base / "sandwich", base=base)
    return _RUNS


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


def _records(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines()]


def _copy_with(folder: Path, dest: Path, change) -> Path:
    """`folder`'s run.json and episodes.jsonl in `dest`, each record passed through `change`."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(folder / "run.json", dest / "run.json")
    with open(dest / "episodes.jsonl", "w") as fh:
        for rec in _records(folder):
            fh.write(json.dumps(change(rec)) + "\n")
    return dest


@pytest.mark.slow       # 36 s on the 2-core CPU: the full suite only
def test_replay_matches_the_log_and_writes_a_frame_per_step(runs, tmp_path, capsys):
    gif = tmp_path / "cramped.gif"
    code = experiments.replay.cli_main([str(runs["cramped"]), "--task", CRAMPED, "--method", "read-j", "--seed", "0",
                            "--out", str(gif)])
    out = capsys.readouterr().out
    assert code == 0 and "replay matches the log" in out
    rec = replay.find(replay.read_log(runs["cramped"]), CRAMPED, "read-j", 0)
    with Image.open(gif) as im:
        assert im.n_frames == len(rec["steps"]) + 1          # every step, then the end state
        im.seek(1)
        assert np.asarray(im.convert("RGB")).std() > 10
    # the state text is what the planner saw: the env's description of the replayed state
    env = readjax.envs.make(CRAMPED)
    rep = replay.replay(env, rec, render=False)
    assert rep.matches and rep.first_divergent_step is None
    import jax
    assert rep.steps[0].state_text == env.describe(env.reset(jax.random.key(0)))
    assert rep.steps[2].state_text != rep.steps[0].state_text
    assert all(s.joint_text.startswith(env.agents[0]) for s in rep.steps)


def test_a_corrupted_feature_is_reported_at_its_step(runs, tmp_path, capsys):
    def corrupt(rec):
        if rec["method"] == "read-j":
            rec["steps"][4]["features"][7] += 0.5
        return rec
    bad = _copy_with(runs["cramped"], tmp_path / "bad", corrupt)
    code = experiments.replay.cli_main([str(bad), "--task", CRAMPED, "--method", "read-j", "--seed", "0", "--render", "false"])
    out = capsys.readouterr().out
    assert code == experiments.replay.DIVERGED_EXIT
    assert "DIVERGES" in out and "step 4: 1 feature(s) differ, first index 7" in out
    rep = replay.replay(readjax.envs.make(CRAMPED), replay.find(replay.read_log(bad), CRAMPED, "read-j", 0), render=False)
    assert rep.first_divergent_step == 4 and [s.t for s in rep.steps if not s.features_match] == [4]
    # within the tolerance it is no divergence
    assert replay.replay(readjax.envs.make(CRAMPED), replay.find(replay.read_log(bad), CRAMPED, "read-j", 0),
                         atol=0.6, render=False).matches


def test_a_changed_joint_action_diverges_from_the_next_step(runs):
    rec = replay.find(replay.read_log(runs["cramped"]), CRAMPED, "central", 0)
    env = readjax.envs.make(CRAMPED)
    t = next(s["t"] for s in rec["steps"] if s["joint_action"] != [4, 4])
    rec["steps"][t]["joint_action"] = [4, 4]              # both stay instead
    rep = replay.replay(env, rec, render=False)
    assert not rep.matches and rep.first_divergent_step == t + 1


def test_the_disturbance_reset_is_replayed(runs):
    rec = replay.find(replay.read_log(runs["disturbed"]), CRAMPED, "central", 0, disturb_at=3)
    env = readjax.envs.make(CRAMPED)
    assert rec["reset_at"] == 3
    rep = replay.replay(env, rec, render=False)
    assert rep.matches and [s.t for s in rep.steps if s.reset_before] == [3]
    assert "reset to the start state" in " ".join(rep.steps[3].caption)
    without = dict(rec, reset_at=None, disturb_at=None)    # the reset matters: without it the replay differs
    assert replay.replay(env, without, render=False).first_divergent_step == 3


def test_verdicts_account_for_every_feedback_turn(runs):
    seen = set()
    for key in ("cramped", "disturbed", "sandwich"):
        for rec in replay.read_log(runs[key]):
            env = readjax.envs.make(rec["task"])
            alpha = replay.run_alpha(runs[key], rec["task"])
            for s in rec["steps"]:
                v = replay.verdicts(env, s, rec["method"], alpha)
                assert len(v) == len(s["queries"])
                rejected = [x for x in v if x["verdict"] in ("advantage", "physics", "parse", "failed")]
                assert [x["feedback"] for x in rejected] == s["feedback"]
                assert sum(x["executed"] for x in v if x["agent"] is None or x["kind"] == "dialog") <= 1
                for x in v:
                    seen.add(x["verdict"])
                    if x["verdict"] == "advantage":
                        assert x["score"] <= x["threshold"]
                    if x["verdict"] == "accepted" and rec["method"] in ("read-j", "read-s"):
                        assert x["score"] > x["threshold"]
                    if x["verdict"] == "parse":
                        assert x["reason"] == s["queries"][x["index"]]["parse_error"]
    assert {"accepted", "advantage", "physics", "parse", "proposed"} <= seen


def test_a_tabletop_episode_replays_in_mujoco_with_images(runs, tmp_path, capsys):
    gif = tmp_path / "sandwich.gif"
    code = experiments.replay.cli_main([str(runs["sandwich"]), "--task", SANDWICH, "--method", "roco", "--seed", "0",
                            "--out", str(gif)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    with Image.open(gif) as im:
        im.seek(0)
        frame = np.asarray(im.convert("RGB"))
    if "no simulator images" in captured.out:               # offscreen GL missing: text-only frames, said so
        pytest.skip(f"offscreen OpenGL unavailable here: {captured.out.strip()}")
    top = frame[:300]
    assert top.std() > 10 and len(np.unique(top.reshape(-1, 3), axis=0)) > 100   # a rendered scene, not a panel


def test_mp4_needs_ffmpeg(runs, tmp_path, capsys):
    args = [str(runs["cramped"]), "--task", CRAMPED, "--method", "central", "--seed", "0",
            "--out", str(tmp_path / "x.mp4"), "--render", "false"]
    if shutil.which("ffmpeg"):
        assert experiments.replay.cli_main(args) == 0 and (tmp_path / "x.mp4").stat().st_size > 1000
        return
    with pytest.raises(SystemExit) as e:
        experiments.replay.cli_main(args)
    assert e.value.code == 2 and "ffmpeg" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["/nonexistent/run", "--task", CRAMPED, "--method", "central", "--seed", "0"], "is not a folder"),
    (["{cramped}", "--task", CRAMPED, "--method", "central", "--seed", "7"], "its seeds: 0"),
    (["{cramped}", "--task", CRAMPED, "--method", "roco", "--seed", "0"], "no episode of overcooked/cramped_room / roco"),
    (["{cramped}", "--task", "sort/sort9", "--method", "central", "--seed", "0"], "no episode of sort/sort9"),
    (["{cramped}", "--task", CRAMPED, "--method", "central", "--seed", "0", "--out", "x.png"], ".gif or an .mp4"),
])
def test_bad_input_is_one_line(runs, capsys, args, message):
    args = [a.format(cramped=runs["cramped"]) for a in args]
    with pytest.raises(SystemExit) as e:
        experiments.replay.cli_main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_truncated_line_is_named_and_can_be_skipped(runs, tmp_path, capsys):
    folder = _copy_with(runs["cramped"], tmp_path / "cut", lambda r: r)
    with open(folder / "episodes.jsonl", "a") as fh:
        fh.write('{"task": "overcooked/cramped_room", "method": "read-j", "se')     # a crash mid-write
    args = [str(folder), "--task", CRAMPED, "--method", "central", "--seed", "0", "--render", "false"]
    with pytest.raises(SystemExit) as e:
        experiments.replay.cli_main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "line 4 is not an episode record" in err and "--skip-bad-lines" in err
    assert experiments.replay.cli_main(args + ["--skip-bad-lines", "true"]) == 0
    assert "warning" in capsys.readouterr().err


def test_random_start_episodes_are_refused_clearly(runs):
    rec = dict(replay.find(replay.read_log(runs["cramped"]), CRAMPED, "central", 0), start="random")
    with pytest.raises(replay.UserError, match="random start state"):
        replay.replay(readjax.envs.make(CRAMPED), rec, render=False)


def test_read_s_thresholds_start_from_each_agents_own_alpha(runs):
    rec = replay.find(replay.read_log(runs["cramped"]), CRAMPED, "read-s", 0)
    env = readjax.envs.make(CRAMPED)
    step = next(s for s in rec["steps"] if s["queries"] and s["queries"][0]["agent"] == 0
                and s["queries"][0].get("score") is not None)
    step = _as_older_record(step)          # the thresholds rebuilt from run.json, not read from the log
    v = replay.verdicts(env, step, "read-s", {None: -0.02, env.agents[0]: -7.5})
    assert v[0]["agent"] == env.agents[0] and v[0]["threshold"] == -7.5
    assert replay.verdicts(env, step, "read-s", {None: -0.02})[0]["threshold"] == -0.02


def _as_older_record(step: dict) -> dict:
    """A step as records were written before refine logged each query's verdict and threshold."""
    return dict(step, queries=[{k: v for k, v in q.items() if k not in ("verdict", "threshold")}
                               for q in step["queries"]])


def test_logged_verdicts_and_thresholds_agree_with_the_reconstruction(runs):
    """refine.refine logs each query's verdict and the alpha it was held against; rebuilding them
    from the feedback turns and run.json (what older records need) gives the same."""
    compared = 0
    for key in ("cramped", "sandwich"):
        for rec in replay.read_log(runs[key]):
            env = readjax.envs.make(rec["task"])
            alpha = replay.run_alpha(runs[key], rec["task"])
            for s in rec["steps"]:
                logged = replay.verdicts(env, s, rec["method"], alpha)
                rebuilt = replay.verdicts(env, _as_older_record(s), rec["method"], alpha)
                for q, a, b in zip(s["queries"], logged, rebuilt):
                    if "verdict" not in q:
                        continue
                    compared += 1
                    assert a["verdict"] == b["verdict"] == q["verdict"]
                    if "threshold" in q:
                        assert b["threshold"] == pytest.approx(q["threshold"])
    assert compared > 20

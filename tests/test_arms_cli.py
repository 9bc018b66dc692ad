"""The arms from the command line (`--arms true`; docs/arms.md, "The option"): `evaluate` runs
sort/sort1 with its arms end to end with the noisy oracle (SIMULATED), records the setting in
every episode, run.json and config.json, and refuses to mix runs with and without arms in one
folder; tasks without arms (Overcooked) are refused in one line before any work; a critic trained without arms
scores the task with them, one trained with arms (`train_critic --arms true`) only such tasks."""

from __future__ import annotations

import json

import pytest

import readjax.envs
from experiments import evaluate, reproduce
from readjax.critic import score
from readjax.errors import UserError
from readjax.planning import episode_log

ORACLE = ["--llm", "noisy-oracle:eps=0.3", "--progress", "false", "--wandb", "disabled"]


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_evaluate_with_arms_runs_and_records_it(tmp_path):
    out = tmp_path / "eval"
    argv = ["--task", "sort/sort1", "--method", "central", "--seeds", "2", "--out", str(out)] + ORACLE
    rows = evaluate.main(argv + ["--arms", "true"])
    assert [(r["task"], r["method"], r["seeds"]) for r in rows] == [("sort/sort1", "central", 2)]
    eps = episode_log.load_episodes(out / episode_log.EPISODES)
    assert len(eps) == 2 and all(e["arms"] is True and e["simulated"] is True for e in eps)
    assert json.loads((out / "run.json").read_text())["identity"]["arms"] is True
    assert json.loads((out / "config.json").read_text())["arms"] is True
    # The episodes ran on the task with arms: it makes them again, and its steps plan the arms.
    env = readjax.envs.make_task(eps[0]["task"], arms=eps[0]["arms"])
    assert env.arms is not None and env.params.arms
    with pytest.raises(UserError, match="--arms True there, False here"):
        evaluate.main(argv)


def test_tasks_without_arms_are_refused_before_any_work(tmp_path):
    why = "overcooked/cramped_room has no robot arms .* the tasks with arms .* are sandwich/\\*, sort/\\*, sweep/\\*"
    with pytest.raises(UserError, match=why):
        evaluate.main(["--task", "sort/sort1", "overcooked/cramped_room", "--method", "central", "--seeds", "1",
                       "--out", str(tmp_path / "e"), "--arms", "true"] + ORACLE)
    assert not (tmp_path / "e").exists()
    with pytest.raises(UserError, match=why):                      # before any critic trains
        reproduce.main(["overcooked", "--arms", "true", "--quick", "true", "--out", str(tmp_path / "r"),
                        "--progress", "false"])
    assert not (tmp_path / "r").exists()


def test_a_critic_without_arms_scores_the_task_with_them():
    plain, armed = readjax.envs.make("sort/sort1"), readjax.envs.make_task("sort/sort1", arms=True)
    trained_plain = score.task_config(plain)
    assert trained_plain["env_params"] == {"horizon": 15}           # as before the option existed
    score.check_task(trained_plain, armed)
    with pytest.raises(score.CriticMismatch, match="arms=True"):
        score.check_task(score.task_config(armed), plain)


@pytest.mark.slow       # 205 s on the 2-core CPU: the full suite only
def test_train_critic_with_arms_trains_on_the_task_with_them_and_its_critic_scores_only_such_tasks(tmp_path):
    from experiments import train_critic
    from readjax.critic import load
    from readjax.critic.dataset import Dataset, DatasetError
    out = tmp_path / "armed"
    small = ["--task", "sort/sort1", "--episodes", "12", "--steps", "20", "--batch", "8", "--chunk", "10",
             "--hidden", "16", "--ranking-states", "8", "--ranking-rollouts", "2", "--progress", "false",
             "--wandb-mode", "disabled"]
    train_critic.main(small + ["--out", str(out), "--arms", "true"])
    assert json.loads((out / "config.json").read_text())["arms"] is True
    assert Dataset.load(out / "dataset.npz").meta["arms"] is True
    critic = load(out)                                    # made from critic.json: the task with its arms
    assert critic.env.params.arms and critic.env.arms is not None
    load(out, readjax.envs.make_task("sort/sort1", arms=True))
    with pytest.raises(score.CriticMismatch, match="arms=True"):
        load(out, readjax.envs.make("sort/sort1"))
    # The run is not resumed without the arms, and its data does not train a critic without them.
    with pytest.raises(UserError, match="--arms True there, False now"):
        train_critic.main(small + ["--out", str(out)])
    with pytest.raises(DatasetError, match="collected with the robot arms; this run has --arms false"):
        train_critic.main(small + ["--out", str(tmp_path / "plain"), "--data", str(out / "dataset.npz")])
    assert not (tmp_path / "plain").exists()
    # The data with arms trains a critic with arms; a run without them writes config.json as before.
    train_critic.main(small + ["--out", str(tmp_path / "again"), "--data", str(out / "dataset.npz"), "--arms", "true"])
    assert load(tmp_path / "again").env.params.arms
    train_critic.main(small + ["--out", str(tmp_path / "plain")])
    assert "arms" not in json.loads((tmp_path / "plain" / "config.json").read_text())
    assert not load(tmp_path / "plain").env.params.arms
    oc = ["--task", "overcooked/cramped_room"] + small[2:]
    with pytest.raises(UserError, match="has no robot arms"):
        train_critic.main(oc + ["--out", str(tmp_path / "oc"), "--arms", "true"])
    assert not (tmp_path / "oc").exists()

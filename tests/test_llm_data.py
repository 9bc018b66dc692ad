"""Critic data from the LLM policy (appendix F, Table 7) with the SIMULATED noisy-oracle:
`train_critic --behavior llm` runs `llm-policy` episodes from reset_random starts through the
episode runner, logs them, and trains on exactly the logged steps; `--mix` by sample count; a
stopped collection resumes without rerunning finished episodes; bad input is one line."""

import json
import shutil

import jax
import numpy as np
import pytest

import readjax.envs
from experiments import train_critic
from readjax import config
from readjax.critic import llm_data, pipeline
from readjax.critic.collect import reward_scale
from readjax.critic.dataset import Dataset
from readjax.errors import UserError

LLM = "noisy-oracle:eps=0.3"
SMALL = ["--steps", "20", "--batch", "16", "--hidden", "32", "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "8", "--agreement-rollouts", "2",
         "--wandb-mode", "disabled", "--progress", "false"]


def train(task, out, *flags):
    return train_critic.main(["--task", task, "--out", str(out), *flags, *SMALL])


def logged(out):
    return [json.loads(line) for line in (out / pipeline.LLM_EPISODES).read_text().splitlines()]


@pytest.fixture(scope="module")
def cramped_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("llm") / "cramped"
    metrics = train("overcooked/cramped_room", out, "--behavior", "llm", "--llm", LLM, "--llm-episodes", "3",
                    "--random-start", "1.0")
    return out, metrics


def check_llm_run(task, out, metrics, episodes):
    env = readjax.envs.make(task)
    eps = logged(out)
    assert [e["seed"] for e in eps] == [llm_data.episode_seed(0, i) for i in range(episodes)]
    assert all(e["method"] == "llm-policy" and e["start"] == "random" and e["complete"] for e in eps)
    reset = [np.asarray(env.features(env.reset(jax.random.key(e["seed"])))).round(6) for e in eps]
    moved = [not np.allclose(e["steps"][0]["features"], r) for e, r in zip(eps, reset)]
    assert sum(moved) > len(eps) / 2, moved                        # most start away from reset's state
    data = Dataset.load(out / "dataset.npz")                       # the dataset is exactly the logged steps
    steps = [s for e in eps for s in e["steps"]]
    np.testing.assert_allclose(data.features, [s["features"] for s in steps], atol=1e-6)
    np.testing.assert_array_equal(data.actions, [s["joint_action"] for s in steps])
    np.testing.assert_allclose(data.reward, np.asarray([s["reward"] for s in steps]) * reward_scale(env), rtol=1e-6)
    assert data.meta["behavior"] == "llm" and data.meta["mix"]["samples"] == {"llm": len(steps), "expert": 0}
    assert metrics["data_tokens"] == sum(e["prompt_tokens"] + e["completion_tokens"] for e in eps) > 0
    assert metrics["dataset_steps"] == len(steps) and metrics["agreement_policy"] == "noisy-oracle"     # the SIMULATED LLM's jitted copy
    assert json.loads((out / "critic.json").read_text())["behavior"] == "llm"


@pytest.mark.slow       # 50 s on the 2-core CPU: the full suite only
def test_llm_policy_episodes_start_from_random_states_and_are_the_dataset_overcooked(cramped_run):
    check_llm_run("overcooked/cramped_room", *cramped_run, episodes=3)


@pytest.mark.slow       # 58 s on the 2-core CPU: the full suite only
def test_llm_policy_episodes_start_from_random_states_and_are_the_dataset_rocobench(tmp_path):
    out = tmp_path / "sandwich"
    metrics = train("sandwich/recipe1", out, "--behavior", "llm", "--llm", LLM, "--llm-episodes", "4",
                    "--random-start", "1.0")
    check_llm_run("sandwich/recipe1", out, metrics, episodes=4)


@pytest.mark.slow       # 27 s on the 2-core CPU: the full suite only
def test_a_stopped_collection_resumes_without_rerunning_finished_episodes(cramped_run, tmp_path, capsys):
    """The state a kill leaves mid-collection: config.json, two finished episodes and a line cut
    mid-write. The rerun runs the third episode only and ends with the uninterrupted run's data."""
    first, _ = cramped_run
    out = tmp_path / "stopped"
    out.mkdir()
    shutil.copy(first / "config.json", out / "config.json")
    lines = (first / pipeline.LLM_EPISODES).read_text().splitlines(keepends=True)
    (out / pipeline.LLM_EPISODES).write_text("".join(lines[:2]) + lines[2][:100])
    train("overcooked/cramped_room", out, "--behavior", "llm", "--llm", LLM, "--llm-episodes", "3",
          "--random-start", "1.0")
    assert "LLM-policy episodes: 1 run now, 2 already in" in capsys.readouterr().out
    again = (out / pipeline.LLM_EPISODES).read_text().splitlines(keepends=True)
    assert len(again) == 3 and again[:2] == lines[:2]                     # finished episodes kept, not rerun
    assert json.loads(again[2])["seed"] == json.loads(lines[2])["seed"]
    a, b = Dataset.load(first / "dataset.npz"), Dataset.load(out / "dataset.npz")
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.features, b.features)


@pytest.mark.slow       # 18 s on the 2-core CPU: the full suite only
def test_mix_takes_the_stated_shares_by_sample_count(cramped_run, tmp_path):
    first, _ = cramped_run
    out = tmp_path / "mix"
    metrics = train("overcooked/cramped_room", out, "--mix", "llm:50,expert:50", "--llm", LLM, "--llm-episodes", "3",
                    "--random-start", "1.0", "--episodes", "24")
    mix = metrics["data_mix"]
    n_llm = sum(len(e["steps"]) for e in logged(out))
    assert mix["available"]["llm"] == n_llm < mix["available"]["expert"]      # the LLM part limits the total
    assert mix["samples"] == {"llm": n_llm, "expert": n_llm} and mix["realised"] == {"llm": 50.0, "expert": 50.0}
    data = Dataset.load(out / "dataset.npz")
    assert len(data) == 2 * n_llm == metrics["dataset_steps"] and data.meta["behavior"] == "mix"
    llm_only = Dataset.load(first / "dataset.npz")      # the same LLM episodes (same seeds and starts), all kept
    np.testing.assert_array_equal(data.features[:n_llm], llm_only.features)
    assert not np.isin(data.episode[n_llm:], data.episode[:n_llm]).any()     # the expert's rows: episodes of their own
    assert json.loads((out / "critic.json").read_text())["behavior"] == "mix llm:50,expert:50"
    assert metrics["data_tokens"] == sum(e["prompt_tokens"] + e["completion_tokens"] for e in logged(out))


def test_mix_rule_on_uneven_parts():
    """25:75 of 100 LLM and 200 expert rows: 200 expert rows fill 75% of 266, so 66 + 200 rows."""
    def rows(n, behavior):
        return Dataset(np.arange(n, dtype=np.float32)[:, None], np.zeros((n, 2), np.int32), np.zeros(n, np.float32),
                       np.arange(n) % 10 == 9, np.zeros(n, np.float32), np.arange(n, dtype=np.int32) // 10,
                       {"behavior": behavior})
    data = llm_data.mix({"llm": rows(100, "llm"), "expert": rows(200, "expert")}, {"llm": 25, "expert": 75})
    assert data.meta["mix"]["samples"] == {"llm": 66, "expert": 200} and len(data) == 266
    assert data.meta["mix"]["realised"]["llm"] == pytest.approx(25, abs=0.5)
    assert len(np.unique(data.features[:66])) == 66               # drawn without replacement


@pytest.mark.parametrize("flags, message", [
    (["--mix", "llm:60,expert:30", "--llm", LLM], "sum to 90, not 100"),
    (["--mix", "llm:50,robot:50", "--llm", LLM], "unknown part 'robot'"),
    (["--mix", "llm:50,expert:fifty", "--llm", LLM], "whole percentage"),
    (["--mix", "llm:50,expert:50"], "pass --llm SPEC"),
    (["--behavior", "llm"], "--behavior llm collects LLM-policy episodes: pass --llm SPEC"),
    (["--behavior", "expert", "--mix", "llm:0,expert:100"], "pass one"),
    (["--behavior", "llm", "--llm", LLM, "--data", "x.jsonl"], "pass one or the other"),
])
def test_bad_data_flags_are_one_line_errors(flags, message, tmp_path, capsys):
    argv = ["--task", "overcooked/cramped_room", "--out", str(tmp_path / "x"), *flags]
    with pytest.raises(UserError, match=message.replace("(", r"\(")):
        train_critic.main(argv)
    with pytest.raises(SystemExit) as e:
        config.guard(train_critic.main, argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and err.startswith("error: ")
    assert not (tmp_path / "x").exists()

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
from readjax.envs.compiled import compiled
from readjax.errors import UserError

LLM = "noisy-oracle:eps=0.3"
SMALL = ["--steps", "20", "--batch", "16", "--hidden", "32", "--ranking-states", "8", "--ranking-rollouts", "2",
         "--ranking-llm-episodes", "2",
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
    check_gate_on_logged_states(env, out, metrics, eps)


def check_gate_on_logged_states(env, out, metrics, data_episodes):
    """The gate's states are the states of the LLM policy's own check episodes (seeds apart from the
    data's), replayed from their logged starts and actions: the LOGGED label set's features are
    logged features of those episodes, and the gate reads that set."""
    check = [json.loads(line) for line in (out / pipeline.LLM_CHECK_EPISODES).read_text().splitlines()]
    n = len(check)
    assert [e["seed"] for e in check] == [llm_data.episode_seed(0, llm_data.CHECK_FIRST + j) for j in range(n)]
    assert not {e["seed"] for e in check} & {e["seed"] for e in data_episodes}
    states = llm_data.replay_states(env, check, jax.random.key(0), 1.0, 0)
    logged_feats = np.asarray([s["features"] for e in check for s in e["steps"]])
    assert len(states) == len(logged_feats)
    np.testing.assert_allclose(np.stack([np.asarray(env.features(s)) for s in states]), logged_feats, atol=llm_data.ATOL)
    rank = metrics["ranking"]
    assert rank["gate_states"].startswith("the LLM policy's logged states") and "policy_states" in rank
    sets = rank["label_sets"]
    assert sets["logged"]["states"] == min(len(states), 8)          # --ranking-states 8
    with np.load(sets["logged"]["cache"]) as z:
        feats = z["features"]
    assert len(feats) == sets["logged"]["states"]
    assert all(np.abs(logged_feats - f).max(1).min() <= llm_data.ATOL for f in feats)
    q = json.loads((out / "critic.json").read_text())["quality"]
    assert q["gate_states"] == rank["gate_states"] and q["rank_accuracy"] == rank["rank_accuracy"]


def test_replay_states_refuses_a_log_the_simulator_does_not_reproduce(tmp_path):
    """A logged joint action changed after the fact: the replay's next state is not the logged one."""
    from readjax.planning import episode, llm as llm_lib, methods
    env = readjax.envs.make("overcooked/cramped_room")
    planner = methods.make("llm-policy", env, llm_lib.make(LLM))
    key = jax.random.key(0)
    record = episode.run_episode(env, planner, llm_data.episode_seed(0, 0), limit=8)     # from env.reset
    states = llm_data.replay_states(env, [record], key, 0.0, 0)
    assert len(states) == len(record["steps"])
    np.testing.assert_allclose(env.features(states[-1]), record["steps"][-1]["features"], atol=llm_data.ATOL)
    wait = [env.wait_action] * env.n_agents
    step = compiled(env).step_one
    moved = next(t for t in range(len(states) - 1)      # a step whose logged action did more than WAIT would
                 if not np.allclose(env.features(step(states[t], np.asarray(wait, np.int32))[0]),
                                    record["steps"][t + 1]["features"], atol=1e-3))
    record["steps"][moved]["joint_action"] = wait
    with pytest.raises(ValueError, match=f"step {moved + 1}: the replayed state's features differ"):
        llm_data.replay_states(env, [record], key, 0.0, 0)
    with pytest.raises(ValueError, match="draw the other kind"):
        llm_data.replay_states(env, [record], key, 1.0, 0)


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

"""train_critic --task with several names and fnmatch globs: a critic per task in
OUT/TASK, each resumed or left as it is like a single run; experiments.reproduce reuses them; a bad
glob is one clear error before anything is written; one exact task keeps OUT's layout as before."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import readjax.critic
from experiments import train_critic
from readjax.config import flag
from readjax.critic import pipeline, run_dir
from readjax.errors import UserError
from readjax.paper.reproduce import (QUICK_CRITIC, QUICK_LLM_EPISODES, ReproduceConfig, critic_config,
                                      critic_dir, find_critic, table_critics)
from readjax.paper.runs import slug

CRAMPED, FORCED = "overcooked/cramped_room", "overcooked/forced_coordination"
# reproduce --quick's critic flags, so that its critics folder can be this command's --out
QUICK = [x for name, value in QUICK_CRITIC.items() for x in (flag(name), str(value))]
QUIET = ["--progress", "false", "--wandb-mode", "disabled"]
# What a single run's config.json has held since before --task took several (its fields but
# seeds, which a single critic's config.json leaves out).
SINGLE_CONFIG_KEYS = {
    "task", "out", "behavior", "mix", "llm", "base_url", "llm_episodes", "eps", "random_start", "explore",
    "episodes", "data", "gamma", "steps", "batch", "lr", "lr_schedule", "chunk", "checkpoint_seconds", "hidden",
    "depth", "held_out", "fused", "seed", "agreement_states", "agreement_rollouts", "wandb_mode", "wandb_project",
    "progress", "refused_as_wait", "explore_legal", "ranking_states", "ranking_rollouts"}


def _files(d):
    """A critic folder's files, without the checkpoints' and params' content-hashed names."""
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and "d" not in p.relative_to(d).parts)


@pytest.mark.slow       # critic trainings, one per task
def test_a_glob_trains_a_critic_per_task_resumes_per_task_and_reproduce_reuses_them(tmp_path, capsys):
    root = tmp_path / "critics-quick"          # reproduce --quick --critics tmp_path: its critics folder
    # A glob that matches one task is still a set of tasks: OUT/TASK.
    first = train_critic.main(["--task", "overcooked/cramped*", "--out", str(root), *QUIET, *QUICK])
    assert list(first) == [CRAMPED] and (root / CRAMPED / "critic.json").exists()
    capsys.readouterr()

    both = train_critic.main(["--task", "overcooked/*", "--out", str(root), *QUIET, *QUICK])
    out = capsys.readouterr().out
    assert list(both) == [CRAMPED, FORCED]
    assert f"the run in {root / CRAMPED} is complete" in out and out.count("is complete") == 1   # skipped
    for task in both:
        d = root / task
        config = json.loads((d / "config.json").read_text())
        assert config["task"] == task and config["out"] == str(d) and set(config) == SINGLE_CONFIG_KEYS
        assert both[task] == json.loads((d / "metrics.json").read_text())
        assert readjax.critic.load(d).env.name == task
    assert sorted(p.name for p in root.iterdir()) == ["overcooked"]          # nothing else at the top
    assert not (root / "config.json").exists()

    # reproduce finds them where it looks and with its flags: train_critic leaves each as it is.
    cfg = ReproduceConfig(table="overcooked", quick=True, critics=str(tmp_path), progress=False)
    for task in both:
        assert critic_dir(cfg, task) == root / task
        assert pipeline.run(critic_config(cfg, task, None, root / task)) == both[task]
        assert f"the run in {root / task} is complete" in capsys.readouterr().out

    # One exact task keeps today's layout: the critic in OUT itself, the same files as OUT/TASK holds.
    single = tmp_path / "single"
    metrics = train_critic.main(["--task", CRAMPED, "--out", str(single), *QUIET, *QUICK,
                                 "--data", str(root / CRAMPED / "dataset.npz")])
    config = json.loads((single / "config.json").read_text())
    assert config["task"] == CRAMPED and set(config) == SINGLE_CONFIG_KEYS
    assert metrics == json.loads((single / "metrics.json").read_text())
    assert _files(single) == [f for f in _files(root / CRAMPED) if f != "dataset.npz"]


@pytest.mark.parametrize("tasks,message", [
    (["swep/*"], r"^--task 'swep/\*' matches no registered task; the tasks are overcooked/cramped_room, "
                 r"overcooked/forced_coordination, sandwich/recipe1, .*, sweep/Y3_G3$"),
    ([CRAMPED, "sort/sort[9]"], r"^--task 'sort/sort\[9\]' matches no registered task"),
    ([CRAMPED, "overcooked/nope"], r"unknown task 'overcooked/nope'; valid names: overcooked/cramped_room"),
])
def test_a_task_or_glob_that_matches_nothing_is_refused_before_anything_is_written(tmp_path, tasks, message):
    with pytest.raises(UserError, match=message):
        train_critic.main(["--task", *tasks, "--out", str(tmp_path / "out"), *QUIET, *QUICK])
    assert not (tmp_path / "out").exists()


def test_data_is_one_tasks(tmp_path):
    with pytest.raises(UserError, match=r"--data holds one task's data: pass one --task with it"):
        train_critic.main(["--task", "overcooked/*", "--out", str(tmp_path / "out"), "--data", "d.npz", *QUIET])
    assert not (tmp_path / "out").exists()


ROCO = "sort/sort1"


@pytest.mark.slow       # critic trainings, one per task
def test_reproduce_reuses_a_glob_runs_dv_rocobench_critic_spelled_another_way(tmp_path, capsys):
    """The LLM-data critic of `train_critic --task GLOB --behavior llm` (folder TASK) is the one
    reproduce asks for (--mix llm:100,expert:0, folder TASK@LLM): find_critic returns the glob run's
    folder, and train_critic with reproduce's flags leaves it (the unit test below: the paper's
    --llm-episodes left out is the same as given)."""
    root = tmp_path / "critics-quick"
    cfg = ReproduceConfig(table="roco", quick=True, critics=str(tmp_path), progress=False)
    own = critic_dir(cfg, ROCO)
    assert own == root / (ROCO + "@" + slug(cfg.llm))        # not where the glob run writes
    assert find_critic(cfg, ROCO) == own                     # nothing trained yet: train there
    trained = train_critic.main(["--task", "sort/sort[1]", "--behavior", "llm", "--llm", cfg.llm, "--out", str(root),
                                 "--llm-episodes", str(QUICK_LLM_EPISODES), *QUIET, *QUICK])
    glob_dir = root / ROCO
    config = json.loads((glob_dir / "config.json").read_text())
    assert config["behavior"] == "llm" and config["mix"] is None and config["llm_episodes"] == QUICK_LLM_EPISODES
    capsys.readouterr()

    assert find_critic(cfg, ROCO) == glob_dir
    wanted = critic_config(cfg, ROCO, None, glob_dir)
    assert wanted.mix == "llm:100,expert:0" and wanted.behavior is None
    assert pipeline.run(wanted) == trained[ROCO]
    assert f"the run in {glob_dir} is complete" in capsys.readouterr().out
    assert glob_dir in table_critics(cfg, "roco")
    assert not own.exists()

    # Another configuration is not taken for it: 6 LLM episodes, or another LLM, train in reproduce's folder.
    for other in (dataclasses.replace(cfg, critic_llm_episodes=6), dataclasses.replace(cfg, data_llm="noisy-oracle:eps=0.5")):
        assert find_critic(other, ROCO) == critic_dir(other, ROCO) != glob_dir


@pytest.mark.parametrize("a,b,same", [
    # --behavior llm is --mix llm:100,expert:0; --llm-episodes left out is the paper's count
    ({"task": "sweep/Y1_G1", "behavior": "llm", "llm": "x"},
     {"task": "sweep/Y1_G1", "mix": "llm:100,expert:0", "llm": "x", "llm_episodes": 500}, None),
    ({"task": "sweep/Y1_G1", "behavior": "llm", "llm": "x"},
     {"task": "sweep/Y1_G1", "behavior": "llm", "llm": "x", "llm_episodes": 7}, False),
    ({"task": "sweep/Y1_G1", "behavior": "llm", "llm": "x"}, {"task": "sweep/Y1_G1", "behavior": "llm", "llm": "y"}, False),
    # Overcooked's default data is the expert's: --mix llm:0,expert:100 is the same; its --llm does not matter
    ({"task": "overcooked/cramped_room"}, {"task": "overcooked/cramped_room", "mix": "llm:0,expert:100", "llm": "x"}, True),
    ({"task": "overcooked/cramped_room"}, {"task": "overcooked/cramped_room", "episodes": 300_000}, True),
    ({"task": "overcooked/cramped_room"}, {"task": "overcooked/cramped_room", "episodes": 1000}, False),
    # DV-RoCoBench's default is eps-expert: not the expert's data
    ({"task": "sweep/Y1_G1"}, {"task": "sweep/Y1_G1", "mix": "llm:0,expert:100"}, False),
    ({"task": "sweep/Y1_G1", "steps": 900_000}, {"task": "sweep/Y1_G1", "steps": 300}, False),
    # refused steps recorded as WAIT: the tabletop profiles' default, not Overcooked's; a config.json
    # written before the field (no key) collected without them; with --data it is no part of the data
    ({"task": "sweep/Y1_G1", "refused_as_wait": None}, {"task": "sweep/Y1_G1", "refused_as_wait": True}, True),
    # legal exploring actions: 0 on every profile (opt-in); a config.json without the key
    # explored with uniform random ones; with --data it is no part of the data
    ({"task": "sort/sort1", "explore_legal": None}, {"task": "sort/sort1", "explore_legal": True}, False),
    ({"task": "sort/sort1", "explore_legal": None}, {"task": "sort/sort1"}, True),
    ({"task": "sort/sort1", "explore_legal": True}, {"task": "sort/sort1", "explore_legal": True}, True),
    # a fraction of the episodes: a config.json's true / false (before it was a fraction) are 1 and 0
    ({"task": "sort/sort1", "explore_legal": True}, {"task": "sort/sort1", "explore_legal": 1.0}, True),
    ({"task": "sort/sort1", "explore_legal": False}, {"task": "sort/sort1", "explore_legal": 0.0}, True),
    ({"task": "sort/sort1", "explore_legal": 0.5}, {"task": "sort/sort1", "explore_legal": 1.0}, False),
    ({"task": "sort/sort1", "explore_legal": 0.5}, {"task": "sort/sort1"}, False),
    ({"task": "sort/sort1", "data": ["d.npz"], "explore_legal": True}, {"task": "sort/sort1", "data": ["d.npz"]}, True),
    # LLM-policy data takes no exploring action: the flag is no part of it (a mix with an expert share keeps it)
    ({"task": "sort/sort1", "behavior": "llm", "llm": "x", "explore_legal": True},
     {"task": "sort/sort1", "behavior": "llm", "llm": "x"}, True),
    ({"task": "sort/sort1", "mix": "llm:50,expert:50", "llm": "x", "explore_legal": True},
     {"task": "sort/sort1", "mix": "llm:50,expert:50", "llm": "x"}, False),
    # nor --episodes, the behaviour policy's count (a mix with an expert share collects them)
    ({"task": "sort/sort1", "behavior": "llm", "llm": "x", "episodes": 7}, {"task": "sort/sort1", "behavior": "llm", "llm": "x"}, True),
    ({"task": "sort/sort1", "mix": "llm:50,expert:50", "llm": "x", "episodes": 7},
     {"task": "sort/sort1", "mix": "llm:50,expert:50", "llm": "x"}, False),
    ({"task": "sweep/Y1_G1", "refused_as_wait": None}, {"task": "sweep/Y1_G1", "refused_as_wait": False}, False),
    ({"task": "sweep/Y1_G1"}, {"task": "sweep/Y1_G1", "refused_as_wait": None}, False),
    ({"task": "overcooked/cramped_room", "refused_as_wait": None}, {"task": "overcooked/cramped_room"}, True),
    ({"task": "sweep/Y1_G1", "data": ["d.npz"], "refused_as_wait": True}, {"task": "sweep/Y1_G1", "data": ["d.npz"]}, True),
    # where and how a run shows itself is not what it is
    ({"task": "sweep/Y1_G1", "out": "a", "progress": True}, {"task": "sweep/Y1_G1", "out": "b", "progress": False}, True),
    # --chunk is the selection's granularity: part of the run; left out, the profile's
    ({"task": "sweep/Y1_G1", "chunk": 10}, {"task": "sweep/Y1_G1", "chunk": None}, False),
    ({"task": "sweep/Y1_G1", "chunk": 250}, {"task": "sweep/Y1_G1", "chunk": None}, True),
    ({"task": "overcooked/cramped_room", "chunk": 10}, {"task": "overcooked/cramped_room", "chunk": None}, False),
])
def test_identity_says_which_spellings_are_one_configuration(a, b, same):
    if same is None:        # the paper's count for this level, whatever it is
        from readjax.envs import profile
        b = dict(b, llm_episodes=profile(a["task"]).paper_episodes[a["task"]])
        same = True
    base = {"behavior": None, "mix": None, "llm": None, "llm_episodes": None, "episodes": None, "steps": 900_000}
    assert (run_dir.identity({**base, **a}) == run_dir.identity({**base, **b})) is same


def _param_arrays(d):
    return [np.asarray(x) for x in jax.tree.leaves(readjax.critic.load(d).params)]


@pytest.mark.slow       # critic trainings in worker processes
def test_jobs_trains_the_tasks_side_by_side_as_one_after_another_would(tmp_path, capsys):
    """--jobs 2: each task in a worker process of its own, its output in OUT/TASK/train_critic.log,
    the same critic as the task's run alone (one exact task, OUT itself); config.json does not record
    --jobs (where a run is, not what), so the runs resume with or without it."""
    root = tmp_path / "side"
    both = train_critic.main(["--task", "overcooked/*", "--out", str(root), "--jobs", "2", *QUIET, *QUICK])
    out = capsys.readouterr().out
    assert list(both) == [CRAMPED, FORCED] and "2 workers" in out
    for task in both:
        d = root / task
        assert both[task] == json.loads((d / "metrics.json").read_text())
        assert f"{task} -> {d}" in (d / pipeline.WORKER_LOG).read_text()
        assert set(json.loads((d / "config.json").read_text())) == SINGLE_CONFIG_KEYS
    alone = tmp_path / "alone"
    train_critic.main(["--task", CRAMPED, "--out", str(alone), *QUIET, *QUICK])
    for a, b in zip(_param_arrays(root / CRAMPED), _param_arrays(alone), strict=True):
        np.testing.assert_array_equal(a, b)
    capsys.readouterr()
    again = train_critic.main(["--task", "overcooked/*", "--out", str(root), *QUIET, *QUICK])   # no --jobs: complete
    assert again == both and capsys.readouterr().out.count("is complete") == 2
    # with --jobs, finished tasks are reported here, no worker started for them
    again = train_critic.main(["--task", "overcooked/*", "--out", str(root), "--jobs", "2", *QUIET, *QUICK])
    out = capsys.readouterr().out
    assert again == both and out.count("is complete") == 2 and "workers" not in out


def test_jobs_is_one_hosts_and_refused_with_several_processes(tmp_path):
    with pytest.raises(UserError, match=r"^--jobs 2 runs tasks side by side on one host: not with --num-processes 2"):
        train_critic.main(["--task", "overcooked/*", "--out", str(tmp_path / "o"), "--jobs", "2",
                           "--num-processes", "2", *QUIET])
    assert not (tmp_path / "o").exists()

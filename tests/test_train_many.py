"""train_critic --task with several names and fnmatch globs (issue 17, item 2): a critic per task in
OUT/TASK, each resumed or left as it is like a single run; experiments.reproduce reuses them; a bad
glob is one clear error before anything is written; one exact task keeps OUT's layout as before."""

import json

import pytest

import readjax.critic
from experiments import reproduce, train_critic
from readjax.errors import UserError

CRAMPED, FORCED = "overcooked/cramped_room", "overcooked/forced_coordination"
# reproduce --quick's critic flags, so that its critics folder can be this command's --out
QUICK = [x for flag, value in reproduce.QUICK_CRITIC.items() for x in (flag, value)]
QUIET = ["--progress", "false", "--wandb-mode", "disabled"]
# What a single run's config.json has held since before --task took several (its fields but
# seeds, which a single critic's config.json leaves out).
SINGLE_CONFIG_KEYS = {
    "task", "out", "behavior", "mix", "llm", "base_url", "llm_episodes", "eps", "random_start", "explore",
    "episodes", "data", "gamma", "steps", "batch", "lr", "lr_schedule", "chunk", "checkpoint_seconds", "hidden",
    "depth", "held_out", "fused", "seed", "agreement_states", "agreement_rollouts", "wandb_mode", "wandb_project",
    "progress"}


def _files(d):
    """A critic folder's files, without the checkpoints' and params' content-hashed names."""
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and "d" not in p.relative_to(d).parts)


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
    cfg = reproduce.ReproduceConfig(table="overcooked", quick=True, critics=str(tmp_path), progress=False)
    for task in both:
        assert reproduce.critic_dir(cfg, task) == root / task
        assert train_critic.main(reproduce.critic_argv(cfg, task, None, root / task)) == both[task]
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

"""User mistakes around the critic end in one clear error (naming the file, the row, the
step, the field) or are kept from doing harm, never in a NaN critic, a traceback or lost results."""

import dataclasses
import json
import math
import shutil

import jax
import numpy as np
import pytest

import readjax.critic
import readjax.envs
from experiments import train_critic
from readjax import config
from readjax.critic import collect, pipeline, run_dir, score
from readjax.critic.config import TrainCriticConfig
from readjax.critic.dataset import Dataset, DatasetError
from readjax.critic.model import ModelConfig
from readjax.critic.score import CriticFileError, CriticMismatch
from readjax.critic.train import TrainConfig, TrainingDiverged, fit, save_json
from readjax.errors import UserError

TASK = "overcooked/cramped_room"
# On test_replay.py's xdist worker (conftest.py): the two files' train_critic runs share one process's
# imports and first traces (29.5 s together against 35.4 s apart on the 2-core CPU).
pytestmark = pytest.mark.xdist_group("critic_runs")
TINY = ["--episodes", "200", "--steps", "200", "--batch", "32", "--ranking-states", "8", "--ranking-rollouts", "2",
        "--progress", "false", "--wandb-mode", "disabled"]


def args(out, *extra):
    return ["--task", TASK, "--out", str(out), *TINY, *extra]


@pytest.fixture(autouse=True)
def no_wandb_env(monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One finished tiny train_critic run (its directory; tests copy it before changing it)."""
    out = tmp_path_factory.mktemp("reliability") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("WANDB_MODE", raising=False)
        train_critic.main(args(out))
    return out


@pytest.fixture(scope="module")
def small_data(trained):
    return Dataset.load(trained / "dataset.npz")


def copy_run(trained, tmp_path, name="copy"):
    return shutil.copytree(trained, tmp_path / name)


def saved(data: Dataset, path, **changes) -> str:
    bad = Dataset(*(changes.get(f, getattr(data, f).copy()) for f in
                    ("features", "actions", "reward", "done", "ret", "episode")), dict(data.meta))
    return bad.save(path)


# ---------------------------------------------------------------- datasets

@pytest.mark.slow       # 21 s on the 2-core CPU: the full suite only
def test_nan_features_name_the_file_row_and_column(small_data, tmp_path, capsys):
    features = small_data.features.copy()
    features[7, 3] = np.nan
    path = saved(small_data, tmp_path / "nan.npz", features=features)
    with pytest.raises(DatasetError, match=r"nan\.npz: row 7: feature column 3 is nan"):
        Dataset.load(path)
    # Through the command: one line on stderr, exit code 2, and --out is left unstarted.
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        config.guard(train_critic.main, args(out, "--data", path))
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "row 7" in err and len(err.splitlines()) == 1
    assert not (out / "config.json").exists()
    # Data made in Python, never saved, is checked before training too.
    in_memory = Dataset(features, small_data.actions, small_data.reward, small_data.done, small_data.ret,
                        small_data.episode, {})
    table = np.zeros((2, 6, 8), np.float32)
    with pytest.raises(DatasetError, match="row 7"):
        fit(in_memory, table, ModelConfig(hidden=16), TrainConfig(steps=10), tmp_path / "fit", progress=False)


def test_inf_returns_name_the_file_and_row(small_data, tmp_path):
    ret = small_data.ret.copy()
    ret[12] = np.inf
    path = saved(small_data, tmp_path / "inf.npz", ret=ret)
    with pytest.raises(DatasetError, match=r"inf\.npz: row 12: the return is inf"):
        train_critic.main(args(tmp_path / "run", "--data", path))
    assert not (tmp_path / "run" / "config.json").exists()


def test_action_ids_outside_the_vocabulary_name_the_row_and_agent(small_data, tmp_path):
    actions = small_data.actions.copy()
    actions[5, 1] = 6            # cramped_room's agents have 6 actions: ids 0..5
    path = saved(small_data, tmp_path / "oov.npz", actions=actions)
    with pytest.raises(DatasetError, match=r"oov\.npz: row 5: agent 1's action id 6 is outside its 6 actions"):
        train_critic.main(args(tmp_path / "run", "--data", path))
    with pytest.raises(DatasetError, match="no rows"):
        Dataset(*(getattr(small_data, f)[:0] for f in ("features", "actions", "reward", "done", "ret", "episode")),
                {}).validate()


def test_logged_episodes_name_the_line_and_step(small_data, tmp_path):
    f = small_data.features[0].tolist()
    good = {"task": TASK, "steps": [{"features": f, "joint_action": [0, 5], "reward": 0.0}] * 3}
    nan_feature = {"task": TASK, "steps": [{"features": f, "joint_action": [0, 5], "reward": 0.0},
                                           {"features": f[:2] + [float("nan")] + f[3:], "joint_action": [1, 1],
                                            "reward": 0.0}]}
    oov = {"task": TASK, "steps": [{"features": f, "joint_action": [0, 9], "reward": 0.0}]}
    log = tmp_path / "episodes.jsonl"
    log.write_text("\n".join(json.dumps(e) for e in (good, good, nan_feature)) + "\n")
    with pytest.raises(DatasetError, match=r"episodes\.jsonl:3 \(step 1\): feature column 2 is nan"):
        Dataset.from_episodes(log, gamma=0.8)
    log.write_text("\n".join(json.dumps(e) for e in (good, oov)) + "\n")
    with pytest.raises(DatasetError, match=r"episodes\.jsonl:2 \(step 0\): agent 1's action id 9"):
        train_critic.main(args(tmp_path / "run", "--data", str(log)))


# ---------------------------------------------------------------- training

def test_a_diverging_loss_stops_training_and_saves_no_critic(small_data, tmp_path):
    """Returns of 1e30 are finite numbers (the data check lets them through), but their squared
    error overflows float32 at the first step."""
    path = saved(small_data, tmp_path / "huge.npz", ret=np.full_like(small_data.ret, 1e30))
    out = tmp_path / "run"
    with pytest.raises(TrainingDiverged, match=r"diverged at step 1: the loss is inf") as err:
        train_critic.main(args(out, "--data", path, "--chunk", "50", "--checkpoint-seconds", "0"))
    assert "1e+30" in str(err.value)
    assert not (out / "critic.json").exists() and not (out / "params").exists()
    assert not (out / "metrics.json").exists()
    assert not [p for p in (out / "checkpoints").iterdir() if p.name.isdigit()]   # no NaN state checkpointed


def test_batch_zero_from_python_stops_training(small_data, tmp_path):
    """--batch 0 is refused by its range; fit called from Python with batch 0 (a mean over no rows)
    must stop too, not return NaN params."""
    with pytest.raises(UserError, match="--batch must be"):
        train_critic.main(args(tmp_path / "a", "--batch", "0"))
    with pytest.raises(TrainingDiverged, match="step 1: the loss is nan"):
        fit(small_data, np.zeros((2, 6, 8), np.float32), ModelConfig(hidden=16), TrainConfig(steps=10, batch=0),
            tmp_path / "fit", progress=False)


def test_episodes_zero_is_never_the_default(tmp_path):
    with pytest.raises(UserError, match="--episodes must be"):
        train_critic.main(args(tmp_path / "a", "--episodes", "0"))
    with pytest.raises(UserError, match="--episodes must be"):
        TrainCriticConfig(task=TASK, out=str(tmp_path / "b"), episodes=0)
    env = readjax.envs.make(TASK)
    with pytest.raises(ValueError, match="episodes >= 1"):
        collect.collect(env, jax.random.key(0), 0)
    assert not (tmp_path / "a").exists()


# ---------------------------------------------------------------- loading a critic

@pytest.mark.parametrize("name", ["critic.json", "action_embeddings.npy", "params"])
def test_a_truncated_critic_file_is_named(trained, tmp_path, name):
    d = copy_run(trained, tmp_path)
    target = d / name
    if name == "params":       # the largest array file of the orbax checkpoint
        target = max((p for p in target.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    data = target.read_bytes()
    target.write_bytes(data[:len(data) // 2])
    with pytest.raises(CriticFileError) as err:
        readjax.critic.load(d)
    text = str(err.value)
    assert str(d / name) in text and "fresh --out" in text


def test_a_relabelled_critic_with_other_features_is_a_mismatch(trained, tmp_path):
    d = copy_run(trained, tmp_path)
    meta = json.loads((d / "critic.json").read_text())
    other = readjax.envs.make("overcooked/forced_coordination")
    meta.update(score.task_config(other))       # task, its parameters and action texts: check_task passes
    (d / "critic.json").write_text(json.dumps(meta))
    with pytest.raises(CriticMismatch, match=r"takes 139 state features, but overcooked/forced_coordination gives 171"):
        readjax.critic.load(d)
    with pytest.raises(CriticMismatch, match="139 state features"):
        readjax.critic.load(d, other)
    # The embedding table's shape is checked against the task's actions.
    d = copy_run(trained, tmp_path, "table")
    np.save(d / "action_embeddings.npy", np.load(d / "action_embeddings.npy")[:, :4])
    with pytest.raises(CriticMismatch, match=r"action_embeddings\.npy holds an action table of shape \(2, 4, 384\)"):
        readjax.critic.load(d)


# ---------------------------------------------------------------- the command's run directory

@pytest.mark.slow       # 15 s on the 2-core CPU: the full suite only
def test_a_failed_start_does_not_block_the_corrected_command(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(DatasetError, match="no dataset"):
        train_critic.main(args(out, "--data", str(tmp_path / "missing.npz")))
    assert not (out / "config.json").exists()
    metrics = train_critic.main(args(out))          # the corrected command: no ConfigMismatch
    assert metrics["train_steps"] == 200
    assert json.loads((out / "config.json").read_text())["data"] == []


def test_a_rerun_of_a_finished_run_keeps_its_metrics(trained, capsys):
    before = (trained / "metrics.json").read_bytes()
    assert json.loads(before)["final_loss"] is not None
    again = train_critic.main(args(trained))
    assert (trained / "metrics.json").read_bytes() == before
    assert again["final_loss"] == json.loads(before)["final_loss"]
    assert "is complete" in capsys.readouterr().out


def test_a_finished_run_gated_before_the_ranking_check_is_measured_again(trained, tmp_path, capsys):
    """A finished run whose records predate the ranking check is named in a WARNING, and started
    again gets the ranking part measured on its saved critic: the numbers of the first run's gate
    (the same cached gate states, the same params)."""
    out = copy_run(trained, tmp_path)
    metrics, meta = (json.loads((out / f).read_text()) for f in ("metrics.json", "critic.json"))
    rank_keys = ("ranking", "selection_comparison", "rank_accuracy")
    assert all(k in metrics for k in rank_keys) and "rank_accuracy" in meta["quality"]
    old_metrics = {k: v for k, v in metrics.items() if k not in rank_keys}
    old_metrics["quality"] = {k: v for k, v in metrics["quality"].items() if not k.startswith("rank_")}
    meta["quality"] = old_metrics["quality"]
    save_json(out / "metrics.json", old_metrics)
    save_json(out / "critic.json", meta)
    from readjax.critic import quality
    line = quality.warning(TASK, str(out), meta["quality"])
    assert line and "gated before the ranking check" in line
    train_critic.main(args(out))
    assert "gated before the ranking check; measuring it" in capsys.readouterr().out
    again = json.loads((out / "metrics.json").read_text())
    for k in ("rank_accuracy", "rank_pairs", "rank_accuracy_ci"):
        assert again["ranking"][k] == metrics["ranking"][k], k
    stored = json.loads((out / "critic.json").read_text())["quality"]
    assert stored["rank_accuracy"] == metrics["ranking"]["rank_accuracy"]
    assert stored["passed"] == metrics["quality"]["passed"]


def test_a_config_mismatch_names_the_file_and_the_flag(trained):
    with pytest.raises(run_dir.ConfigMismatch) as err:
        train_critic.main(args(trained, "--gamma", "0.5"))
    assert str(trained / "config.json") in str(err.value) and "--gamma 0.8 there, 0.5 now" in str(err.value)


def test_config_json_records_the_profiles_count_where_episodes_is_left_out(tmp_path):
    """So that a profile's count may change: a run collected under the old count stays that run."""
    cfg = TrainCriticConfig(task=TASK, out=str(tmp_path / "run"))
    job = pipeline.prepare(cfg, "disabled").args[0]          # nothing written yet
    assert cfg.episodes is None and job.config["episodes"] == readjax.envs.profile(TASK).episodes == 300_000
    assert not (tmp_path / "run").exists()


def test_a_tasks_own_count_is_its_default_and_its_runs_identity(tmp_path):
    """A profile's `task_episodes` (Make Sandwich's recipe4) is the task's default, recorded as such;
    the family's other tasks keep the family's count, and an older null means the task's own."""
    counts = {}
    for task in ("sandwich/recipe4", "sandwich/recipe1"):
        cfg = TrainCriticConfig(task=task, out=str(tmp_path / task))
        config = pipeline.prepare(cfg, "disabled").args[0].config
        counts[task] = config["episodes"]
        assert counts[task] == readjax.envs.profile(task).episodes_for(task)
        null = run_dir.identity(dict(config, episodes=None))
        assert null["episodes"] == counts[task]
    assert counts == {"sandwich/recipe4": 10_000, "sandwich/recipe1": 2_000}
    with pytest.raises(ValueError, match="task_episodes name tasks of other families"):
        dataclasses.replace(readjax.envs.profile("sandwich/recipe1"), task_episodes={"sort/sort1": 5})
    with pytest.raises(ValueError, match="episodes >= 1"):
        dataclasses.replace(readjax.envs.profile("sandwich/recipe1"), task_episodes={"sandwich/recipe2": 0})


def test_an_older_config_json_without_the_count_is_the_run_its_dataset_collected(trained, tmp_path):
    """A config.json written before the count was recorded has `episodes: null` where --episodes was
    left out: its dataset says what the profile's count was then (200 here), not today's profile."""
    out = tmp_path / "run"
    shutil.copytree(trained, out)
    config = json.loads((out / "config.json").read_text())
    assert config["episodes"] == 200
    save_json(out / "config.json", dict(config, episodes=None))
    given = args(out)
    i = given.index("--episodes")
    profile_count = given[:i] + given[i + 2:]                   # --episodes left out
    with pytest.raises(run_dir.ConfigMismatch) as err:           # today's count is 300,000: another run
        train_critic.main(profile_count)
    assert "--episodes 200 there, 300000 now" in str(err.value)
    cfg = TrainCriticConfig(**dict(config, out=str(out), episodes=None))
    assert run_dir.find_run(tmp_path, cfg) is None
    assert run_dir.find_run(tmp_path, dataclasses.replace(cfg, episodes=200)) == out
    metrics = train_critic.main(args(out))                      # --episodes 200: that run, complete
    assert metrics["train_steps"] == 200 and json.loads((out / "config.json").read_text())["episodes"] is None


@pytest.mark.parametrize("mode, refused", [("", False), ("bogus", True)], ids=["empty", "bogus"])
@pytest.mark.slow       # 14 s on the 2-core CPU: the full suite only
def test_an_invalid_wandb_mode_fails_before_collection(tmp_path, monkeypatch, mode, refused):
    """An empty WANDB_MODE (a shell leftover) is unset: the flag's mode (disabled) counts."""
    monkeypatch.setenv("WANDB_MODE", mode)
    out = tmp_path / "run"
    if not refused:
        assert train_critic.main(args(out))["train_steps"] == 200 and not (out / "wandb").exists()
        return
    with pytest.raises(UserError, match="WANDB_MODE .*offline, online, disabled"):
        train_critic.main(args(out))
    assert not out.exists()      # nothing collected, no config.json


# ---------------------------------------------------------------- strict JSON

def test_nan_is_written_as_null(tmp_path):
    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))

    save_json(tmp_path / "metrics.json", {"r2": [float("nan"), 0.5], "loss": np.float32("inf"),
                                          "corr": np.float64("-inf"), "n": np.int64(3), "ok": True})
    assert strict((tmp_path / "metrics.json").read_text()) == {"r2": [None, 0.5], "loss": None, "corr": None,
                                                               "n": 3, "ok": True}
    env = readjax.envs.make(TASK)
    from readjax.critic import model
    params = model.init_params(2, 139, 8, ModelConfig(hidden=16))
    score.save(tmp_path / "critic", params, np.zeros((2, 6, 8), np.float32),
               dict(score.task_config(env), gamma=0.8, feature_dim=139, model={"hidden": 16, "depth": 1},
                    sign_agreement=math.nan))
    assert strict((tmp_path / "critic" / "critic.json").read_text())["sign_agreement"] is None


def test_a_critic_checks_the_task_it_scores_and_names_the_field():
    import readjax.envs
    from readjax.critic import score
    meta = score.task_config(readjax.envs.make("overcooked/cramped_room"))
    score.check_task(meta, readjax.envs.make("overcooked/cramped_room"))        # the same task: fine
    with pytest.raises(score.CriticMismatch, match="horizon=20.*horizon=40"):
        score.check_task(meta, readjax.envs.make("overcooked/cramped_room", horizon=40))
    with pytest.raises(score.CriticMismatch, match="not 'overcooked/forced_coordination'"):
        score.check_task(meta, readjax.envs.make("overcooked/forced_coordination"))
    with pytest.raises(score.CriticMismatch, match="action texts for Agent1"):
        score.check_task(dict(meta, actions=[meta["actions"][0], meta["actions"][1][:-1]]),
                         readjax.envs.make("overcooked/cramped_room"))


def test_incomplete_evaluate_episodes_are_not_critic_data(tmp_path):
    from readjax.critic.dataset import Dataset
    step = {"features": [0.0, 1.0], "joint_action": [0, 1], "reward": 1.0}
    good = {"task": "t/x", "steps": [step, step]}
    log = tmp_path / "episodes.jsonl"
    log.write_text(json.dumps(good) + "\n" + json.dumps(dict(good, complete=False, steps=[step] * 5)) + "\n"
                   + json.dumps(dict(good, complete=True)) + "\n")
    data = Dataset.from_episodes(log, gamma=0.5, task="t/x")
    assert len(data) == 4 and data.meta["episodes"] == 2

"""wandb: train_critic's and evaluate's offline runs hold their dashboards (read back from
the run's .wandb file and its files/ folder: summary keys, the tables, charts, images and the critic
artifact), evaluate consumes a `wandb:` critic from the artifact cache, and an empty WANDB_MODE is
unset."""

from __future__ import annotations

import json
import os
import shutil
import struct
import types
from pathlib import Path

import numpy as np
import pytest

from experiments import evaluate, train_critic
from readjax import wandb_log
from readjax.critic.dataset import Dataset
from readjax.envs.gif import write_gif
from readjax.errors import UserError
from readjax.planning import episode_log, run_store

TASK = "overcooked/cramped_room"
TINY = ["--task", TASK, "--episodes", "24", "--steps", "300", "--batch", "64", "--chunk", "100",
        "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "8", "--agreement-rollouts", "2", "--progress", "false"]
SPEC = "wandb:me/readjax/critic-overcooked-cramped_room:v0"
SECRET = "sk-readjax-test-0123456789"     # in the environment of the runs; never in their files


# ------------------------------------------------------------------ reading an offline run
def _records(path: Path):
    """The protobuf records of a run-*.wandb file (wandb's LevelDB-log format: a 7-byte header, then
    32 KiB blocks of chunks, each with a 4-byte checksum, a 2-byte length and a 1-byte type)."""
    from wandb.proto import wandb_internal_pb2 as pb
    raw = path.read_bytes()
    assert raw[:4] == b":W&B", f"{path} is not a wandb run file"
    pos, block, buf = 7, 32768, b""
    while pos + 7 <= len(raw):
        left = block - pos % block
        if left < 7:           # a block's tail too short for a chunk header is padding
            pos += left
            continue
        _, n, kind = struct.unpack("<IHB", raw[pos:pos + 7])
        if n == 0 and kind == 0:
            pos += left
            continue
        buf += raw[pos + 7:pos + 7 + n]
        pos += 7 + n
        if kind in (1, 4):     # a full record, or the last chunk of one
            record = pb.Record()
            record.ParseFromString(buf)
            buf = b""
            yield record


def _put(target: dict, item) -> None:
    keys = list(item.nested_key) or [item.key]
    for k in keys[:-1]:
        target = target.setdefault(k, {})
    target[keys[-1]] = json.loads(item.value_json)


class OfflineRun:
    """One offline run of `folder/wandb`: its run record, merged summary, history rows, config
    updates, metric definitions and artifacts."""

    def __init__(self, folder: Path):
        found = sorted(Path(folder, "wandb").glob("offline-run-*/run-*.wandb"))
        assert len(found) == 1, f"expected one offline run in {folder}/wandb, found {found}"
        self.dir = found[0].parent
        self.summary, self.history, self.config, self.artifacts, self.metrics, self.run = {}, [], {}, [], [], None
        for r in _records(found[0]):
            kind = r.WhichOneof("record_type")
            if kind == "run":
                self.run = r.run
                for item in r.run.config.update:
                    _put(self.config, item)
            elif kind == "config":
                for item in r.config.update:
                    _put(self.config, item)
            elif kind == "summary":
                for item in r.summary.update:
                    _put(self.summary, item)
            elif kind == "history":
                row = {}
                for item in r.history.item:
                    _put(row, item)
                self.history.append(row)
            elif kind == "artifact":
                self.artifacts.append(r.artifact)
            elif kind == "metric":
                self.metrics.append(r.metric)

    def table(self, key: str) -> dict:
        """The table logged under `key` (its .table.json in files/), checked against its summary entry."""
        entry = self.summary[key]
        assert entry["_type"] == "table-file", entry
        data = json.loads((self.dir / "files" / entry["path"]).read_text())
        assert (len(data["data"]), len(data["columns"])) == (entry["nrows"], entry["ncols"])
        return data

    def chart(self, key: str) -> dict:
        """A wandb.plot chart: its panel in the config and its table."""
        panel = self.config["_wandb"]["visualize"][key]
        assert panel["panel_type"] == "Vega2", panel
        return self.table(f"{key}_table")


# ------------------------------------------------------------------ the runs
@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One tiny critic trained offline, cached as artifact SPEC, and one evaluation consuming it
    in reproduce's layout OUT/TABLE/RUN (OUT/overcooked/runs)."""
    base = tmp_path_factory.mktemp("wandb")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("WANDB_MODE", "offline")
        mp.setenv("READJAX_WANDB_ARTIFACTS", str(base / "artifacts"))
        mp.setenv("OPENAI_API_KEY", SECRET)
        critic = base / "critic"
        metrics = train_critic.main(TINY + ["--out", str(critic)])
        cached = base / "artifacts" / "me" / "readjax" / "critic-overcooked-cramped_room" / "v0"
        cached.mkdir(parents=True)
        for name in wandb_log.CRITIC_FILES:       # what downloading the artifact puts there
            (shutil.copytree if (critic / name).is_dir() else shutil.copy)(critic / name, cached / name)
        out = base / "overcooked" / "runs"
        rows = evaluate.main(["--task", TASK, "--method", "read-j", "central", "--llm", "noisy-oracle:eps=0.3",
                              "--seeds", "1", "--critic", SPEC, "--out", str(out), "--progress", "false"])
    return {"critic": critic, "metrics": metrics, "eval": out, "rows": rows, "base": base}


@pytest.mark.slow       # 24 s on the 2-core CPU: the full suite only
def test_train_critic_logs_curves_heads_dataset_agreement_and_the_critic_artifact(runs):
    run = OfflineRun(runs["critic"])
    metrics = runs["metrics"]
    assert run.run.job_type == "train_critic" and TASK in run.run.tags
    # the loss curve: one point per chunk of 100 steps, against train/step
    curve = [(h["train/step"], h["train/loss"]) for h in run.history if "train/loss" in h]
    assert [s for s, _ in curve] == [100, 200, 300] and all(np.isfinite(v) for _, v in curve)
    # per head: train and held-out MSE / R^2, the held-out ones those of metrics.json
    heads = run.table("critic/heads")
    assert heads["columns"] == ["head", "train_mse", "train_r2", "heldout_mse", "heldout_r2"]
    assert [r[0] for r in heads["data"]] == ["00", "01", "10", "11"]
    for i, b in enumerate(("00", "01", "10", "11")):
        assert run.summary[f"head/{b}/heldout_r2"] == pytest.approx(metrics["r2"][i])
        assert run.summary[f"head/{b}/heldout_mse"] == pytest.approx(metrics["mse"][i])
        assert 0 <= run.summary[f"head/{b}/train_mse"] and run.summary[f"head/{b}/train_r2"] <= 1
    assert [r[4] for r in run.chart("critic/heldout_r2")["data"]] == pytest.approx(metrics["r2"])
    run.chart("critic/heldout_mse")
    # the sign agreement and the dataset
    assert run.summary["sign_agreement"] == pytest.approx(metrics["sign_agreement"])
    assert run.summary["data/episodes"] == 24 and run.summary["data/steps"] == metrics["dataset_steps"]
    assert 0 <= run.summary["data/success_rate"] <= 1
    data = Dataset.load(runs["critic"] / "dataset.npz")     # episodes with steps in the data (an
    returns = run.summary["data/episode_return"]             # exploring start may end at once)
    assert returns["_type"] == "histogram" and sum(returns["values"]) == len(np.unique(data.episode))
    assert sum(run.summary["data/return_to_go"]["values"]) == metrics["dataset_steps"]
    # the critic folder as an artifact of type critic
    art = next(a for a in run.artifacts if a.type == "critic")
    assert art.name == "critic-overcooked-cramped_room" == run.summary["critic_artifact"]
    files = {m.path for m in art.manifest.contents}
    assert {"critic.json", "metrics.json", "action_embeddings.npy"} <= files
    assert any(f.startswith("params/") for f in files)
    assert json.loads(art.metadata)["task"] == TASK


@pytest.mark.slow       # 36 s alone on the 2-core CPU (the runs fixture): the full suite only
def test_train_critic_logs_per_head_curves_per_chunk(runs):
    """Each chunk's row holds every head's train loss and held-out MSE / R^2 (against train/step) and
    the selection states' ranking accuracy, the points of metrics.json's held-out curve; the heads'
    train losses average to train/loss (the same window of steps)."""
    run = OfflineRun(runs["critic"])
    metrics = json.loads((runs["critic"] / "metrics.json").read_text())
    keys = [f"head/{b}/{k}" for b in ("00", "01", "10", "11") for k in ("train_loss", "heldout_mse", "heldout_r2")]
    rows = [h for h in run.history if "head/11/heldout_r2" in h]
    assert [h["train/step"] for h in rows] == [100, 200, 300]
    for h in rows:
        assert all(np.isfinite(h[k]) for k in keys), h
        assert np.mean([h[f"head/{b}/train_loss"] for b in ("00", "01", "10", "11")]) == \
            pytest.approx(h["train/loss"], rel=1e-5)
    assert len({h["head/11/heldout_r2"] for h in rows}) > 1         # a curve, not one value repeated
    # the held-out values are the selection half's, each chunk's point of metrics.json's curve, with the
    # ranking accuracy of the selection states
    for h, point in zip(rows, metrics["heldout_curve"]):
        heads = ("00", "01", "10", "11")
        assert np.mean([h[f"head/{b}/heldout_mse"] for b in heads]) == pytest.approx(point["mse"], rel=1e-6)
        assert min(h[f"head/{b}/heldout_r2"] for b in heads) == pytest.approx(point["r2_min"], rel=1e-6, abs=1e-9)
        got, want = h.get("select/rank_accuracy"), point.get("rank_accuracy")
        assert (got is None) == (want is None) and (want is None or got == pytest.approx(want))
    assert any("select/rank_accuracy" in h for h in rows)      # expert data: its rollouts resolve pairs
    assert {(m.glob_name, m.step_metric) for m in run.metrics} >= {("train/*", "train/step"), ("head/*", "train/step")}


@pytest.mark.slow       # the runs fixture (36 s alone on the 2-core CPU): the full suite only
def test_evaluate_logs_the_episodes_table_results_charts_and_groups_by_table(runs):
    run = OfflineRun(runs["eval"])
    assert run.run.job_type == "evaluate" and run.run.run_group == "overcooked"     # reproduce's TABLE
    assert set(run.run.tags) == {"noisy-oracle:eps=0.3", "simulated"}
    assert run.config["critic"] == [SPEC]          # offline: the artifact is named, not linked
    assert "api_key_env" not in run.config
    episodes = run.table("episodes")
    assert episodes["columns"] == list(wandb_log.EPISODE_COLUMNS) and len(episodes["data"]) == 2
    logged = {(r[0], r[1]): dict(zip(episodes["columns"], r)) for r in episodes["data"]}
    on_disk = {(e["task"], e["method"]): e for e in episode_log.load_episodes(runs["eval"] / episode_log.EPISODES)}
    assert logged.keys() == on_disk.keys() == {(TASK, "read-j"), (TASK, "central")}
    for k, e in on_disk.items():
        assert {c: logged[k][c] for c in ("seed", "success", "es", "nq", "prompt_tokens", "failed_queries")} == \
               {c: e[c] for c in ("seed", "success", "es", "nq", "prompt_tokens", "failed_queries")}
    for row in runs["rows"]:
        for key in wandb_log.RESULT_KEYS:
            assert run.summary[f"results/{row['task']}/{row['method']}/{key}"] == row[key]
    for name, key in (("SR", "sr"), ("ES", "es"), ("NQ", "nq")):
        chart = run.chart(f"charts/{name}")
        assert chart["columns"] == ["method", name]
        assert dict(chart["data"]) == {r["method"]: r[key] for r in runs["rows"]}
    image = run.summary["charts/summary"]
    assert image["_type"] == "image-file" and (run.dir / "files" / image["path"]).stat().st_size > 1000
    # one replayed episode per (task, method), as videos, and the GIFs beside the run
    gifs = sorted(p.name for p in (runs["eval"] / "replays").glob("*.gif"))
    assert gifs == sorted(f"{TASK.replace('/', '_')}_{m}_s0.gif" for m in ("read-j", "central"))
    assert run.summary["replays"]["count"] == 2


@pytest.mark.slow       # the runs fixture (36 s alone on the 2-core CPU): the full suite only
def test_no_api_key_is_in_the_runs_files(runs):
    for folder in (runs["critic"] / "wandb", runs["eval"] / "wandb"):
        for f in folder.rglob("*"):
            if f.is_file():
                assert SECRET.encode() not in f.read_bytes(), f


@pytest.mark.slow       # the runs fixture (36 s alone on the 2-core CPU): the full suite only
def test_an_uncached_wandb_critic_offline_and_a_malformed_spec_are_refused(runs, monkeypatch, tmp_path):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("READJAX_WANDB_ARTIFACTS", str(runs["base"] / "artifacts"))
    argv = ["--task", TASK, "--method", "read-j", "--llm", "noisy-oracle", "--seeds", "1", "--progress", "false",
            "--out", str(tmp_path / "o")]
    missing = runs["base"] / "artifacts" / "me" / "readjax" / "critic-overcooked-cramped_room" / "v7"
    with pytest.raises(UserError, match=f"offline .*{missing} holds no copy .*local folder"):
        evaluate.main(argv + ["--critic", SPEC.replace(":v0", ":v7")])
    with pytest.raises(UserError, match="wandb:ENTITY/PROJECT/NAME:VERSION"):
        evaluate.main(argv + ["--critic", "wandb:critic-overcooked-cramped_room"])
    assert not (tmp_path / "o").exists()


@pytest.mark.slow       # the runs fixture (36 s alone on the 2-core CPU): the full suite only
def test_a_wandb_critic_is_downloaded_into_the_cache(runs, monkeypatch, tmp_path):
    """Online resolution with wandb's public API replaced (no network here): a version is fetched
    once, an alias every time unless offline, a failure is one UserError and leaves nothing behind."""
    import wandb
    asked = []

    class Api:
        def artifact(self, name, type=None):
            asked.append((name, type))
            if "missing" in name:
                raise ValueError(f"artifact {name} not found")
            return types.SimpleNamespace(download=lambda root: [
                (shutil.copytree if (runs["critic"] / f).is_dir() else shutil.copy)(runs["critic"] / f, Path(root) / f)
                for f in wandb_log.CRITIC_FILES])

    monkeypatch.setattr(wandb, "Api", Api)
    monkeypatch.setenv("READJAX_WANDB_ARTIFACTS", str(tmp_path))
    d = wandb_log.critic_dir("wandb:me/readjax/critic-x:v3", "disabled")
    assert Path(d) == tmp_path / "me" / "readjax" / "critic-x" / "v3" and (Path(d) / "params").is_dir()
    assert run_store.critic_fingerprint(d) == run_store.critic_fingerprint(runs["critic"])
    assert wandb_log.critic_dir("wandb:me/readjax/critic-x:v3", "online") == d and len(asked) == 1
    for mode in ("online", "online", "offline"):
        wandb_log.critic_dir("wandb:me/readjax/critic-x:latest", mode)
    assert asked[1:] == [("me/readjax/critic-x:latest", "critic")] * 2
    with pytest.raises(UserError, match="cannot fetch the artifact .*not found.*wandb login"):
        wandb_log.critic_dir("wandb:me/readjax/missing:v0", "online")
    assert sorted(p.name for p in (tmp_path / "me" / "readjax").iterdir()) == ["critic-x", "missing"]
    assert list((tmp_path / "me" / "readjax" / "missing").iterdir()) == []


def test_replays_are_logged_as_videos(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    gifs = [write_gif([np.full((8, 8, 3), c + i, np.uint8) for c in (0, 100, 200)], tmp_path / f"ep{i}.gif")
            for i in range(2)]
    run = wandb_log.init("offline", project="readjax", dir=str(tmp_path))
    wandb_log.log_replays(run, gifs)
    run.finish()
    offline = OfflineRun(tmp_path)
    logged = next((h["replays"] for h in offline.history if "replays" in h), None)
    assert logged is not None, f"no history row holds replays: {offline.history} (summary {offline.summary})"
    assert logged["_type"] == "videos" and logged["count"] == 2, logged
    videos = sorted((OfflineRun(tmp_path).dir / "files" / "media" / "videos").rglob("*.gif"))
    assert len(videos) == 2 and all(v.read_bytes()[:3] == b"GIF" for v in videos)


def test_online_without_a_login_runs_offline(tmp_path, monkeypatch, capsys):
    for name in ("WANDB_MODE", "WANDB_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))          # no ~/.netrc, no wandb settings
    monkeypatch.setenv("NETRC", str(tmp_path / "netrc"))
    run = wandb_log.init("online", project="readjax", dir=str(tmp_path))
    assert run.offline
    run.finish()
    assert "Logging offline instead" in capsys.readouterr().err
    OfflineRun(tmp_path)


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_an_empty_wandb_mode_is_unset(runs, tmp_path, monkeypatch):
    """A shell's leftover `WANDB_MODE=` runs train_critic to completion in its default mode (offline):
    the empty variable is removed before wandb reads it (in this process, on the fixture's data)."""
    out = tmp_path / "run"
    monkeypatch.setenv("WANDB_MODE", "")
    train_critic.main(TINY + ["--out", str(out), "--data", str(runs["critic"] / "dataset.npz")])
    assert "WANDB_MODE" not in os.environ
    assert (out / "metrics.json").exists()
    assert OfflineRun(out).summary["critic_artifact"] == "critic-overcooked-cramped_room"

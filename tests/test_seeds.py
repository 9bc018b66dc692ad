"""`train_critic --seeds K`: K critics in one vmapped program."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import readjax.critic
from readjax.critic import checkpoint, collect, model, seeds
from readjax.critic.train import TrainConfig, fit

TINY = ["--task", "overcooked/cramped_room", "--episodes", "24", "--steps", "300", "--batch", "64",
        "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "8", "--agreement-rollouts", "2", "--progress", "false", "--hidden", "64"]


@pytest.fixture(scope="module")
def small():
    env = readjax.envs.make("overcooked/cramped_room")
    data = collect.collect(env, jax.random.key(3), 24, collect.CollectConfig(behavior="expert"), progress=False)
    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    return data, table, model.ModelConfig(hidden=32), TrainConfig(steps=200, chunk=100, batch=64)


def _close(a, b, rtol=1e-4, atol=1e-5):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@pytest.mark.slow       # 23 s on the 2-core CPU: the full suite only
def test_vmapped_seeds_equal_separate_runs(tmp_path, small):
    data, table, mcfg, cfg = small
    cfg = dataclasses.replace(cfg, seed=5)
    params, metrics = seeds.fit_seeds(data, table, mcfg, cfg, seeds.seed_values(5, 3), tmp_path / "k3",
                                      progress=False, mode="vmap")
    mapped, _ = seeds.fit_seeds(data, table, mcfg, cfg, [5, 6, 7], tmp_path / "map", progress=False, mode="map")
    _close(mapped, params)     # lax.map (the CPU's default) and vmap: the same critics
    assert [m["seed"] for m in metrics] == [5, 6, 7]
    for i, s in enumerate((5, 6, 7)):
        p, m = fit(data, table, mcfg, dataclasses.replace(cfg, seed=s), tmp_path / f"s{s}", progress=False)
        _close(params[i], p)       # own initialisation, own batch order, own split: the seed's own run
        assert metrics[i]["train_size"] == m["train_size"] and metrics[i]["held_out_size"] == m["held_out_size"]
        np.testing.assert_allclose(metrics[i]["r2"], m["r2"], rtol=1e-4)
        np.testing.assert_allclose(metrics[i]["final_loss"], m["final_loss"], rtol=1e-4)
    assert not np.allclose(params[0]["bias"], params[1]["bias"])   # the seeds differ


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_seeds_resume_exactly(tmp_path, small):
    data, table, mcfg, cfg = small
    straight, _ = seeds.fit_seeds(data, table, mcfg, cfg, [0, 1], tmp_path / "a", progress=False)

    def killed_after_first_chunk(_):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        seeds.fit_seeds(data, table, mcfg, cfg, [0, 1], tmp_path / "b", log=killed_after_first_chunk, progress=False)
    assert checkpoint.TrainCheckpoints(tmp_path / "b").all_steps() == [100]
    resumed, m = seeds.fit_seeds(data, table, mcfg, cfg, [0, 1], tmp_path / "b", progress=False)
    assert m[0]["resumed_from"] == 100 and m[1]["train_steps"] == 200
    _close(straight, resumed, rtol=1e-5, atol=1e-6)


HEADS = ("00", "01", "10", "11")


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_each_chunk_logs_the_per_head_curves(tmp_path, small):
    """fit and fit_seeds hand `log` each chunk's per-head train loss and held-out MSE / R^2; the
    last chunk's held-out values are the returned metrics' (--seeds K: their mean and spread)."""
    data, table, mcfg, cfg = small
    rows = []
    _, m = fit(data, table, mcfg, cfg, tmp_path / "one", progress=False, log=rows.append)
    assert [r["train/step"] for r in rows] == [100, 200]
    assert [rows[-1][f"head/{b}/heldout_r2"] for b in HEADS] == m["r2"]
    assert [rows[-1][f"head/{b}/heldout_mse"] for b in HEADS] == m["mse"]
    assert np.mean([rows[-1][f"head/{b}/train_loss"] for b in HEADS]) == pytest.approx(m["final_loss"], rel=1e-5)
    rows = []
    _, ms = seeds.fit_seeds(data, table, mcfg, cfg, [0, 1], tmp_path / "two", progress=False, log=rows.append)
    assert [r["train/step"] for r in rows] == [100, 200]
    last, r2 = rows[-1], np.array([x["r2"] for x in ms])
    for i, b in enumerate(HEADS):
        assert last[f"head/{b}/heldout_r2_mean"] == pytest.approx(r2[:, i].mean())
        assert last[f"head/{b}/heldout_r2_std"] == pytest.approx(r2[:, i].std())
        assert np.isfinite(last[f"head/{b}/train_loss_mean"]) and f"head/{b}/heldout_r2" not in last
    assert last["train/loss"] == pytest.approx(np.mean([last["train/loss_seed_0"], last["train/loss_seed_1"]]))
    assert [last["train/loss_seed_0"], last["train/loss_seed_1"]] == [x["final_loss"] for x in ms]


def _files(d):
    return sorted({p.relative_to(d).parts[0] for p in d.rglob("*")} - {"wandb"})


@pytest.mark.slow       # 91 s on the 2-core CPU: the full suite only
def test_train_critic_seeds_command(tmp_path, monkeypatch):
    from experiments import train_critic
    monkeypatch.setenv("WANDB_MODE", "disabled")
    out = tmp_path / "k3"
    train_critic.main(TINY + ["--out", str(out), "--seeds", "3", "--seed", "2"])
    summary = json.loads((out / "seeds.json").read_text())
    assert summary["seeds"] == [2, 3, 4] and len(summary["r2"]["mean"]) == 4
    for i in range(3):
        d = out / f"seed_{i}"
        for name in ("critic.json", "metrics.json", "action_embeddings.npy", "params"):
            assert (d / name).exists(), (d, name)
        m = json.loads((d / "metrics.json").read_text())
        assert m["seed"] == 2 + i and len(m["r2"]) == 4 and "sign_agreement" in m
        assert summary["r2"]["per_seed"][i] == pytest.approx(m["r2"])
    a, b = readjax.critic.load(out, seed=1), readjax.critic.load(out / "seed_1")
    _close(a.params, b.params, rtol=0, atol=0)
    with pytest.raises(FileNotFoundError, match="seed_3"):
        readjax.critic.load(out, seed=3)
    # Seed 1 of the program is the single-seed run with --seed 3 on the same data.
    single = tmp_path / "single"
    m1 = train_critic.main(TINY + ["--out", str(single), "--seed", "3", "--data", str(out / "dataset.npz")])
    _close(a.params, readjax.critic.load(single).params)
    m = json.loads((out / "seed_1" / "metrics.json").read_text())
    np.testing.assert_allclose(m["r2"], m1["r2"], atol=1e-4)
    assert m["sign_agreement"] == pytest.approx(m1["sign_agreement"], abs=1e-6)
    # A finished run started again is left as it is.
    before = (out / "seeds.json").read_bytes()
    train_critic.main(TINY + ["--out", str(out), "--seeds", "3", "--seed", "2"])
    assert (out / "seeds.json").read_bytes() == before
    # --seeds 1 is the single-critic run: the same files, config.json, metrics and params.
    one = tmp_path / "one"
    m2 = train_critic.main(TINY + ["--out", str(one), "--seed", "3", "--data", str(out / "dataset.npz"), "--seeds", "1"])
    assert _files(single) == _files(one) and not (one / "seeds.json").exists()
    configs = [json.loads((d / "config.json").read_text()) for d in (single, one)]
    assert (
        {k: v for k, v in configs[0].items() if k != "out"} == {k: v for k, v in configs[1].items() if k != "out"})
    assert "seeds" not in configs[1]
    from readjax.critic.training_run import TIMINGS as timing
    assert {k: v for k, v in m1.items() if k not in timing} == {k: v for k, v in m2.items() if k not in timing}
    _close(readjax.critic.load(single).params, readjax.critic.load(one).params, rtol=0, atol=0)

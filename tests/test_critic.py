"""The critic: data, returns, the encoder cache, exact recovery of Q^mu, scoring identities, resume, CLI."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import readjax.critic
import readjax.envs
from readjax.critic import checkpoint, collect, model, selection, text_encoder
from readjax.critic.dataset import Dataset, DatasetError
from readjax.critic.score import Critic
from readjax.critic.train import TrainConfig, evaluate, fit
from readjax.envs import rollout
from readjax.envs.rollout import returns_to_go
from tiny_mdp import GAMMA, HORIZON, USED_STEPS, TinyGame, exact_q


def test_returns_to_go_restart_at_episode_ends():
    r = np.array([0, 1, 0, 2, 0, 0, 1], np.float32)
    d = np.array([0, 0, 1, 0, 1, 0, 1], bool)
    np.testing.assert_allclose(returns_to_go(r, d, 0.5), [0.5, 1, 0, 2, 0, 0.5, 1])


@pytest.mark.slow       # 10 s alone on the 2-core CPU: the full suite only
def test_the_work_queue_gives_each_episodes_scan_return(cramped):
    """The Monte-Carlo returns' work queue (fewer slots than episodes, so ended episodes' slots take
    new ones; a capacity that splits the episodes unevenly; exploring actions at several steps and
    none) gives each episode the discounted return the scan engine records for it."""
    env = cramped.env
    n, steps, gamma = 40, env.params.horizon + 1, 0.8
    k_start, k_keys, k_act, k_when = jax.random.split(jax.random.key(3), 4)
    state = jax.vmap(env.reset_random)(jax.random.split(k_start, n))
    keys = jax.vmap(lambda k: jax.random.split(k, steps))(jax.random.split(k_keys, n))
    forced = jax.random.randint(k_when, (n,), 0, steps + 3)          # beyond the steps: never forced
    starts = rollout.Starts(state, keys, forced, rollout.random_joint_action(env, k_act, (n,)))
    policy = collect.behavior_policy(env, "eps-expert", 0.3)
    rec = rollout.runner(env, policy, features=False)(starts)
    want = np.asarray(returns_to_go(rec.reward, rec.done, gamma)[:, 0])
    lengths = np.asarray(rec.valid).sum(1)
    assert lengths.min() < lengths.max() and np.abs(want).max() > 0   # episodes end at different steps
    got = rollout.returns_runner(env, policy, gamma, slots=6, capacity=16)(starts)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got.shape == (n,)


def test_collection_is_consistent_and_covers_random_starts(cramped):
    env = cramped.env
    cfg = collect.CollectConfig(behavior="eps-expert", eps=0.2, random_start=0.5, explore=0.0, gamma=0.9)
    data = collect.collect(env, jax.random.key(0), 64, cfg)
    assert data.meta["episodes"] == 64 and data.meta["steps"] == len(data)
    assert data.features.shape == (len(data), env.features(env.reset()).shape[0])
    np.testing.assert_allclose(data.ret, returns_to_go(data.reward, data.done, 0.9), rtol=1e-5, atol=1e-6)
    assert data.done.sum() == 64   # every episode ends (success or horizon) exactly once
    assert set(np.unique(data.reward)) <= {0.0, 1.0}   # a delivery counts 1 for the critic
    firsts = data.features[np.r_[0, np.flatnonzero(data.done[:-1]) + 1]]
    standard = np.asarray(env.features(env.reset()))
    n_standard = (np.abs(firsts - standard).sum(1) == 0).sum()
    assert 10 < n_standard < 54   # about half the episodes start from reset_random states
    with pytest.raises(ValueError, match="unknown behavior"):
        collect.behavior_policy(env, "greedy")


@pytest.mark.slow       # 12 s on the 2-core CPU (its own programs' compiles): the full suite only
def test_the_padded_last_chunk_gives_the_unpadded_episodes(cramped, monkeypatch):
    """On the device `collect` runs its shorter last chunk at the chunk's width and cuts it back
    (one compiled shape): the dataset is the one of chunks run at their own widths."""
    env, cfg = cramped.env, collect.CollectConfig(behavior="eps-expert", eps=0.3, random_start=0.5, explore=0.5)
    assert collect.padded_width(env, 10, 4) == 4 and collect.padded_width(env, 4, 4) is None
    padded = collect.collect(env, jax.random.key(5), 10, cfg, chunk=4, progress=False)
    monkeypatch.setattr(collect, "padded_width", lambda *_: None)
    plain = collect.collect(env, jax.random.key(5), 10, cfg, chunk=4, progress=False)
    assert padded.meta == plain.meta and set(plain.episode) == set(range(10))
    for f in ("features", "actions", "reward", "done", "ret", "episode"):
        np.testing.assert_array_equal(getattr(padded, f), getattr(plain, f), err_msg=f)
    monkeypatch.undo()
    monkeypatch.setattr(collect, "host_stepping", lambda _: True)
    assert collect.padded_width(env, 10, 4) is None     # on the host the padding would be stepped


def test_dataset_files_and_logged_episodes(tmp_path, cramped):
    env = cramped.env
    data = collect.collect(env, jax.random.key(1), 8, collect.CollectConfig(behavior="random"))
    back = Dataset.load(data.save(tmp_path / "d.npz"))
    assert back.meta == data.meta and np.array_equal(back.features, data.features)
    with pytest.raises(DatasetError, match="no dataset"):
        Dataset.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readjax dataset"):
        Dataset.load(tmp_path / "junk.npz")

    f = np.asarray(env.features(env.reset())).tolist()
    episodes = [{"task": "overcooked/cramped_room", "steps": [
        {"features": f, "joint_action": [0, 5], "reward": 0.0},
        {"features": f, "joint_action": [4, 4], "reward": 20.0}]},
        {"task": "overcooked/forced_coordination", "steps": [{"features": [0.0], "joint_action": [0, 0], "reward": 0}]}]
    log = tmp_path / "episodes.jsonl"
    log.write_text("\n".join(json.dumps(e) for e in episodes) + "\n")
    logged = Dataset.from_episodes(log, gamma=0.5, reward_scale=0.05, task="overcooked/cramped_room")
    assert len(logged) == 2 and logged.actions.tolist() == [[0, 5], [4, 4]]
    np.testing.assert_allclose(logged.ret, [0.5, 1.0])
    log.write_text(log.read_text() + "{broken\n")
    with pytest.raises(DatasetError, match=r"episodes.jsonl:3"):
        Dataset.from_episodes(log, gamma=0.5)


@pytest.mark.slow       # 14 s alone on the 2-core CPU (the sentence encoder's load): the full suite only
def test_text_encoder_caches_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("READJAX_CACHE", str(tmp_path))
    first = text_encoder.embed(["north", "interact", "north"])
    assert first.shape == (3, text_encoder.DIM) and np.allclose(np.linalg.norm(first, axis=1), 1, atol=1e-5)
    assert np.allclose(first[0], first[2]) and not np.allclose(first[0], first[1])
    # A second call must read the cache and encode nothing.
    monkeypatch.setattr(text_encoder._Encoder, "encode", classmethod(lambda cls, t: pytest.fail("re-encoded")))
    np.testing.assert_array_equal(text_encoder.embed(["interact", "north"]), first[[1, 0]])


@pytest.mark.parametrize("depth", [1, 2])
def test_factorised_heads_equal_the_papers_masked_concatenation(depth):
    """`apply` splits the first layer; it must equal every head's MLP on its masked n*d+F input."""
    params = model.init_params(3, 20, 16, model.ModelConfig(hidden=32, depth=depth), seed=3)
    rng = np.random.default_rng(0)
    f = jnp.asarray(rng.normal(size=(9, 20)), jnp.float32)
    a = jnp.asarray(rng.integers(0, 5, (9, 3)), jnp.int32)
    table = jnp.asarray(rng.normal(size=(3, 5, 16)), jnp.float32)
    masks = jnp.asarray(model.subset_masks(3))
    want = model.reference_apply(params, f, a, table, masks)
    np.testing.assert_allclose(model.apply(params, f, a, table, masks), want, rtol=1e-5, atol=1e-5)
    # Heads of the empty subset ignore the actions; the joint head does not.
    other = (a + 1) % 5
    got = model.apply(params, f, other, table, masks)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-5, atol=1e-5)
    assert not np.allclose(got[-1], want[-1])
    # Only each head's own agents have kernels (3 * 2**2 pairs), and selected heads give their rows.
    assert params["action_kernel"].shape == (12, 16, 32)
    heads = (6, 0, 5)
    np.testing.assert_allclose(
        model.apply(model.select(params, heads), f, a, table, model.subset_masks(3)[list(heads)]),
        np.asarray(want)[list(heads)], rtol=1e-5, atol=1e-5)


@pytest.mark.slow       # 8 s alone on the 2-core CPU: the full suite only
def test_fused_kernel_gives_the_autodiff_loss_and_gradients():
    """The GPU step's one-kernel forward + backward (run here in Pallas interpret mode) equals jax.grad
    of `apply`, for all heads and parameters, and so does a few steps of training with it."""
    from readjax.critic import fused_heads
    from readjax.critic.train import TrainState, fused_loss_grads, init, make_train_chunk
    rng = np.random.default_rng(1)
    params = model.init_params(3, 20, 16, model.ModelConfig(hidden=32), seed=4)
    params["bias"] = params["bias"] + 0.1 * jnp.asarray(rng.normal(size=params["bias"].shape), jnp.float32)
    f = jnp.asarray(rng.normal(size=(16, 20)), jnp.float32)
    a = jnp.asarray(rng.integers(0, 5, (16, 3)), jnp.int32)
    y = jnp.asarray(rng.normal(size=16), jnp.float32)
    table = jnp.asarray(rng.normal(size=(3, 5, 16)), jnp.float32)
    masks = model.subset_masks(3)

    def loss(p):
        per_head = jnp.mean((model.apply(p, f, a, table, masks) - y[None]) ** 2, axis=1)
        return per_head.sum(), per_head

    (_, want_loss), want = jax.value_and_grad(loss, has_aux=True)(params)
    got_loss, got = fused_loss_grads(params, model.first_layer_input(f, a, table), y, table, masks, interpret=True)
    np.testing.assert_allclose(got_loss, want_loss, rtol=1e-5, atol=1e-6)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert g.shape == w.shape and np.abs(np.asarray(w)).max() > 0
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-6)
    assert fused_heads.supported(params, 16) and not fused_heads.supported(params, 24)
    assert not fused_heads.supported(model.init_params(3, 20, 16, model.ModelConfig(hidden=32, depth=2)), 16)

    data = {"features": f, "actions": a, "ret": y}
    cfg = TrainConfig(batch=16, steps=20)
    tx, state = init(3, 20, 16, model.ModelConfig(hidden=32), cfg)
    copy = TrainState(*jax.tree.map(jnp.copy, (state.params, state.opt_state, state.key, state.step)))
    plain = make_train_chunk(tx, masks, table, data, cfg)(state, 5)          # donates `state`
    fused = make_train_chunk(tx, masks, table, data, cfg, fused=True, interpret=True)(copy, 5)
    np.testing.assert_allclose(fused[1], plain[1], rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def tiny_critic():
    """A critic trained on the tiny game under the uniform random behaviour (shared by the checks below)."""
    env = TinyGame()
    data = collect.collect(env, jax.random.key(0), 6000, collect.CollectConfig(behavior="random", random_start=0.0,
                                                                               explore=0.0, gamma=GAMMA))
    early = (np.arange(len(data)) % HORIZON) < USED_STEPS     # drop truncated returns near the end
    data = data._subset(early)
    table = text_encoder.action_table(env)
    params, metrics = fit(data, table, model.ModelConfig(hidden=128), TrainConfig(steps=6000, chunk=3000,
                                    batch=256, held_out=0.1), out=_tmpdir(), progress=False)
    return Critic(env, params, table, GAMMA), metrics


def _tmpdir():
    import tempfile
    return tempfile.mkdtemp(prefix="tiny_critic_")


@pytest.mark.slow       # 15 s alone on the 2-core CPU (the tiny critic's training): the full suite only
def test_heads_recover_exact_q_of_the_behaviour(tiny_critic):
    critic, metrics = tiny_critic
    q = exact_q()
    expected = {  # head (subset bits) -> exact value as a function of (k, a0, a1)
        0: lambda k, a0, a1: q[k].mean(),
        1: lambda k, a0, a1: q[k, a0].mean(),
        2: lambda k, a0, a1: q[k, :, a1].mean(),
        3: lambda k, a0, a1: q[k, a0, a1],
    }
    errors = []
    for k in range(3):
        for a0 in range(4):
            for a1 in range(4):
                got = critic.values(TinyGame().reset().replace(k=jnp.int32(k)), [a0, a1])
                errors += [abs(got[h] - f(k, a0, a1)) for h, f in expected.items()]
    # Stated tolerance: every head within 0.08 of the exact value (values span 0 .. 1.5).
    assert max(errors) < 0.08, max(errors)
    assert np.mean(errors) < 0.03, np.mean(errors)


@pytest.mark.slow       # the tiny critic's training (15 s alone on the 2-core CPU): the full suite only
def test_local_advantages_sum_to_the_joint_advantage(tiny_critic):
    critic, _ = tiny_critic
    q = exact_q()
    for k in range(3):
        s = TinyGame().reset().replace(k=jnp.int32(k))
        # A(s, w) ~ 0: exactly 0 for the true Q; the joint head's fit error enters twice, once
        # divided by gamma = 0.5, against advantages of about 1 for the rewarded actions.
        assert abs(critic.joint_advantage(s, [0, 0])) < 0.1
        joint = np.asarray(critic.joint_advantages(s, [[a0, a1] for a0 in range(4) for a1 in range(4)]))
        for order in [(0, 1), (1, 0)]:
            for n, (a0, a1) in enumerate([(a0, a1) for a0 in range(4) for a1 in range(4)]):
                a = (a0, a1)
                first = critic.local_advantage(s, [], a[order[0]], order=order)
                second = critic.local_advantage(s, [a[order[0]]], a[order[1]], order=order)
                assert abs(first + second - joint[n]) < 0.1
        exact = q[k] - q[k, 0, 0] / GAMMA
        assert np.corrcoef(joint, exact.ravel())[0, 1] > 0.98


@pytest.mark.slow       # the tiny critic's training (15 s alone on the 2-core CPU): the full suite only
def test_batched_scores_match_single_scores(tiny_critic):
    critic, _ = tiny_critic
    s = TinyGame().reset().replace(k=jnp.int32(2))
    batch = np.asarray(critic.local_advantages(s, [3], [0, 1, 2, 3]))
    single = [critic.local_advantage(s, [3], a) for a in range(4)]
    np.testing.assert_allclose(batch, single, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="permutation"):
        critic.local_advantages(s, [], [0], order=(0, 0))


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_training_resumes_exactly_where_it_stopped(tmp_path, cramped):
    data = collect.collect(cramped.env, jax.random.key(2), 32, collect.CollectConfig(behavior="random"))
    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    small = model.ModelConfig(hidden=16)
    cfg = TrainConfig(steps=40, chunk=20)
    straight, _ = fit(data, table, small, cfg, tmp_path / "a", progress=False)
    assert checkpoint.TrainCheckpoints(tmp_path / "a").all_steps() == [40]  # within checkpoint_seconds: at the end only
    fit(data, table, small, dataclasses.replace(cfg, checkpoint_seconds=0), tmp_path / "every", progress=False)
    assert checkpoint.TrainCheckpoints(tmp_path / "every").all_steps() == [20, 40]

    def killed_after_first_chunk(_):
        raise KeyboardInterrupt   # a stop after the first chunk: its state is saved on the way out

    with pytest.raises(KeyboardInterrupt):
        fit(data, table, small, cfg, tmp_path / "b", log=killed_after_first_chunk, progress=False)
    resumed, m = fit(data, table, small, cfg, tmp_path / "b", progress=False)
    assert m["resumed_from"] == 20 and m["train_steps"] == 40
    for x, y in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed)):     # bit for bit, selection included
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    straight_metrics = json.loads(json.dumps(fit(data, table, small, cfg, tmp_path / "c", progress=False)[1]))
    assert m["best_step"] == straight_metrics["best_step"] and m["heldout_curve"] == straight_metrics["heldout_curve"]


@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_training_keeps_the_best_held_out_step(tmp_path, cramped):
    """Selection: the returned params are those of the chunk with the lowest held-out MSE (the
    curve's minimum), which a run of exactly that many steps reproduces; without selection, the last."""
    data = collect.collect(cramped.env, jax.random.key(3), 24, collect.CollectConfig(behavior="random"))
    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    small = model.ModelConfig(hidden=16)
    cfg = TrainConfig(steps=60, chunk=10, lr=3e-2, lr_schedule="constant")
    params, m = fit(data, table, small, cfg, tmp_path / "sel", progress=False)
    curve = m["heldout_curve"]
    assert [c["step"] for c in curve] == list(range(10, 61, 10))
    best = min(curve, key=lambda c: c["mse"])
    assert m["best_step"] == best["step"] and m["selected_by"] == "mse"
    # the reported MSE is the gate half's, which the curve (the selection half's) never read
    _, test = data.split(cfg.held_out, seed=cfg.seed)
    select_half, gate_half = selection.halves(test, cfg.seed)
    assert len(select_half) + len(gate_half) == len(test) and m["gate_size"] == len(gate_half)
    masks = model.subset_masks(2)
    assert np.mean(evaluate(params, masks, jnp.asarray(table), select_half)["mse"]) == pytest.approx(best["mse"], rel=1e-5)
    assert m["mse"] == pytest.approx(evaluate(params, masks, jnp.asarray(table), gate_half)["mse"], rel=1e-5)
    short, _ = fit(data, table, small, dataclasses.replace(cfg, steps=m["best_step"], select=False),
                   tmp_path / f"s{m['best_step']}", progress=False)
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(short)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    last, m_last = fit(data, table, small, dataclasses.replace(cfg, select=False), tmp_path / "last", progress=False)
    assert m_last["best_step"] is None and "heldout_curve" not in m_last


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_training_stops_early_at_the_same_step_when_resumed_and_keeps_the_best_params(tmp_path, cramped):
    """Early stopping: with patience P the run ends P chunks after its best one (before `steps`),
    keeps the params of the full schedule's best chunk when that comes first, and a run stopped
    on the way resumes to the same stop."""
    data = collect.collect(cramped.env, jax.random.key(3), 24, collect.CollectConfig(behavior="random"))
    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    small = model.ModelConfig(hidden=16)
    cfg = TrainConfig(steps=200, chunk=10, lr=3e-2, lr_schedule="constant")
    full, m_full = fit(data, table, small, cfg, tmp_path / "full", progress=False)
    curve = [c["mse"] for c in m_full["heldout_curve"]]
    patience = 2
    # the first chunk followed by `patience` chunks that do not beat the best so far
    stop = next(i for i in range(len(curve)) if all(curve[j] >= min(curve[:i + 1]) for j in range(i + 1, i + 1 + patience)))
    assert stop + 1 + patience < len(curve), "the curve must stall before the end for this test to mean anything"
    early_cfg = dataclasses.replace(cfg, patience=patience)
    early, m = fit(data, table, small, early_cfg, tmp_path / "early", progress=False)
    assert m["stopped_early"] and not m_full["stopped_early"]
    assert m["train_steps"] == 10 * (stop + 1 + patience) < cfg.steps
    assert m["best_step"] == 10 * (int(np.argmin(curve[:stop + 1])) + 1)
    # The params kept are the best chunk's up to the stop: those a run of only that many chunks keeps
    # (the same steps under a constant learning rate; the full run's best chunk here comes later).
    upto, m_upto = fit(data, table, small, dataclasses.replace(cfg, steps=10 * (stop + 1)), tmp_path / "upto",
                       progress=False)
    assert m_upto["best_step"] == m["best_step"] and not m_upto["stopped_early"]
    for x, y in zip(jax.tree.leaves(upto), jax.tree.leaves(early)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    def killed_after_first_chunk(_):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(data, table, small, early_cfg, tmp_path / "b", log=killed_after_first_chunk, progress=False)
    resumed, m_resumed = fit(data, table, small, early_cfg, tmp_path / "b", progress=False)
    assert m_resumed["train_steps"] == m["train_steps"] and m_resumed["best_step"] == m["best_step"]
    for x, y in zip(jax.tree.leaves(early), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    again, m_again = fit(data, table, small, early_cfg, tmp_path / "b", progress=False)   # stopped: trains no step
    assert m_again["train_steps"] == m["train_steps"] and m_again["resumed_from"] == m["train_steps"]


@pytest.mark.slow       # 23 s on the 2-core CPU: the full suite only
def test_train_critic_command_end_to_end(tmp_path, monkeypatch):
    from experiments import train_critic
    from readjax.critic import run_dir
    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "run"
    args = ["--task", "overcooked/cramped_room", "--out", str(out), "--episodes", "64", "--steps", "300",
            "--chunk", "150", "--ranking-states", "8", "--ranking-rollouts", "2", "--agreement-states", "16", "--agreement-rollouts", "4", "--progress", "false"]
    metrics = train_critic.main(args)
    for name in ("config.json", "metrics.json", "critic.json", "dataset.npz", "action_embeddings.npy"):
        assert (out / name).exists(), name
    saved = json.loads((out / "metrics.json").read_text())
    assert len(saved["r2"]) == 4 and saved["dataset_steps"] > 0 and "sign_agreement" in saved
    assert saved["train_steps"] == 300 and metrics["wall_seconds"] > 0
    assert (out / "wandb").exists()   # offline run files, no network needed
    critic = readjax.critic.load(out)
    env = critic.env
    scores = critic.joint_advantages(env.reset(), [[0, 0], [4, 4], [5, 5]])
    assert scores.shape == (3,) and np.isfinite(np.asarray(scores)).all()
    with pytest.raises(run_dir.ConfigMismatch):
        train_critic.main(args[:-2] + ["--gamma", "0.5"])
    with pytest.raises(readjax.envs.UnknownTaskError):
        train_critic.main(["--task", "overcooked/nope", "--out", str(tmp_path / "x")])
    with pytest.raises(DatasetError, match="no dataset"):
        train_critic.main(["--task", "overcooked/cramped_room", "--out", str(tmp_path / "y"),
                           "--data", str(tmp_path / "missing.npz")])
    with pytest.raises(FileNotFoundError, match="no trained critic"):
        readjax.critic.load(tmp_path / "empty")

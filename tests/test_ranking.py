"""The ranking check (readjax.critic.ranking): its proposer, its Monte-Carlo labels against exact
Q values, its measures, its cache; selection on it; and resume, which never loses the selection."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from readjax.critic import checkpoint, collect, model, quality, ranking
from readjax.critic.train import TrainConfig, fit, fit_all
from tiny_mdp import GAMMA, TinyGame, exact_q

TINY_COLL = collect.CollectConfig(behavior="random", eps=0.0, random_start=0.0, explore=0.0, gamma=GAMMA)


@pytest.mark.slow       # 34 s on the 2-core CPU: the full suite only
def test_the_proposer_is_the_expert_without_mistakes_and_never_it_with_every_agent_wrong(cramped):
    env = cramped.env
    states = jax.vmap(env.reset_random)(jax.random.split(jax.random.key(0), 16))
    keys = jax.random.split(jax.random.key(1), 16)
    expert = np.asarray(jax.vmap(env.expert)(states))
    exact = np.asarray(jax.vmap(collect.noisy_oracle_policy(env, 0.0))(keys, states))
    np.testing.assert_array_equal(exact, expert)
    wrong = np.asarray(jax.vmap(collect.noisy_oracle_policy(env, 1.0))(keys, states))
    assert (wrong != expert).all(), "with eps 1 every agent's action is a mistake (Overcooked has alternatives)"


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_labels_are_the_exact_q_values_of_the_behaviour_policy():
    """TinyGame's Q^mu under the uniform policy is known exactly: the joint rows' Monte-Carlo means
    match Q(s, a0, a1), and the ReAd-S rows' match Q^{1:i}: the mean over the later agents' actions."""
    env, q = TinyGame(), exact_q()
    rcfg = ranking.RankingConfig(states=24, candidates=6, rollouts=512, eps=1.0, sequential=0.5)
    ls = ranking.build(env, TINY_COLL, rcfg, jax.random.key(3), progress=False)
    k = ls.features.argmax(1)
    mean = ls.returns.mean(-1)
    se = ls.returns.std(-1) / np.sqrt(rcfg.rollouts) + 1e-3
    assert ls.sequential.any() and (~ls.sequential).any()
    checked = 0
    for i in range(rcfg.states):
        for c in np.flatnonzero(ls.valid[i]):
            a0, a1 = ls.actions[i, c]
            want = q[k[i], a0].mean() if ls.head[i] == 1 else q[k[i], a0, a1]
            assert abs(mean[i, c] - want) < 5 * se[i, c], (i, c, ls.head[i], mean[i, c], want)
            checked += 1
    assert checked > rcfg.states * 2
    assert (ls.head[ls.sequential] == 1).any() and (ls.head[~ls.sequential] == 3).all()


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_an_exact_critic_orders_every_resolved_pair_and_its_negation_none():
    env, q = TinyGame(), exact_q()
    # Q differs only where a candidate earns the match (the values of the colours are equal): with
    # eps 0.5 a state's candidates mix the expert's match and mistakes.
    rcfg = ranking.RankingConfig(states=32, candidates=6, rollouts=256, eps=0.5, sequential=0.0)
    ls = ranking.build(env, TINY_COLL, rcfg, jax.random.key(4), progress=False)
    k = ls.features.argmax(1)
    exact = q[k[:, None], ls.actions[..., 0], ls.actions[..., 1]]
    pairs = ls.pairs(rcfg.tol)
    s, j, kk, _ = pairs
    differ = exact[s, j] != exact[s, kk]
    assert differ.sum() >= 20
    # A tie in Q is resolved by the rollouts' noise rarely (3 standard errors): of the candidate
    # pairs with equal exact Q, at most a few percent count.
    valid_pairs = [(i, a, b) for i in range(rcfg.states) for a in range(6) for b in range(a + 1, 6)
                   if ls.valid[i, a] and ls.valid[i, b] and exact[i, a] == exact[i, b]]
    assert (~differ).sum() <= 0.03 * len(valid_pairs) + 1
    on = tuple(x[differ] for x in pairs)
    right = ranking.score_pairs(exact, on, ls.sequential, interval=True)
    assert right["rank_accuracy"] == 1.0 and right["rank_tau"] == 1.0 and right["rank_accuracy_ci"] == [1.0, 1.0]
    wrong = ranking.score_pairs(-exact, on, ls.sequential)
    assert wrong["rank_accuracy"] == 0.0 and wrong["rank_tau"] == -1.0
    flat = ranking.score_pairs(np.zeros_like(exact), on, ls.sequential)
    assert flat["rank_accuracy"] == 0.0 and flat["rank_tau"] == 0.0      # ties order nothing


def test_pairs_resolve_only_distinct_candidates_with_a_clear_difference():
    returns = np.zeros((2, 3, 4), np.float32)
    returns[0, 0] = [1.0, 1.1, 0.9, 1.0]        # clearly above candidate 1
    returns[0, 1] = [0.0, 0.1, -0.1, 0.0]
    returns[0, 2] = [1.0, -1.0, 1.0, -1.0]      # noisy: its differences are not resolved
    returns[1] = returns[0]
    ls = ranking.LabelSet(np.zeros((2, 1)), np.array([[[1], [2], [3]], [[1], [1], [3]]]), np.array([1, 1]),
                          ranking.distinct(np.array([[[1], [2], [3]], [[1], [1], [3]]])), returns,
                          np.zeros(2, bool), {})
    s, j, k, sign = ls.pairs(0.01)
    assert list(zip(s, j, k, sign)) == [(0, 0, 1, 1.0)]       # state 1's candidate 1 repeats candidate 0


def test_the_bootstrap_interval_resamples_states():
    ok = np.array([True] * 8 + [False] * 2)
    lo, hi = ranking.bootstrap_interval(ok, np.arange(10))
    assert 0.5 <= lo < 0.8 < hi <= 1.0
    one_state = ranking.bootstrap_interval(ok, np.zeros(10, int))
    assert one_state == [0.8, 0.8]           # one state: every resample is the same


@pytest.mark.slow       # 5 s alone on the 2-core CPU, 10 s beside other tests: the full suite only
def test_label_sets_are_cached_and_keyed_by_what_makes_them(tmp_path, monkeypatch):
    monkeypatch.setenv("READJAX_CACHE", str(tmp_path))
    env = TinyGame()
    rcfg = ranking.RankingConfig(states=4, candidates=3, rollouts=2)
    first = ranking.label_set(env, TINY_COLL, rcfg, "select", {"t": 1}, progress=False)
    assert not first.meta["cached"] and Path(first.meta["cache"]).exists()
    monkeypatch.setattr(ranking, "build_many", lambda *a, **k: pytest.fail("built again"))
    again = ranking.label_set(env, TINY_COLL, rcfg, "select", {"t": 1}, progress=False)
    assert again.meta["cached"] and np.array_equal(again.returns, first.returns)
    keys = {ranking.cache_key(env, TINY_COLL, rcfg, s, {"t": 1}) for s in ranking.SPLITS}
    keys |= {ranking.cache_key(env, dataclasses.replace(TINY_COLL, eps=0.1), rcfg, "select", {"t": 1}),
             ranking.cache_key(env, TINY_COLL, dataclasses.replace(rcfg, rollouts=3), "select", {"t": 1})}
    assert len(keys) == 5


@pytest.mark.slow       # 25 s on the 2-core CPU: the full suite only
def test_label_sets_built_together_are_those_built_one_by_one(tmp_path, monkeypatch):
    """The splits' rollouts run in one stream of the work queue; each set is the one built alone,
    and `label_sets` builds only the splits not in the cache."""
    monkeypatch.setenv("READJAX_CACHE", str(tmp_path))
    env = TinyGame()
    rcfg = ranking.RankingConfig(states=12, candidates=4, rollouts=8)
    keys = [ranking.split_key(s) for s in ranking.SPLITS]
    together = ranking.build_many(env, TINY_COLL, rcfg, keys, progress=False)
    for k, ls in zip(keys, together):
        alone = ranking.build(env, TINY_COLL, rcfg, k, progress=False)
        for f in ranking.FIELDS:
            np.testing.assert_allclose(getattr(ls, f), getattr(alone, f), rtol=1e-6, atol=1e-6)
    assert not np.array_equal(together[0].returns, together[1].returns)
    ranking.label_set(env, TINY_COLL, rcfg, "gate", {"t": 1}, progress=False)
    built = []
    real = ranking.build_many
    monkeypatch.setattr(ranking, "build_many", lambda e, c, r, ks, *a, **k: built.append(len(ks)) or real(e, c, r, ks, *a, **k))
    sets = ranking.label_sets(env, TINY_COLL, rcfg, ranking.SPLITS, {"t": 1}, progress=False)
    assert built == [2] and sets["gate"].meta["cached"] and not sets["select"].meta["cached"]
    np.testing.assert_allclose(sets["compare"].returns, together[2].returns, rtol=1e-6, atol=1e-6)


def test_labels_made_beside_the_collection_are_those_made_after_it(tmp_path, monkeypatch):
    """train_critic makes the ranking labels on a thread while it collects the data
    (`training_run.labels_ahead`); they are the labels made in turn, into an empty cache."""
    from readjax.critic import training_run
    from readjax.critic.config import TrainCriticConfig
    env = TinyGame()
    cfg = TrainCriticConfig(task="tiny", out=str(tmp_path / "run"), ranking_states=6, ranking_candidates=3,
                            ranking_rollouts=4, progress=False)
    monkeypatch.setenv("READJAX_CACHE", str(tmp_path / "beside"))
    ahead = training_run.labels_ahead(cfg, env, TINY_COLL)
    assert ahead is not None
    data = collect.collect(env, jax.random.key(0), 64, TINY_COLL, progress=False)     # meanwhile, on this thread
    made, (beside, seconds) = training_run.labelled(cfg, env, TINY_COLL, ahead, None)
    assert len(data) > 0 and seconds > 0 and made.env is env
    monkeypatch.setenv("READJAX_CACHE", str(tmp_path / "in_turn"))
    in_turn, _ = training_run.ranking_sets(cfg, env, TINY_COLL)
    assert set(beside) == set(in_turn) == set(ranking.SPLITS)
    for s in ranking.SPLITS:
        assert not beside[s].meta["cached"] and not in_turn[s].meta["cached"]
        assert str(tmp_path / "beside") in beside[s].meta["cache"]
        for f in ranking.FIELDS:
            np.testing.assert_array_equal(getattr(beside[s], f), getattr(in_turn[s], f))


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_the_splits_draw_different_states():
    env = TinyGame()
    rcfg = ranking.RankingConfig(states=16, candidates=3, rollouts=2)
    a, b = (ranking.build(env, TINY_COLL, rcfg, ranking.split_key(s), progress=False) for s in ("select", "gate"))
    assert not np.array_equal(a.actions, b.actions)


def _data(cramped, n=24):
    return collect.collect(cramped.env, jax.random.key(3), n, collect.CollectConfig(behavior="random"))


TABLE = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
SMALL = model.ModelConfig(hidden=16)


@pytest.mark.slow       # 10 s on the 2-core CPU: the full suite only
def test_selection_keeps_the_best_ranked_step_and_the_best_mse_step_beside_it(tmp_path, cramped):
    """A ranking measure that prefers step 30 is what selection keeps; the MSE's best step and the
    final params are returned beside it, and each is what a run of exactly that many steps gives."""
    data = _data(cramped)
    cfg = TrainConfig(steps=60, chunk=10, lr=3e-2, lr_schedule="constant")
    seen = []

    def fake_rank(params):          # a deterministic function of the params, best at the third chunk
        seen.append(1)
        return {"rank_accuracy": 0.9 if len(seen) == 3 else 0.6}

    every, m = fit_all(data, TABLE, SMALL, cfg, tmp_path / "r", progress=False, ranking=fake_rank)
    assert m["selected_by"] == "ranking" and m["best_step"] == 30 and m["best_steps"]["ranking"] == 30
    best_mse = min(m["heldout_curve"], key=lambda c: c["mse"])["step"]
    assert m["best_steps"]["mse"] == best_mse
    for name, steps in (("ranking", 30), ("mse", best_mse), ("final", 60)):
        short, _ = fit(data, TABLE, SMALL, dataclasses.replace(cfg, steps=steps, select=False),
                       tmp_path / f"{name}{steps}", progress=False)
        for x, y in zip(jax.tree.leaves(every[name]), jax.tree.leaves(short)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert m["gate_size"] + m["selection_size"] == m["held_out_size"] and not m["gate_split_shared"]


KILLED = textwrap.dedent("""
    import sys, os, numpy as np, jax, orbax.checkpoint as ocp
    sys.path.insert(0, {tests!r})
    import readjax.envs
    from readjax.critic import collect, model
    from readjax.critic.train import TrainConfig, fit
    saves = []
    real = ocp.CheckpointManager.save
    def save(self, step, *a, **k):
        out = real(self, step, *a, **k)       # the write starts (asynchronously) ...
        saves.append(step)
        if step == {kill_at}:
            os._exit(137)                     # ... and the process dies before it is finished
        return out
    ocp.CheckpointManager.save = save
    env = readjax.envs.make("overcooked/cramped_room")
    data = collect.collect(env, jax.random.key(3), 24, collect.CollectConfig(behavior="random"))
    table = np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)
    cfg = TrainConfig(steps=60, chunk=10, lr=3e-2, lr_schedule="constant", checkpoint_seconds=0)
    fit(data, table, model.ModelConfig(hidden=16), cfg, {out!r}, progress=False)
""")


@pytest.mark.slow
def test_a_run_killed_while_checkpointing_resumes_with_its_whole_selection(tmp_path, cramped, capfd):
    """Killed in the middle of a checkpoint's write, a run resumes from the newest checkpoint that
    was committed, whose selection is saved in it: the kept step and the held-out curve are those of
    the uninterrupted run, and no selection is lost (no WARNING)."""
    data = _data(cramped)
    cfg = TrainConfig(steps=60, chunk=10, lr=3e-2, lr_schedule="constant", checkpoint_seconds=0)
    straight, m_straight = fit(data, TABLE, SMALL, cfg, tmp_path / "straight", progress=False)
    out = tmp_path / "killed"
    script = KILLED.format(tests=str(Path(__file__).parent), kill_at=40, out=str(out))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert done.returncode == 137, done.stderr[-2000:]
    assert max(checkpoint.TrainCheckpoints(out).all_steps()) in (30, 40)
    capfd.readouterr()
    resumed, m = fit(data, TABLE, SMALL, cfg, out, progress=False)
    assert "WARNING" not in capfd.readouterr().err and "selection_warning" not in m
    assert m["resumed_from"] in (30, 40) and m["best_step"] == m_straight["best_step"]
    assert json.loads(json.dumps(m["heldout_curve"])) == json.loads(json.dumps(m_straight["heldout_curve"]))
    for x, y in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow       # 7 s alone on the 2-core CPU: the full suite only
def test_a_checkpoint_without_its_selection_resumes_with_a_warning(tmp_path, cramped, capfd):
    """A checkpoint that holds no selection (one written before the checkpoints held it, whose
    selection file is of another step) resumes with the selection started afresh, named in a
    WARNING and in metrics.json's selection_warning."""
    data = _data(cramped)
    cfg = TrainConfig(steps=40, chunk=10, lr=3e-2, lr_schedule="constant")

    calls = []

    def killed_after_two_chunks(_):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt       # after the second chunk: its state is saved on the way out

    out = tmp_path / "b"
    with pytest.raises(KeyboardInterrupt):
        fit(data, TABLE, SMALL, cfg, out, log=killed_after_two_chunks, progress=False)
    step = checkpoint.TrainCheckpoints(out).latest()
    assert step == 20
    for item in ("selection", "best"):
        shutil.rmtree(out / "checkpoints" / str(step) / item)
    capfd.readouterr()
    _, m = fit(data, TABLE, SMALL, cfg, out, progress=False)
    err = capfd.readouterr().err
    assert "WARNING" in err and f"step {step}" in err and m["selection_warning"] in err
    assert m["heldout_curve"][0]["step"] == step + 10 and m["best_step"] > step


def test_the_gate_reads_the_ranking_accuracy_and_its_interval():
    base = {"r2": [0.5, 0.4]}
    ok = quality.record({**base, "ranking": {"rank_accuracy": 0.8, "rank_accuracy_ci": [0.7, 0.9], "rank_pairs": 90}},
                        0.0, 0.8)
    assert ok["passed"] and ok["rank_accuracy"] == 0.8
    low = quality.record({**base, "ranking": {"rank_accuracy": 0.65, "rank_accuracy_ci": [0.6, 0.7]}}, 0.0, 0.8)
    assert not low["passed"] and "ranking accuracy 0.650" in low["failures"][0]
    wide = quality.record({**base, "ranking": {"rank_accuracy": 0.75, "rank_accuracy_ci": [0.45, 0.95]}}, 0.0, 0.8)
    assert not wide["passed"] and "interval" in wide["failures"][0]
    none = quality.record(base, 0.0, 0.8)
    assert not none["passed"] and "unmeasured" in none["failures"][0]
    sign_only = quality.record({**base, "sign_agreement": 0.1, "ranking": {"rank_accuracy": 0.8,
                                                                          "rank_accuracy_ci": [0.7, 0.9]}}, 0.0, 0.8)
    assert sign_only["passed"]          # the sign check is a diagnostic now
    assert "before the ranking check" in quality.warning("t", "d", {"passed": True, "sign_agreement_legal": 0.9})


def test_llm_policy_critics_are_checked_under_the_simulated_oracle_where_it_can_be():
    """LLM data: the checks' states and rollouts follow the jitted noisy oracle at the LLM's eps when
    the LLM is the SIMULATED oracle (a function of the state), else eps-expert as a named stand-in."""
    from readjax.critic import pipeline
    from readjax.critic.config import TrainCriticConfig
    oracle = TrainCriticConfig(task="sort/sort1", out="o", behavior="llm", llm="noisy-oracle:eps=0.4")
    assert pipeline.rollout_policy(oracle, "llm", oracle.shares()) == ("noisy-oracle", 0.4)
    real = TrainCriticConfig(task="sort/sort1", out="o", behavior="llm", llm="openai:m", eps=0.1)
    assert pipeline.rollout_policy(real, "llm", real.shares()) == ("eps-expert", 0.1)
    expert = TrainCriticConfig(task="sort/sort1", out="o", eps=0.3)
    assert pipeline.rollout_policy(expert, "eps-expert", expert.shares()) == ("eps-expert", 0.3)

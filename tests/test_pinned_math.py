"""What the tables rest on, pinned against values computed independently of the code under test:
ReAd's scores from the tiny game's exact Q, the tests and intervals of readjax.stats, the tables'
average row and marks, a summary's mean ± SE against its episodes, the quality gate."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from readjax import stats
from readjax.critic import quality
from readjax.critic.score import Critic
from readjax.paper import tables
from readjax.planning import summary
from tiny_mdp import GAMMA, TinyGame, exact_params, exact_q


@pytest.fixture(scope="module")
def exact():
    """A critic whose heads return the tiny game's exact Q^mu of their subset (`tiny_mdp.exact_params`):
    the scoring code on top of exact values."""
    params, table = exact_params()
    return Critic(TinyGame(), params, table, GAMMA)


def test_read_j_is_q_minus_q_of_wait_over_gamma(exact):
    q = exact_q()
    joints = [[a0, a1] for a0 in range(4) for a1 in range(4)]
    for k in range(3):
        s = TinyGame().reset().replace(k=jnp.int32(k))
        got = np.asarray(exact.joint_advantages(s, joints))
        want = np.array([q[k, a0, a1] - q[k, 0, 0] / GAMMA for a0, a1 in joints])
        np.testing.assert_allclose(got, want, atol=1e-6)
        # without the /gamma every score would be off by Q(s,w) (1/gamma - 1) = Q(s,w) = 0.0625 here,
        # 60,000 times the tolerance above
        assert q[k, 0, 0] * (1 / GAMMA - 1) == pytest.approx(0.0625, abs=1e-9)
        # the all-WAIT action scores -(1 - gamma) V(s) for the true Q (Q(s,w) = gamma V(s))
        assert got[0] == pytest.approx(-(1 - GAMMA) * q[k].mean(), abs=1e-6)


def test_read_s_is_the_difference_of_consecutive_subset_heads(exact):
    q = exact_q()
    for k in range(3):
        s = TinyGame().reset().replace(k=jnp.int32(k))
        v = q[k].mean()
        for a0 in range(4):
            for a1 in range(4):
                # order (0, 1): A^0 = Q^{0}(a0) - V, A^1 = Q^{01}(a0, a1) - Q^{0}(a0)
                assert exact.local_advantage(s, [], a0, order=(0, 1)) == pytest.approx(q[k, a0].mean() - v, abs=1e-6)
                assert exact.local_advantage(s, [a0], a1, order=(0, 1)) == pytest.approx(q[k, a0, a1] - q[k, a0].mean(),
                                                                                      abs=1e-6)
                # order (1, 0): A^1 = Q^{1}(a1) - V, A^0 = Q^{01} - Q^{1}(a1)
                assert exact.local_advantage(s, [], a1, order=(1, 0)) == pytest.approx(q[k, :, a1].mean() - v, abs=1e-6)
                assert exact.local_advantage(s, [a1], a0, order=(1, 0)) == pytest.approx(
                    q[k, a0, a1] - q[k, :, a1].mean(), abs=1e-6)


def _hypergeometric_two_sided(a: int, n1: int, b: int, n2: int) -> float:
    """Fisher's two-sided p by enumeration: the tables with the observed margins no likelier than the observed."""
    total, k = n1 + n2, a + b

    def prob(x):
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(total, k)

    observed = prob(a)
    xs = range(max(0, k - n2), min(k, n1) + 1)
    return sum(prob(x) for x in xs if prob(x) <= observed * (1 + 1e-7))


def test_fisher_against_hand_computation():
    assert stats.fisher_p(10, 10, 0, 10) == pytest.approx(2 / math.comb(20, 10), rel=1e-9)   # 1.08e-5
    for a, b in ((4, 3), (9, 5), (1, 0), (7, 2), (10, 6)):
        assert stats.fisher_p(a, 10, b, 10) == pytest.approx(_hypergeometric_two_sided(a, 10, b, 10), rel=1e-9)
    assert stats.fisher_p(0, 0, 1, 10) is None


def test_wilson_interval_matches_the_published_example():
    # Wilson's interval of 81/263 (Newcombe 1998, Statistics in Medicine 17:857, its example): (0.2553, 0.3662)
    assert tuple(round(v, 4) for v in stats.wilson(81, 263)) == (0.2553, 0.3662)


def _row(task, method, success, nq, es, llm="noisy-oracle:eps=0.3"):
    eps = [{"task": task, "method": method, "seed": i, "llm": llm, "success": bool(s), "nq": q, "es": e,
            "prompt_tokens": 1, "completion_tokens": 1, "cache_hits": 0, "parse_errors": 0, "failed_queries": 0,
            "simulated": True, "steps": [], "complete": True}
           for i, (s, q, e) in enumerate(zip(success, nq, es))]
    return eps


def test_summary_mean_and_se_are_those_of_its_episodes():
    rng = np.random.default_rng(3)
    nq, es = rng.integers(5, 40, 10).astype(float), rng.integers(3, 15, 10).astype(float)
    success = rng.random(10) < 0.6
    (row,) = summary.summarize(_row("sweep/Y1_G1", "read-j", success, nq, es))
    for key, values in (("sr", success.astype(float)), ("nq", nq), ("es", es)):
        assert row[key] == pytest.approx(values.mean(), rel=1e-12)
        assert row[key + "_se"] == pytest.approx(values.std(ddof=1) / math.sqrt(10), rel=1e-12)
    assert row["per_seed"] == {"seed": list(range(10)), "success": success.tolist(), "es": es.tolist(), "nq": nq.tolist()}


def test_a_table_tests_each_method_against_central_plan_and_averages_se_correctly(tmp_path):
    levels = tables.ROCO_LEVELS
    rng = np.random.default_rng(0)
    eps = []
    for t in levels:
        for m in tables.runs_of("roco")[0].methods:
            p = 1.0 if m == "read-j" else (0.0 if m == "central" else 0.5)
            eps += _row(t, m, rng.random(10) < p, rng.integers(10, 20, 10).astype(float), np.full(10, 5.0))
    table = tables.build("roco", {"runs": summary.summarize(eps)})
    y = table.cell("sweep/Y1_G1", "ReAd-J")
    assert y.comparison.reference == "Central Plan" and y.comparison.pairs == 10
    assert y.comparison.p["SR"] == pytest.approx(2 / 2 ** 10, rel=1e-9)     # 10/10 vs 0/10: 10 discordant seeds
    assert y.comparison.sr_difference == 1.0 and y.comparison.p["ES"] == 1.0        # equal constant ES
    assert y.comparison.p_adjusted["SR"] > 0.05 and not y.comparison.differs("SR")   # Holm over the table
    assert table.cell("sweep/Y1_G1", "Central Plan").comparison is None
    avg = table.cell("average", "RoCo")
    ses = [table.cell(t, "RoCo").ours["SR"][1] for t in levels]
    assert avg.ours["SR"][1] == pytest.approx(math.sqrt(sum(s * s for s in ses)) / len(levels), rel=1e-12)
    assert len(avg.outcomes["SR"]) == 10 * len(levels) and avg.comparison.pairs == 10 * len(levels)
    md = table.markdown()
    assert "1.00 ± 0.00*" in md and "exact McNemar" in md       # the average: 140 discordant seeds
    table.write_csv(tmp_path / "t.csv")
    import csv
    lines = [r for r in csv.DictReader(open(tmp_path / "t.csv"))
             if r["row"] == "sweep/Y1_G1" and r["group"] == "ReAd-J"]
    sr = next(r for r in lines if r["metric"] == "SR")
    assert sr["reference"] == "Central Plan" and sr["test"] == "mcnemar_exact"
    assert float(sr["p_value"]) == pytest.approx(2 / 2 ** 10, rel=1e-5)
    assert float(sr["p_holm"]) == pytest.approx(y.comparison.p_adjusted["SR"], rel=1e-5)
    lo, hi = stats.paired_sr_ci(0, 10, 0, 0)
    assert float(sr["sr_difference_ci_low"]) == pytest.approx(lo, rel=1e-5) and float(sr["sr_difference_ci_high"]) == 1


def test_single_step_and_disturbance_references():
    eps = []
    for m in ("read-j", "read-j-single", "read-s", "read-s-single"):
        eps += _row("sweep/Y3_G3", m, [1] * 10, [20.0] * 10, [10.0] * 10)
    table = tables.build("single-step", {"runs": summary.summarize(eps)})
    assert table.cell("ReAd-J (single-step)", "sweep/Y3_G3").comparison.reference == "ReAd-J"
    assert table.cell("ReAd-S (single-step)", "sweep/Y3_G3").comparison.reference == "ReAd-S"
    assert table.cell("ReAd-J", "sweep/Y3_G3").comparison is None


def test_the_quality_gate():
    """R^2 above the threshold on every head and the ranking check's accuracy (>= 0.7, its interval
    above 0.5) pass; the sign check is recorded, not gated on."""
    rank = {"rank_accuracy": 0.8, "rank_accuracy_ci": [0.7, 0.9], "rank_pairs": 120}
    ok = quality.record({"r2": [0.3, 0.8, 0.01], "ranking": rank, "sign_agreement": 0.1, "sign_agreement_legal": 0.2,
                         "legal_pairs_with_sign": 40, "best_step": 100}, 0.0, 0.8)
    assert ok["passed"] and ok["min_r2"] == 0.01 and ok["heads_below"] == 0 and ok["failures"] == []
    assert ok["sign_agreement_legal"] == 0.2 and ok["legal_pairs_with_sign"] == 40 and ok["rank_pairs"] == 120
    bad = quality.record({"r2": [0.3, -0.2, 0.0], "ranking": dict(rank, rank_accuracy=0.69)}, 0.0, 0.8)
    assert not bad["passed"] and bad["heads_below"] == 2 and len(bad["failures"]) == 2
    assert "-0.200" in bad["failures"][0] and "ranking accuracy 0.690" in bad["failures"][1]
    wide = quality.record({"r2": [0.3], "ranking": dict(rank, rank_accuracy_ci=[0.5, 0.95])}, 0.0, 0.8)
    assert not wide["passed"] and wide["failures"] == ["ranking accuracy's 95% interval from 0.500 (needs > 0.5)"]
    assert quality.warning("sort/sort1", "d", ok) is None
    assert quality.warning("sort/sort1", "d", bad).startswith("WARNING: the critic of sort/sort1 (d) fails")
    assert "no quality record" in quality.warning("sort/sort1", "d", None)
    assert quality.failure(ok) is None and quality.failure(bad) == "; ".join(bad["failures"])     # the tables' † reason
    assert quality.warning("sort/sort1", "d", bad).endswith(quality.failure(bad))
    assert "no quality record" in quality.failure(None)
    assert quality.failure({"passed": True, "min_r2": 0.5}) == "gated before the ranking check"
    assert not quality.record({"r2": [0.5]}, 0.0, 0.8)["passed"]          # an unmeasured ranking check fails
    json.dumps(bad)


@pytest.mark.parametrize("eps", [0.0, 0.3, 1.0])
@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_the_noisy_oracles_mistake_rate_is_eps(cramped, eps):
    """Each agent's line is the expert's action with probability 1 - eps: over 1,200 agent lines
    (600 queries at different states and sample keys) the share of other lines is eps within 4
    binomial standard errors (exactly 0 and 1 at the ends)."""
    import jax
    from readjax.planning.llm import make
    from readjax.planning.llm.base import OutputFormat, QueryContext
    env = cramped.env
    llm = make(f"noisy-oracle:eps={eps}")
    fmt = OutputFormat(agents=tuple(env.agents), actions=())
    states = [env.reset_random(jax.random.key(i)) for i in range(20)]
    expert = [np.asarray(cramped.expert(s)) for s in states]
    wrong = total = 0
    for q in range(600):
        i = q % len(states)
        text = llm.complete([{"role": "user", "content": "plan"}], fmt,
                            QueryContext(seed=q, step=i, query=q // 20, env=env, state=states[i])).text
        for line in [x for x in text.splitlines() if x.startswith("NAME ")]:
            who, action = line.split(" ACTION ", 1)
            a = env.agents.index(who.removeprefix("NAME "))
            wrong += action != env.action_names(a)[int(expert[i][a])]
            total += 1
    assert total == 1200
    rate = wrong / total
    if eps in (0.0, 1.0):
        assert rate == eps
    else:
        assert abs(rate - eps) < 4 * math.sqrt(eps * (1 - eps) / total), rate


def negated(critic: Critic) -> Critic:
    """The critic with every head's output negated, so every score's sign is flipped: a sign check must fail it."""
    params = dict(critic.params, out={k: -v for k, v in critic.params["out"].items()})
    return Critic(critic.env, params, critic.table, critic.gamma)


@pytest.mark.slow       # 7 s on the 2-core CPU: the full suite only
def test_the_sign_checks_legal_pairs_score_the_exact_critic_right_and_its_negation_wrong(exact):
    import jax
    from readjax.critic import agreement, collect
    cfg = collect.CollectConfig(behavior="random", random_start=0.0, explore=0.0, gamma=GAMMA)
    good = agreement.sign_agreement(exact, cfg, jax.random.key(3), 64, 32, progress=False)
    bad = agreement.sign_agreement(negated(exact), cfg, jax.random.key(3), 64, 32, progress=False)
    # every state has a legal, not all-WAIT joint action; the same pairs for both critics
    assert good["legal_pairs"] == bad["legal_pairs"] == 64
    assert good["legal_pairs_with_sign"] == bad["legal_pairs_with_sign"] >= 16
    # resolved at 2 SE, Monte-Carlo's sign is the exact one for nearly every pair (the episodes'
    # truncation at the horizon moves a few late states' values)
    assert good["sign_agreement_legal"] >= 0.9 and bad["sign_agreement_legal"] <= 0.1
    assert good["sign_agreement_legal"] + bad["sign_agreement_legal"] == pytest.approx(1.0)


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_legal_joint_actions_run_and_are_not_all_wait():
    import jax
    import readjax.envs
    from readjax.envs import rollout
    env = readjax.envs.make_task("sort/sort1")
    states = jax.vmap(env.reset_random)(jax.random.split(jax.random.key(0), 32))
    actions, found = jax.jit(jax.vmap(lambda k, s: rollout.legal_joint_action(env, k, s)))(
        jax.random.split(jax.random.key(1), 32), states)
    verdict = np.asarray(jax.vmap(env.verify)(states, actions))
    actions, found = np.asarray(actions), np.asarray(found)
    assert found.all()
    assert (verdict == 0).all() and (actions != env.wait_action).any(1).all()
    assert len({tuple(a) for a in actions}) > 8          # random, not one fixed legal action
    # uniform random joint actions of the same states are mostly refused: why the check needs these
    random = np.asarray(rollout.random_joint_action(env, jax.random.key(2), (32,)))
    assert (np.asarray(jax.vmap(env.verify)(states, random)) != 0).any(1).mean() > 0.5

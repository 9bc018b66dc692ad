"""The planning loop end to end with the SIMULATED noisy-oracle LLM: every method, the evaluate
command (files, resume), and the paper's two claims measured with enough seeds to matter."""

import dataclasses
import json
import math

import jax
import numpy as np
import pytest

from readjax.errors import UserError

import readjax.envs
from readjax.critic.model import ModelConfig, init_params
from readjax.critic.score import Critic
from readjax.planning import episode, episode_log, methods, prompts
from readjax.planning.llm import make as make_llm
from readjax.planning.llm.base import OutputFormat
from readjax.planning.planner import PlannerConfig, relax

TASK = "overcooked/cramped_room"


@pytest.fixture(scope="module")
def critic(expert_critic_dir):
    """A small critic on expert data (the paper's Overcooked setting): the session's (conftest.py)."""
    from readjax.critic import score
    return score.load(expert_critic_dir, readjax.envs.make(TASK))


@pytest.fixture(scope="module")
def oracle():
    return make_llm("noisy-oracle:eps=0.3")


def test_output_format_matches_what_the_parser_reads():
    env = readjax.envs.make(TASK)
    fmt = prompts.output_format(env, lead=("Thought:",), decision=True)
    import re
    text = "Thought: go\nEXECUTE\nNAME Agent0 ACTION north\nNAME Agent1 ACTION interact\n"
    assert re.fullmatch(fmt.regex(), text)
    assert env.parse(text).tolist() == [0, 5]
    g = fmt.gbnf()
    assert 'root ::= lead0 decision agent0 agent1' in g and '"NAME Agent1 ACTION "' in g
    assert isinstance(OutputFormat(("A",), ("x",)).regex(), str)


def test_threshold_relaxes_after_failed_attempts():
    assert relax(0.4) == 0.2 and relax(-0.2) == -0.4 and relax(0.0) == 0.0


@pytest.mark.parametrize("method", list(methods.METHODS))
@pytest.mark.slow       # 51 s on the 2-core CPU: the full suite only
def test_every_method_runs_a_full_episode(method, critic, oracle):
    env = critic.env
    planner = methods.make(method, env, oracle, critic if method in methods.NEEDS_CRITIC else None)
    ep = episode.run_episode(env, planner, seed=1)
    assert ep["method"] == method and ep["simulated"] and ep["llm"] == "noisy-oracle:eps=0.3"
    assert 1 <= ep["steps_executed"] <= 20 and ep["es"] in (ep["steps_executed"], 20)
    assert ep["nq"] == sum(len(s["queries"]) for s in ep["steps"]) >= ep["steps_executed"]
    for s in ep["steps"]:
        assert len(s["joint_action"]) == 2 and all(0 <= a < 6 for a in s["joint_action"])
        assert len(s["features"]) == 139
    if method.startswith("read"):
        assert all(s["scores"] for s in ep["steps"])
    if method.endswith("single"):   # no refinement: every parsed proposal scored, none rejected for its score
        for s in ep["steps"]:
            assert not any("[Evaluation Score]" in f for f in s["feedback"]) and not s["evaluations"]
            assert len(s["scores"]) == sum("score" in q for q in s["queries"]) >= (2 if method == "read-s-single" else 1)
    json.dumps(ep)


def test_read_needs_a_critic(oracle):
    with pytest.raises(ValueError, match="--critic"):
        methods.make("read-j", readjax.envs.make(TASK), oracle)
    with pytest.raises(KeyError, match="the methods are"):
        methods.make("read-x", readjax.envs.make(TASK), oracle)


@pytest.mark.slow       # 39 s alone on the 2-core CPU (the session's expert critic, trained once): the full suite only
def test_refinement_feedback_uses_the_papers_words(critic, oracle):
    planner = methods.make("read-j", critic.env, oracle, critic, PlannerConfig(threshold=10.0, max_replans=2))
    planner.begin_episode(0)
    plan = planner.plan(critic.env.reset(), 0)
    assert len(plan.queries) == 3 and not plan.accepted        # nothing passes an unreachable threshold
    fb = [f for f in plan.feedback if f.startswith("[Advantage Feedback]:\n[Evaluation Score]")]
    assert fb and "The score is low and the plan needs to be changed!" in fb[0]
    assert "you must change your action to raise the advantage score over 10!" in fb[0]
    assert "over 5!" in fb[1]            # halved after the failed attempt
    best = int(np.argmax(plan.scores))   # the best-scoring proposal is executed
    assert float(critic.joint_advantage(critic.env.reset(), plan.joint_action)) == pytest.approx(plan.scores[best])


class _Recording:
    """A backend that records every prompt it is sent (the noisy-oracle ignores prompt text, so the
    answers are the same as without it)."""

    def __init__(self, llm):
        self.llm, self.prompts = llm, []

    def __getattr__(self, name):
        return getattr(self.llm, name)

    def complete(self, messages, output, ctx):
        self.prompts.append([dict(m) for m in messages])
        return self.llm.complete(messages, output, ctx)


@pytest.mark.slow       # the session's expert critic (39 s alone on the 2-core CPU): the full suite only
def test_advantage_feedback_header_and_pass_message_are_where_the_paper_puts_them(critic, oracle):
    """Appendix H: every advantage feedback starts "[Advantage Feedback]:" then "[Evaluation Score]:";
    an accepted proposal's dialog ends "The advantage score is high enough." (ReAd-J: H <- {d}, the
    next step's history; ReAd-S: H <- H u {d}, the next agent's prompt with the earlier answer)."""
    env, state = critic.env, critic.env.reset()
    llm = _Recording(oracle)
    low = methods.make("read-j", env, llm, critic, PlannerConfig(threshold=10.0, max_replans=1))
    low.begin_episode(0)
    low.plan(state, 0)
    resent = llm.prompts[1][-1]["content"]           # the re-plan turn after the low score
    assert resent.startswith("[Advantage Feedback]:\n[Evaluation Score]:\nThe advantage score of ")
    assert "[Improve Feedback]" in resent and prompts.PASS_MESSAGE not in resent

    llm = _Recording(oracle)
    high = methods.make("read-j", env, llm, critic, PlannerConfig(threshold=-100.0))
    high.begin_episode(0)
    plan = high.plan(state, 0)
    assert plan.accepted and len(plan.queries) == 1
    assert plan.evaluations and plan.evaluations[0].startswith("[Advantage Feedback]:\n[Evaluation Score]:")
    assert plan.evaluations[0].endswith("The advantage score is high enough.")
    high.end_step(0, plan.joint_action, 0.0, plan)
    high.plan(state, 1)
    assert "The advantage score is high enough." in llm.prompts[-1][-1]["content"]


@pytest.mark.slow       # the session's expert critic (39 s alone on the 2-core CPU): the full suite only
def test_read_s_later_agents_see_the_earlier_agents_dialog(critic, oracle):
    """Algorithm 2's H <- H u {d}: the second agent's prompt holds the first agent's accepted
    answer and its evaluation ("... is high enough.", appendix H)."""
    env, state = critic.env, critic.env.reset()
    llm = _Recording(oracle)
    seq = methods.make("read-s", env, llm, critic, PlannerConfig(threshold=-100.0))
    seq.begin_episode(0)
    plan = seq.plan(state, 0)
    first, second = critic.order[0], critic.order[1]
    assert [q.agent for q in plan.queries] == [first, second]
    later = llm.prompts[1][-1]["content"]             # the second agent's prompt
    assert f"[{env.agents[first]} Response]:\n" in later
    assert plan.queries[0].response.strip()[-300:] in later
    assert (f"[Advantage Feedback]:\n[Evaluation Score]:\nThe advantage score of {env.agents[first]}'s action is "
            in later and "The advantage score is high enough." in later)
    assert "[Advantage Feedback]" not in llm.prompts[0][-1]["content"]


@pytest.mark.slow       # the session's expert critic (39 s alone on the 2-core CPU): the full suite only
def test_history_line_records_the_executed_actions_score(critic, oracle):
    """When nothing passes, the best-scoring proposal is executed: the history line (and
    `executed_scores`) give its score, not the last proposal's; ReAd-S gives each agent's."""
    env, state = critic.env, critic.env.reset()
    cfg = PlannerConfig(threshold=10.0, max_replans=1)
    for seed in range(20):       # a seed whose last proposal is not the executed one
        planner = methods.make("read-j", env, oracle, critic, cfg)
        planner.begin_episode(seed)
        plan = planner.plan(state, 0)
        if plan.scores[-1] != max(plan.scores):
            break
    assert not plan.accepted and plan.scores[-1] != max(plan.scores)
    executed = float(critic.joint_advantage(state, plan.joint_action))
    planner.end_step(0, plan.joint_action, 0.0, plan)
    assert f"Advantage score {executed:.4f}." in planner.rounds[-1].outcome
    assert prompts.PASS_MESSAGE not in planner.rounds[-1].outcome
    assert plan.executed_scores == {"joint": pytest.approx(executed)} and not plan.evaluations

    planner = methods.make("read-s", env, oracle, critic, cfg)
    planner.begin_episode(0)
    plan = planner.plan(state, 0)
    order = critic.order
    want = {env.agents[a]: float(critic.local_advantage(state, [int(plan.joint_action[j]) for j in order[:i]],
                                                        int(plan.joint_action[a]), order=order))
            for i, a in enumerate(order)}
    assert plan.executed_scores == {k: pytest.approx(v, abs=1e-5) for k, v in want.items()}
    planner.end_step(0, plan.joint_action, 0.0, plan)
    assert "Advantage scores: " + ", ".join(f"{k} {v:.4f}" for k, v in plan.executed_scores.items()) in planner.rounds[-1].outcome


def _mcnemar_one_sided(a_eps, b_eps) -> float:
    """The exact McNemar test, one-sided, of A succeeding more often than B on the same seeds (the
    episodes paired by seed): P(at least A's count of the discordant seeds | half each)."""
    only_a = sum(bool(a["success"]) and not b["success"] for a, b in zip(a_eps, b_eps, strict=True))
    only_b = sum(bool(b["success"]) and not a["success"] for a, b in zip(a_eps, b_eps, strict=True))
    n = only_a + only_b
    return sum(math.comb(n, i) for i in range(only_a, n + 1)) / 2 ** n


def _episodes(method, critic, oracle, seeds):
    return [episode.run_episode(critic.env, methods.make(method, critic.env, oracle,
                                                         critic if method in methods.NEEDS_CRITIC else None), s)
            for s in range(seeds)]


def _sr(method, critic, oracle, seeds):
    """(episodes, successes, mean ES, mean NQ) of `method` on seeds 0 .. seeds - 1."""
    eps = _episodes(method, critic, oracle, seeds)
    return (eps, sum(e["success"] for e in eps), float(np.mean([e["es"] for e in eps])),
            float(np.mean([e["nq"] for e in eps])))


SEEDS = 40


@pytest.fixture(scope="module")
def random_critic(critic):
    """The control: the trained critic's table and gamma, its parameters freshly initialised (another seed)."""
    params = init_params(critic.env.n_agents, int(critic.env.features(critic.env.reset()).shape[-1]),
                         critic.table.shape[-1], ModelConfig(), seed=1)
    return Critic(critic.env, params, np.asarray(critic.table), critic.gamma)


@pytest.mark.slow       # 59 s on the 2-core CPU: the full suite only
def test_read_j_beats_central_plan(critic, oracle):
    """The paper's first claim on the same simulated LLM (eps = 0.3 per action), on the same seeds:
    one-sided exact McNemar test."""
    j_eps, j, j_es, j_nq = _sr("read-j", critic, oracle, SEEDS)
    c_eps, c, c_es, c_nq = _sr("central", critic, oracle, SEEDS)
    p = _mcnemar_one_sided(j_eps, c_eps)
    print(f"\nSR over {SEEDS} seeds: read-j {j} (ES {j_es:.1f}, NQ {j_nq:.1f}), central {c} (ES {c_es:.1f}, "
          f"NQ {c_nq:.1f}); McNemar p {p:.2g}")
    assert p < 0.05


ABLATION_SEEDS = 80


@pytest.mark.slow       # 4 x 80 episodes
def test_critic_refinement_beats_single_step_and_a_random_critic_does_not(critic, random_critic, oracle):
    """Table 2's ablation measures the critic's refinement, not the physical check: single-step
    keeps the check and its re-plans (it plans exactly as Central Plan on this oracle, whose
    answers ignore the prompt text), so ReAd-J beats it only through the scores. With the trained
    critic the margin is significant (one-sided exact McNemar on the same seeds, p < 0.05); with a
    random critic of the same shape it is not, and the trained critic beats the random one
    significantly."""
    n = ABLATION_SEEDS
    single_eps = _episodes("read-j-single", critic, oracle, n)
    central_eps = _episodes("central", critic, oracle, n)
    for a, b in zip(single_eps, central_eps):     # the same verification and re-plans as Central Plan
        assert [s["joint_action"] for s in a["steps"]] == [s["joint_action"] for s in b["steps"]]
    assert any(f.startswith("[Environment Feedback]") for e in single_eps for s in e["steps"] for f in s["feedback"])
    single = sum(e["success"] for e in single_eps)
    j_eps, j, j_es, _ = _sr("read-j", critic, oracle, n)
    r_eps, r, r_es, _ = _sr("read-j", random_critic, oracle, n)
    p_trained, p_random, p_vs = (_mcnemar_one_sided(j_eps, single_eps), _mcnemar_one_sided(r_eps, single_eps),
                                 _mcnemar_one_sided(j_eps, r_eps))
    print(f"\nSR over {n} seeds: read-j {j} (ES {j_es:.1f}), read-j with a random critic {r} (ES {r_es:.1f}), "
          f"read-j-single {single}; p trained vs single {p_trained:.2g}, random vs single {p_random:.2g}, "
          f"trained vs random {p_vs:.2g}")
    assert p_trained < 0.05
    assert p_random >= 0.05
    assert p_vs < 0.05


def test_disturbance_resets_the_env_and_only_roco_p_is_told(oracle):
    env = readjax.envs.make(TASK)
    start = np.asarray(jax.jit(env.features)(env.reset())).round(6).tolist()
    for method, told in [("roco-p", True), ("roco", False), ("central", False)]:
        planner = methods.make(method, env, oracle)
        ep = episode.run_episode(env, planner, seed=0, disturb_at=3)
        # Back to the start, except the time feature (last): the step counter keeps counting.
        after = ep["steps"][3]["features"]
        assert after[:-1] == start[:-1] and after[-1] == pytest.approx(3 / env.params.horizon, abs=1e-6)
        assert ep["steps"][2]["features"] != start
        assert any("reset" in n for n in planner.notes) == told
        assert ep["disturb_at"] == 3 and ep["reset_at"] == 3


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_evaluate_writes_results_resumes_and_logs_train_a_critic(tmp_path, oracle):
    from readjax.critic.dataset import Dataset
    from readjax.planning import evaluation
    from readjax.planning.summary import key
    cfg = evaluation.EvaluateConfig(task=(TASK,), method=("central", "react"), llm="noisy-oracle", seeds=2,
                                    out=str(tmp_path), progress=False)
    evaluation.run(cfg)
    path = tmp_path / "episodes.jsonl"
    first = path.read_text().splitlines()
    assert len(first) == 4
    # A crash mid-write leaves a cut line; the rerun drops it, keeps the 4 episodes and adds the new seed.
    with open(path, "a") as fh:
        fh.write(first[0][: len(first[0]) // 2])
    rows = evaluation.run(dataclasses.replace(cfg, seeds=3, concurrency=2))
    eps = episode_log.load_episodes(path)
    keys = [key(e) for e in eps]
    assert len(eps) == 6 and len(set(keys)) == 6
    assert path.read_text().splitlines()[:4] == first          # nothing rewritten
    assert {r["method"]: r["seeds"] for r in rows} == {"central": 3, "react": 3}
    summary = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert all(r["simulated"] and 0 <= r["sr"] <= 1 and r["nq"] >= 1 for r in summary)
    assert "SIMULATED" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "summary.png").stat().st_size > 1000
    # The planner's own episodes are critic data (the paper's mu).
    data = Dataset.from_episodes(path, gamma=0.8, task=TASK)
    assert len(data) == sum(e["steps_executed"] for e in eps) and data.features.shape[1] == 139


def test_evaluate_rejects_bad_input_clearly(tmp_path):
    from experiments import evaluate
    with pytest.raises(UserError, match=r"invalid choice 'read-x' for argument '--method'.*'read-j'.*"
                                        r"see python -m experiments.evaluate --help"):
        evaluate.main(["--method", "read-x", "--llm", "noisy-oracle", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="need a critic"):
        evaluate.main(["--method", "read-j", "--llm", "noisy-oracle", "--out", str(tmp_path)])
    with pytest.raises(KeyError, match="overcooked/cramped_room"):
        evaluate.main(["--task", "overcooked/cramped", "--llm", "noisy-oracle", "--out", str(tmp_path)])
    with pytest.raises(FileNotFoundError, match="train_critic"):
        evaluate.main(["--method", "read-j", "--llm", "noisy-oracle", "--critic", str(tmp_path / "none"),
                       "--out", str(tmp_path)])

"""Planning on DV-RoCoBench with the SIMULATED noisy-oracle: multi-word actions in the prompt
(Sort, Sandwich, Sweep), the output format and the parser's feedback; Central Plan and ReAd-J end
to end on Sort Cubes, the critic trained on the planner's own episodes (the paper's mu)."""

import json
import re

import jax
import pytest

import readjax.envs
from readjax.critic import text_encoder
from readjax.critic.dataset import Dataset
from readjax.critic.model import ModelConfig
from readjax.critic.score import Critic
from readjax.critic.train import TrainConfig, fit
from readjax.planning import episode, methods, prompts
from readjax.planning.llm import make as make_llm
from readjax.planning.llm.base import Completion
from readjax.planning.planner import PlannerConfig, Query

TASK = "sort/sort2"    # two joint steps from every start


@pytest.fixture(scope="module")
def env():
    return readjax.envs.make(TASK)


@pytest.fixture(scope="module")
def central_episodes(env):
    """Central Plan's episodes with a sloppy oracle (eps = 0.5): parse errors, failed checks, progress."""
    oracle = make_llm("noisy-oracle:eps=0.5")
    return [episode.run_episode(env, methods.make("central", env, oracle), seed) for seed in range(6)]


@pytest.fixture(scope="module")
def critic(env, central_episodes, tmp_path_factory):
    """A tiny critic fitted on those episodes, as `train_critic --data OUT/episodes.jsonl` would."""
    d = tmp_path_factory.mktemp("critic")
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in central_episodes))
    data = Dataset.from_episodes(d / "episodes.jsonl", gamma=0.8, task=TASK)
    table = text_encoder.action_table(env)
    params, _ = fit(data, table, ModelConfig(hidden=64), TrainConfig(steps=300, chunk=300, batch=64, held_out=0.2),
                    d, progress=False)
    return Critic(env, params, table, 0.8)


def test_output_format_takes_multi_word_actions(env):
    fmt = prompts.output_format(env, lead=("Message:",), decision=True)
    good = ("Message: Bob, move the cube closer\nEXECUTE\nNAME Alice ACTION WAIT\n"
            "NAME Bob ACTION PICK blue_square PLACE panel3\nNAME Chad ACTION PICK yellow_trapezoid PLACE panel6\n")
    assert re.fullmatch(fmt.regex(), good)
    assert env.parse(good).tolist() == [0, env.action_names(1).index("PICK blue_square PLACE panel3"),
                                        env.action_names(2).index("PICK yellow_trapezoid PLACE panel6")]
    for bad in ("PICK blue_square PLACE panel8", "PICK panel3 PLACE blue_square", "PICK blue_square", "WAIT now"):
        assert not re.fullmatch(fmt.regex(), good.replace("PICK blue_square PLACE panel3", bad))
    g = fmt.gbnf().splitlines()
    assert "action ::= " + " | ".join(f'"{a}"' for a in env.action_names(0)) in g
    assert 'agent2 ::= "NAME Chad ACTION " action "\\n"' in g


def test_large_vocabularies_are_described_by_patterns():
    foods = ("bread_slice1", "ham", "cheese", "bread_slice2")
    acts = ("WAIT",) + tuple(f"PICK {f}" for f in foods) + tuple(
        f"PUT {f} on {t}" for f in foods for t in ("cutting_board", "table") + foods if t != f) + ("DUMP",)
    assert prompts.action_patterns(acts) == (
        "WAIT; PICK <object>; PUT <object> on <target>; DUMP; where <object> is one of: bread_slice1, ham, cheese, "
        "bread_slice2; <target> is one of: cutting_board, table, ham, cheese, bread_slice2, bread_slice1")
    env = readjax.envs.make("sandwich/recipe1")      # 81 actions: patterns, not a list
    text = prompts.system_prompt(env)
    assert "PUT ham on table" not in text and "PUT <object> on <target>" in text and "15 time steps" in text
    fmt = prompts.output_format(env)
    assert re.fullmatch(fmt.regex(), "NAME Chad ACTION PUT ham on bread_slice1\nNAME Dave ACTION PICK cheese\n")
    assert not re.fullmatch(fmt.regex(), "NAME Chad ACTION PUT ham on ham\nNAME Dave ACTION PICK cheese\n")
    sweep = prompts.system_prompt(readjax.envs.make("sweep/Y1_G1"))     # 16 actions: listed
    assert "Alice and Bob" in sweep and "SWEEP green_cube_1," in sweep and "15 time steps" in sweep


def test_a_perfect_oracle_solves_sort_in_the_fewest_steps(env):
    ep = episode.run_episode(env, methods.make("central", env, make_llm("noisy-oracle:eps=0")), seed=3)
    assert ep["success"] and ep["es"] == 2 and ep["nq"] == 2
    assert all(s["accepted"] and not s["feedback"] for s in ep["steps"])
    assert sum(s["reward"] for s in ep["steps"]) >= 1


def test_parse_errors_of_multi_word_actions_are_fed_back(env, central_episodes):
    planner = methods.make("central", env, make_llm("noisy-oracle:eps=0"))
    query = Query.from_completion(Completion("NAME Alice ACTION PICK blue_square PLACE panel9\n"
                                             "NAME Bob ACTION WAIT\nNAME Chad ACTION WAIT\n"))
    joint, fb = planner.parse_answer(query)
    log = [query.to_json()]        # the query's episodes.jsonl record
    assert joint is None and fb.startswith("[Format Feedback]") and "unknown object 'panel9'" in fb
    assert "panel9" in log[0]["parse_error"]
    # In the sloppy oracle's episodes every unreadable answer got the format feedback, and failed checks RoCo's.
    errors = sum(e["parse_errors"] for e in central_episodes)
    fed_back = sum(f.startswith("[Format Feedback]") for e in central_episodes for s in e["steps"] for f in s["feedback"])
    assert errors > 0 and fed_back == errors
    assert any("fails:" in f for e in central_episodes for s in e["steps"] for f in s["feedback"])


@pytest.mark.slow       # 8 s on the 2-core CPU: the full suite only
def test_read_j_scores_every_proposal_and_refines(env, critic):
    oracle = make_llm("noisy-oracle:eps=0.3")
    ep = episode.run_episode(env, methods.make("read-j", env, oracle, critic), seed=1)
    assert 1 <= ep["steps_executed"] <= 15 and all(s["scores"] for s in ep["steps"])
    planner = methods.make("read-j", env, oracle, critic, PlannerConfig(threshold=10.0, max_replans=2))
    planner.begin_episode(0)
    state = env.reset(jax.random.key(0))
    plan = planner.plan(state, 0)
    assert len(plan.queries) == 3 and not plan.accepted
    fb = [f for f in plan.feedback if "[Evaluation Score]" in f]
    assert fb and "raise the advantage score over 10!" in fb[0] and "Alice's plan" in fb[0]
    assert plan.scores      # the proposals were scored; the best-scoring one is executed
    assert critic.joint_advantage(state, plan.joint_action) == pytest.approx(max(plan.scores))

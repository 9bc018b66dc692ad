"""Prompts within the model's context window (the real SmolLM2 tokenizer), and a prompt that does
not fit: a failed attempt of the planner (`context_overflow`), never a server failure that a
resumed sweep would run again forever."""

import json

import numpy as np
import pytest

import readjax.envs
from readjax.planning import episode, methods, prompts, summary
from readjax.planning.llm.smollm2 import SmolLM2Backend, SmolLM2Config
from readjax.planning.planner import REPLAN_ROOM, PlannerConfig, Round, fit_prompt

pytest.importorskip("llama_cpp", reason="llama-cpp-python is part of the dev install (make test)")


@pytest.fixture(scope="module")
def env():
    return readjax.envs.make("overcooked/cramped_room")


@pytest.fixture(scope="module")
def smollm2(smollm2_model):
    return SmolLM2Backend()          # smollm2_model: skipped where the model is not installed


def _rounds(planner, env, n):
    state = env.reset()
    for t in range(n):
        planner.rounds.append(Round(t, env, state, [], f"Step {t}: executed " + "NAME Alice ACTION north " * 8, []))


@pytest.mark.slow       # 9 s on the 2-core CPU: the full suite only
def test_the_token_count_is_llama_cpps_own(smollm2, env):
    messages = [{"role": "system", "content": prompts.system_prompt(env)},
                {"role": "user", "content": env.describe(env.reset())}]
    r = smollm2._llm.create_chat_completion(messages=messages, max_tokens=1)
    assert smollm2.count_tokens(messages) == r["usage"]["prompt_tokens"]
    # chars/4, the estimate the history used to be cut by, undercounts this model's tokens
    text = messages[0]["content"] + messages[1]["content"]
    assert prompts.estimate_tokens(text) < smollm2.count_tokens(messages)


def test_an_all_rounds_history_is_cut_to_the_models_window(smollm2, env):
    planner = methods.make("central", env, smollm2, cfg=PlannerConfig(history_tokens=10**6))
    planner.begin_episode(0)
    _rounds(planner, env, 200)                        # far more than 4,096 tokens of history
    messages = planner.messages(env.reset(), "Plan the next joint action.")
    n = smollm2.count_tokens(messages)
    assert smollm2.context_tokens - REPLAN_ROOM - 200 < n <= smollm2.context_tokens - REPLAN_ROOM
    assert "earlier rounds omitted" in messages[1]["content"] and "Step 199:" in messages[1]["content"]
    # with the estimate alone (a backend that cannot count) the same history would not fit
    assert sum(prompts.estimate_tokens(r.text(None)) for r in planner.rounds) > smollm2.context_tokens


def test_a_replan_conversation_drops_its_oldest_exchanges_first(smollm2, env):
    head = [{"role": "system", "content": prompts.system_prompt(env)}, {"role": "user", "content": "Plan."}]
    turns = []
    for i in range(60):
        turns += [{"role": "assistant", "content": f"answer {i} " + "NAME Alice ACTION north " * 10},
                  {"role": "user", "content": f"feedback {i} " + "the plan failed, change it " * 10}]
    fitted = fit_prompt(head + turns, smollm2)
    assert smollm2.count_tokens(head + turns) > smollm2.context_tokens
    assert smollm2.count_tokens(fitted) <= smollm2.context_tokens
    assert fitted[:2] == head and fitted[-2:] == turns[-2:]       # the newest exchange stays, in order
    assert [m["content"] for m in fitted[2:]] == [m["content"] for m in turns[len(turns) - len(fitted) + 2:]]
    short = head + turns[:4]
    assert fit_prompt(short, smollm2) == short                    # what fits is not touched


def test_a_prompt_over_the_window_is_a_failed_attempt_and_the_episode_completes(env, tmp_path):
    tiny = SmolLM2Backend(SmolLM2Config(n_ctx=256))             # even the system prompt does not fit
    planner = methods.make("central", env, tiny, cfg=PlannerConfig(max_replans=1))
    record = episode.run_episode(env, planner, seed=0, limit=3)
    queries = [q for s in record["steps"] for q in s["queries"]]
    assert record["nq"] == len(queries) == 6 and all(q.get("context_overflow") for q in queries)
    assert record["failed_queries"] == 0 and record["complete"] and record["context_overflows"] == 6
    np.testing.assert_array_equal([s["joint_action"] for s in record["steps"]], [[env.wait_action] * 2] * 3)
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(record) + "\n")
    assert summary.is_complete(record)                          # a resumed sweep does not run it again
    rows = summary.summarize([record])
    assert rows[0]["context_overflows"] == 6 and rows[0]["seeds"] == 1
    assert "context window" in summary.markdown(rows)

"""Each method's history as the paper's baselines table says (appendix E.1: RoCo, Central Plan,
ReAct, Reflexion, MindAgent keep all previous rounds; ReAd-S, ReAd-J keep the last round; RoCo-L is
RoCo with the last round), read off the prompts actually sent to the SIMULATED noisy-oracle in
short episodes; the dialog of earlier rounds in RoCo's; the token bound."""

import re

import numpy as np
import pytest

import readjax.envs
from readjax.critic import text_encoder
from readjax.critic.model import ModelConfig, init_params
from readjax.critic.score import Critic, feature_dim
from readjax.planning import episode, methods, prompts
from readjax.planning.llm.noisy_oracle import NoisyOracle, NoisyOracleConfig
from readjax.planning.planner import PlannerConfig

PAPER = {"roco": "all", "roco-l": "last", "roco-p": "all", "central": "all", "react": "all", "reflexion": "all",
         "mindagent": "all", "read-s": "last", "read-j": "last", "read-s-single": "last", "read-j-single": "last",
         "llm-policy": "last"}     # llm-policy: appendix F's data-collection policy, "the previous round"
DIALOG = ("roco", "roco-l", "roco-p", "read-s", "read-s-single")
STEPS = 4


class RecordingOracle(NoisyOracle):
    """The real noisy-oracle, keeping every prompt it is sent with its query context."""

    def __init__(self):
        super().__init__(NoisyOracleConfig(eps=0.3))
        self.sent = []

    def complete(self, messages, output=None, context=None):
        self.sent.append((context, [dict(m) for m in messages]))
        return super().complete(messages, output, context)

    def first_prompt(self, step: int, agent=None) -> str:
        """The user turn of the first query of `step` (of `agent`'s, when given)."""
        return next(m[1]["content"] for c, m in self.sent
                    if c.step == step and (agent is None or c.agent == agent) and len(m) == 2)


def history_of(prompt: str) -> str:
    return prompt.split("\n[Current State]:\n")[0]


@pytest.fixture(scope="module")
def envs():
    return {t: readjax.envs.make(t) for t in ("overcooked/cramped_room", "sandwich/recipe1")}


def untrained_critic(env):
    """A real critic with initial parameters: these tests read prompts, not the scores' quality."""
    table = text_encoder.action_table(env)
    params = init_params(env.n_agents, feature_dim(env), table.shape[-1], ModelConfig(), seed=0)
    return Critic(env, params, np.asarray(table), 0.8)


def run(env, method, seed=0, cfg=PlannerConfig(), disturb_at=None):
    llm = RecordingOracle()
    critic = untrained_critic(env) if method in methods.NEEDS_CRITIC else None
    planner = methods.make(method, env, llm, critic, cfg)
    ep = episode.run_episode(env, planner, seed, disturb_at=disturb_at, limit=STEPS)
    assert ep["steps_executed"] == STEPS
    return planner, llm, ep


@pytest.mark.parametrize("method", list(methods.METHODS))
def test_each_method_keeps_the_rounds_the_papers_table_says(method, envs):
    env = envs["overcooked/cramped_room"]
    planner, llm, ep = run(env, method)
    assert planner.history == PAPER[method]
    shown = [0, 1, 2] if PAPER[method] == "all" else [2]
    history = history_of(llm.first_prompt(3))
    assert re.findall(r"^\[Round (\d+)\]$", history, re.M) == [str(t) for t in shown]
    for t in range(3):          # each round: its state text, the executed joint action, its reward
        executed = (f"Step {t}: executed {prompts.plan_line(env, ep['steps'][t]['joint_action'])}; "
                    f"team reward {ep['steps'][t]['reward']:g}.")
        assert (f"Time step: {t} of 20" in history) == (t in shown)
        assert (executed in history) == (t in shown)
    if method.startswith("read-j"):
        assert "Advantage score " in history
    if method.startswith("read-s"):
        assert "Advantage scores: " in history
    if method == "mindagent":
        assert history.count("Environment feedback: ") == len(shown)
    if method == "reflexion" and any(q["kind"] == "reflect" for s in ep["steps"][:3] for q in s["queries"]):
        assert "[Reflection]: " in llm.first_prompt(3)


@pytest.mark.parametrize("method", DIALOG)
def test_dialog_methods_keep_the_earlier_rounds_dialog_from_their_own_view(method, envs):
    """RoCo's prompter keeps each earlier round's dialog: the robots' turns of the attempt that was
    executed (ReAd-S: each agent's accepted answer and its evaluation), seen from the asking robot."""
    env = envs["sandwich/recipe1"]
    planner, llm, ep = run(env, method, seed=1, cfg=PlannerConfig(threshold=-100.0))   # ReAd-S: every score passes
    view = 1                                # Dave: the second robot to speak
    history = history_of(llm.first_prompt(3, agent=view))
    shown = [0, 1, 2] if PAPER[method] == "all" else [2]
    for t in range(3):
        turns = [q for q in ep["steps"][t]["queries"] if q["kind"] in ("dialog", "plan")]
        executed = turns[-1]["response"]    # the last turn of the executed attempt (RoCo) / agent (ReAd-S)
        assert ep["steps"][t]["accepted"]
        if method.startswith("roco"):
            line = f"[{env.agents[turns[-1]['agent']]}]: " + " ".join(executed.split())
        else:
            line = f"[{env.agents[turns[-1]['agent']]} Response]:\n" + executed.strip()
        assert (line in history) == (t in shown), (t, line)
    assert "You are Dave" in history and "You are Chad" not in history     # RoCo's partial view, kept


def test_the_token_bound_drops_the_oldest_rounds_and_keeps_the_reset_notice(envs):
    env = envs["overcooked/cramped_room"]
    full = history_of(run(env, "roco-p", disturb_at=1)[1].first_prompt(3))
    assert re.findall(r"^\[Round (\d+)\]$", full, re.M) == ["0", "1", "2"] and "omitted" not in full
    budget = prompts.estimate_tokens(full) // 2
    planner, llm, _ = run(env, "roco-p", cfg=PlannerConfig(history_tokens=budget), disturb_at=1)
    history = history_of(llm.first_prompt(3))
    kept = re.findall(r"^\[Round (\d+)\]$", history, re.M)
    assert kept and kept[-1] == "2" and "0" not in kept
    assert prompts.omitted_line(3 - len(kept)) in history
    assert history.startswith("[History]:\n[Notice]: at step 1 the environment was reset")
    assert prompts.estimate_tokens(history) <= budget + prompts.estimate_tokens(prompts.omitted_line(2)) + 8


def test_history_text_keeps_the_newest_rounds_that_fit():
    rounds = [f"[Round {t}]\n" + "x" * 396 for t in range(5)]          # 102 tokens each, the notice 3
    text = prompts.history_text(["[Notice]: n"], rounds, budget=250)
    assert text == "\n".join(["[History]:", "[Notice]: n", prompts.omitted_line(3), rounds[3], rounds[4]])
    assert prompts.history_text([], rounds[:1], budget=10).endswith(rounds[0])     # the newest stays
    assert prompts.history_text([], rounds, budget=None).count("[Round ") == 5
    assert prompts.history_text([], []) == "[History]: none yet."

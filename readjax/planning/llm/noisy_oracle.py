"""`noisy-oracle[:eps=0.3]`: a SIMULATED LLM for tests and for ablations too large for real models.

It answers in the requested text format. For each agent it is asked about, it gives the task
expert's action with probability 1 - eps and otherwise one plausible mistake, drawn uniformly
from: a wrong but legal action, an action the robot cannot do (one `env.verify` rejects), a
premature WAIT, or a malformed line. It re-plans when given feedback: every query draws afresh
(the draw is seeded by the query's sample key, so reruns repeat exactly).

Departure from a real LLM: it reads the simulator state from the query context instead of
parsing the prompt text. Every result made with it is labelled simulated. Its token counts are
SmolLM2's tokenizer's (readjax.planning.llm.tokenizer; whitespace words where that is missing).
"""

from __future__ import annotations

import dataclasses
import random
from typing import Sequence

import numpy as np

from readjax.envs.compiled import compiled

from readjax.planning.llm import tokenizer
from readjax.planning.llm.base import Completion, Message, OutputFormat, QueryContext, check_number

MISTAKES = ("wrong", "impossible", "wait", "malformed")


@dataclasses.dataclass(frozen=True)
class NoisyOracleConfig:
    eps: float = 0.3

    def __post_init__(self):
        check_number("noisy-oracle", "eps", self.eps, 0.0, 1.0)


class NoisyOracle:
    simulated = True

    def __init__(self, cfg: NoisyOracleConfig = NoisyOracleConfig()):
        self.cfg = cfg
        self.name = f"noisy-oracle:eps={cfg.eps:g}"

    @staticmethod
    def _fns(env):
        fns = compiled(env)
        return fns.expert, fns.verify

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion:
        prompt_tokens = tokenizer.count_messages(messages)
        if output is None:      # free text (a self-reflection): nothing to get wrong
            text = "The last plan failed; I will follow the feedback and choose an action that makes progress."
            return Completion(text, prompt_tokens, tokenizer.count_text(text))
        if context is None or context.env is None or context.state is None:
            return Completion("", error="noisy-oracle needs the query context (env and state)")
        env, state = context.env, context.state
        expert_fn, verify_fn = self._fns(env)
        rng = random.Random(context.sampling_seed() ^ hash(self.cfg.eps))
        expert = np.asarray(expert_fn(state)).astype(int)
        names = [env.action_names(i) for i in range(env.n_agents)]
        lines = [f"{p} I follow the plan that makes progress toward the goal." for p in output.lead]
        if output.decision:
            lines.append("EXECUTE" if context.agent in (None, env.n_agents - 1) else "PROCEED")
        for agent_name in output.agents:
            i = env.agents.index(agent_name)
            a = int(expert[i])
            if rng.random() < self.cfg.eps:
                kind = rng.choice(MISTAKES)
                if kind == "malformed":
                    lines.append(f"NAME {agent_name} ACTION please {names[i][a]} now")
                    continue
                a = self._mistake(kind, i, a, expert, state, verify_fn, env, rng)
            lines.append(f"NAME {agent_name} ACTION {names[i][a]}")
        text = "\n".join(lines) + "\n"
        return Completion(text, prompt_tokens, tokenizer.count_text(text))

    @staticmethod
    def _mistake(kind, i, a, expert, state, verify_fn, env, rng) -> int:
        n_actions = len(env.action_names(i))
        if kind == "wait" and a != env.wait_action:
            return env.wait_action
        legal, illegal = [], []
        for b in range(n_actions):
            if b == a:
                continue
            joint = expert.copy()
            joint[i] = b
            (legal if int(np.asarray(verify_fn(state, joint))[i]) == 0 else illegal).append(b)
        pool = illegal if kind == "impossible" and illegal else (legal or illegal)
        return rng.choice(pool) if pool else a

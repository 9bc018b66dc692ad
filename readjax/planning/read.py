"""ReAd: the LLM's proposals scored by the critic's advantages and refined while the score is low.

- ReAd-J (Algorithm 3): one joint plan from the global state; S = critic.joint_advantage.
- ReAd-S (Algorithm 2): agents in planning order, each from its own view of the state and the
  earlier agents' choices; S = critic.local_advantage.
Refinement: accept when S > alpha; otherwise feed the score back in the paper's words, relax
alpha (`planner.relax`) and ask again, at most `max_replans` times; if nothing passes, execute
the best-scoring proposal. RoCo's physical check still applies to what passes the score.
`single_step=True` is the paper's ablation: one proposal, executed, its score only shown in the
history. The prompt holds the last round only.

Departure: alpha starts from the task's threshold at every step (the paper's listing carries it
across steps, doubling it at each); per step the sequence of thresholds is the same.
"""

from __future__ import annotations

import numpy as np

from readjax.planning import prompts
from readjax.planning.planner import Planner, StepPlan, extend, relax

ASK_JOINT = ("Propose the next joint action that maximises the team's advantage score (how much it "
             "improves the expected return), and that makes progress toward the goal.")
ASK_AGENT = ("You are {who}. {before}Propose {who}'s next action that maximises the advantage score of "
             "{who}'s action (how much it improves the expected return).")


class _ReAd(Planner):
    """What both ReAd planners share: a critic, the last round as history, the single-step ablation."""
    needs_critic, history = True, "last"

    def __init__(self, *a, single_step: bool = False, **kw):
        super().__init__(*a, **kw)
        self.single_step = single_step
        if single_step:
            self.method += "-single"


class ReAdJ(_ReAd):
    method = "read-j"

    def plan(self, state, t: int) -> StepPlan:
        env, log, scores, feedback = self.env, [], [], []
        alpha, out = self.cfg.alpha(env), prompts.output_format(env)
        messages = self.global_messages(state, ASK_JOINT)
        best, attempts = None, self.cfg.replans(env) + 1
        while len(log) < attempts:
            c = self.ask(log, messages, out, state, t)
            joint, problem = self.read(log, c)
            if joint is None:
                feedback.append(problem)
                messages = extend(messages, c.text, problem)
                continue
            s = float(self.critic.joint_advantage(state, joint))
            scores.append(s)
            log[-1]["score"] = s
            if best is None or s > best[1]:
                best = (joint, s)
            passed = s > alpha or self.single_step
            if passed:
                bad = self.violations(state, joint)
                if not bad or self.single_step:
                    return StepPlan(joint, log, scores, feedback, accepted=not bad)
                problem = prompts.physical_feedback(bad, c.text)
            else:
                problem = prompts.advantage_feedback(env.agents[0], s, alpha, c.text, passed=False, joint=True)
                alpha = relax(alpha)
            feedback.append(problem)
            messages = extend(messages, c.text, problem)
        return StepPlan(best[0] if best else self.wait(), log, scores, feedback, accepted=False)


class ReAdS(_ReAd):
    method = "read-s"

    def plan(self, state, t: int) -> StepPlan:
        env, log, scores, feedback = self.env, [], [], []
        order = self.critic.order
        joint, accepted = self.wait(), True
        for i, agent in enumerate(order):
            who = env.agents[agent]
            before = "".join(f"{env.agents[j]} will {env.action_names(j)[int(joint[j])]}. " for j in order[:i])
            out = prompts.output_format(env, agents=(who,))
            messages = [{"role": "system", "content": prompts.system_prompt(env, (who,))},
                        {"role": "user", "content": f"{self.history_text()}\n[Current State]:\n"
                                                    f"{env.describe(state, agent)}\n"
                                                    + ASK_AGENT.format(who=who, before=before)}]
            alpha, best, start = self.cfg.alpha(env), None, len(log)
            prefix = [int(joint[j]) for j in order[:i]]
            chosen = None
            while len(log) - start < self.cfg.replans(env) + 1:
                c = self.ask(log, messages, out, state, t, agent=agent)
                a, problem = self.read(log, c, agent)
                if a is None:
                    feedback.append(problem)
                    messages = extend(messages, c.text, problem)
                    continue
                s = float(self.critic.local_advantage(state, prefix, a, order=order))
                scores.append(s)
                log[-1]["score"] = s
                if best is None or s > best[1]:
                    best = (a, s)
                trial = joint.copy()
                trial[agent] = a
                if s > alpha or self.single_step:
                    bad = self.violations(state, trial, agents=[agent])
                    if not bad or self.single_step:
                        chosen = a
                        accepted &= not bad
                        break
                    problem = prompts.physical_feedback(bad, c.text)
                else:
                    problem = prompts.advantage_feedback(who, s, alpha, c.text, passed=False)
                    alpha = relax(alpha)
                feedback.append(problem)
                messages = extend(messages, c.text, problem)
            if chosen is None:
                accepted = False
                chosen = best[0] if best else env.wait_action
            joint[agent] = chosen
        return StepPlan(np.asarray(joint, np.int32), log, scores, feedback, accepted)

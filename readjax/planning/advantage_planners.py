"""ReAd: the LLM's proposals scored by the critic's advantages and refined while the score is low.

- ReAd-J (Algorithm 3): one joint plan from the global state; S = critic.joint_advantage.
- ReAd-S (Algorithm 2): agents in planning order, each from its own view of the state and the
  earlier agents' dialog; S = critic.local_advantage.
Refinement (`refine.py`): accept when S > alpha; otherwise feed the score back in the paper's
words (appendix H: "[Advantage Feedback]:", "[Evaluation Score]:", "[Improve Feedback]"), relax
alpha (`planner.relax`) and ask again; if nothing passes, execute the best-scoring proposal.
RoCo's physical check still applies to what passes the score.

The re-plan budget (`max_replans`, so `max_replans` + 1 queries at the most) is per step for
ReAd-J (one refinement of the joint plan) and per agent for ReAd-S (one refinement per agent, so
a step costs up to n_agents * (`max_replans` + 1) queries). alpha starts from the task's threshold
(`PlannerConfig.alpha`: --threshold, else the critic's calibrated alpha, else the task profile's)
at every step, and in ReAd-S at every agent as well, from that agent's own calibrated alpha for
its local advantage where the calibration has one (experiments.calibrate: a departure, the paper
uses one alpha for both scores).

Appendix H: "If the advantage score of the action is higher than a threshold, the response will
only contain [Evaluation Score]" -- the dialog of an accepted action ends with "[Advantage
Feedback]: [Evaluation Score]: The advantage score of Alice's action is 17.376! The advantage
score is high enough." ReAd-S's later agents see the earlier agents' dialogs (Algorithm 2:
"H <- H u {d}" after each agent): each earlier agent's executed answer (its last
`prompts.DIALOG_CHARS` characters) and that evaluation (`prompts.accepted_dialog`), then the
summary "Alice will X.". ReAd-J's next step sees the last round (Algorithm 3: "H <- {d}"; the
paper's H = {(s, a_t, A(s_t, a_t))}): the previous `Round`, i.e. its state, the executed plan with
its score and, when it passed, the pass message (`Planner.end_step`).

`single_step=True` is the paper's ablation (Table 2, refinement removed): the first parsed
proposal is taken whatever its score (still computed, recorded and shown in the history), but it
still goes through RoCo's physical check, and a failing one gets the physical feedback and a
re-plan within the same budget, exactly as in Central Plan; only the advantage refinement (score
feedback and pass message, alpha relaxing, the best-score fallback) goes. The prompt holds the
last round only.

Departures: alpha starts from the task's threshold at every step (the paper's listings carry it
across steps, doubling it at each: "set alpha <- 2 alpha" at the top of the step loop); per step
the sequence of thresholds is the same for ReAd-J. In ReAd-S the paper relaxes one alpha through
all agents of a step (its "alpha <- alpha/2" is inside the agents' loop, the doubling outside);
here each agent starts again from the threshold. The paper initialises H = {} at each step of
ReAd-S; here the prompt also holds the last round (its state, the agents' dialog d of that step,
the executed actions and their scores).
"""

from __future__ import annotations

import numpy as np

from readjax.planning import prompts
from readjax.planning.planner import Planner, Query, StepPlan
from readjax.planning.refine import Proposal, Scoring, refine, refine_joint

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
        env = self.env
        return refine_joint(
            self, state, t, Proposal(self.messages(state, ASK_JOINT), prompts.output_format(env)),
            scoring=Scoring(lambda joint: self.critic.joint_advantage(state, joint), self.cfg.alpha(env, self.critic),
                            who=env.agents[0], joint=True),
            check=lambda joint: self.violations(state, joint), single_step=self.single_step)


class ReAdS(_ReAd):
    method = "read-s"

    def plan(self, state, t: int) -> StepPlan:
        env, order = self.env, self.critic.order
        log: list[Query] = []
        joint, accepted, scores, feedback = self.wait(), True, [], []
        dialogs, executed, evaluations = [], {}, []       # the step's H, each agent's executed score
        for i, agent in enumerate(order):
            who, prefix = env.agents[agent], [int(joint[j]) for j in order[:i]]
            before = "".join(f"{env.agents[j]} will {env.action_names(j)[int(joint[j])]}. " for j in order[:i])
            if dialogs:
                before = "[Dialog]:\n" + "\n".join(dialogs) + "\n" + before
            proposal = Proposal(self.messages(state, ASK_AGENT.format(who=who, before=before), view=agent,
                                              agents=(who,)),
                                prompts.output_format(env, agents=(who,)), agent=agent)
            r = refine(self, log, state, t, proposal,
                       scoring=Scoring(lambda a: self.critic.local_advantage(state, prefix, a, order=order),
                                       self.cfg.alpha(env, self.critic, agent=who), who=who),
                       check=lambda a: self.violations(state, _with(joint, agent, a), agents=[agent]),
                       single_step=self.single_step)
            scores += r.scores
            feedback += r.feedback
            accepted = accepted and r.accepted
            joint[agent] = r.proposal if r.proposal is not None else env.wait_action
            executed[who] = r.score
            if r.evaluation:
                evaluations.append(r.evaluation)
            if r.proposal is not None:        # H <- H u {d}: the answer executed and its evaluation
                shown = r.evaluation or (prompts.evaluation_score(who, r.score)
                                         if r.score is not None and not self.single_step else None)
                dialogs.append(prompts.accepted_dialog(who, r.response, shown))
        return StepPlan(np.asarray(joint, np.int32), log, scores, feedback, accepted,
                        executed_scores=executed if any(s is not None for s in executed.values()) else {},
                        evaluations=evaluations, state=state, dialog=dialogs)


def _with(joint: np.ndarray, agent: int, action) -> np.ndarray:
    """`joint` with `agent`'s action replaced."""
    trial = joint.copy()
    trial[agent] = action
    return trial

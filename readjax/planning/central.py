"""Central Plan: one LLM plans the joint action from the global state with the whole history;
RoCo's physical verification sends failing plans back for a re-plan (at most `max_replans`).
ReAct, Reflexion and MindAgent build on it: their instruction, answer lead and system text, and
Reflexion's `on_failed_plan` hook. If no plan passes, the last parsed one is executed (its
failing actions then do nothing in the simulator)."""

from __future__ import annotations

from readjax.planning import prompts
from readjax.planning.planner import Planner, Query, StepPlan
from readjax.planning.refine import Proposal, refine_joint

ASK = "Plan the next joint action of all robots that makes progress toward the goal."


class CentralPlan(Planner):
    method, history = "central", "all"
    lead: tuple[str, ...] = ()
    instruction = ASK
    system_extra = ""

    def plan(self, state, t: int) -> StepPlan:
        proposal = Proposal(self.messages(state, self.instruction, system_extra=self.system_extra),
                            prompts.output_format(self.env, lead=self.lead))
        return refine_joint(self, state, t, proposal, check=lambda joint: self.violations(state, joint),
                            on_failed_check=lambda log, q, problem: self.on_failed_plan(state, t, log, q.response,
                                                                                        problem))

    def on_failed_plan(self, state, t: int, log: list[Query], answer: str, problem: str) -> None:
        """Hook for Reflexion's self-reflection (its queries go into the step's `log` and count
        against the re-plan budget)."""


class LLMPolicy(CentralPlan):
    """The critic's data-collection policy, not an evaluated method (appendix F, "LLM policy"):
    ReAd-J with its advantage feedback replaced by RoCo's physical verification and only the
    previous round of history, i.e. Central Plan with the last round. `train_critic --behavior llm`
    runs it from `reset_random` starts and trains on every transition it executes."""
    method, history = "llm-policy", "last"

"""Central Plan: one LLM plans the joint action from the global state with the whole history;
RoCo's physical verification sends failing plans back for a re-plan (at most `max_replans`).
ReAct, Reflexion and MindAgent build on `verified_plan`. If no plan passes, the last parsed one
is executed (its failing actions then do nothing in the simulator)."""

from __future__ import annotations

from readjax.planning import prompts
from readjax.planning.planner import Planner, StepPlan, extend

ASK = "Plan the next joint action of all robots that makes progress toward the goal."


class CentralPlan(Planner):
    method, history = "central", "all"
    lead: tuple[str, ...] = ()
    instruction = ASK
    system_extra = ""

    def plan(self, state, t: int) -> StepPlan:
        return self.verified_plan(state, t, self.global_messages(state, self.instruction, self.system_extra))

    def verified_plan(self, state, t: int, messages: list[dict]) -> StepPlan:
        log, feedback, last = [], [], None
        out = prompts.output_format(self.env, lead=self.lead)
        while len(log) < self.cfg.replans(self.env) + 1:
            c = self.ask(log, messages, out, state, t)
            joint, problem = self.read(log, c)
            if joint is not None:
                last = joint
                bad = self.violations(state, joint)
                if not bad:
                    return StepPlan(joint, log, [], feedback, accepted=True)
                problem = prompts.physical_feedback(bad, c.text)
                self.on_failed_plan(state, t, log, c.text, problem)
            feedback.append(problem)
            messages = extend(messages, c.text, problem)
        return StepPlan(last if last is not None else self.wait(), log, [], feedback, accepted=False)

    def on_failed_plan(self, state, t, log, answer: str, problem: str) -> None:
        """Hook for Reflexion's self-reflection."""

"""MindAgent (Gong et al.): a central planner given the full history with the environment's
feedback on every executed step (what each robot's action did), plus the task's rules as
inference knowledge. Departure: no one-shot demonstration (none exists for these tasks)."""

from readjax.planning.central import CentralPlan
from readjax.planning.planner import StepPlan


class MindAgent(CentralPlan):
    method = "mindagent"
    system_extra = ("You are the central dispatcher. Use the environment feedback of past steps to avoid "
                    "repeating actions that had no effect.")

    def round_feedback(self, plan: StepPlan) -> list[str]:
        """What each executed action did: the physical check's lines for those that failed."""
        effects = self.violations(plan.state, plan.joint_action)
        return ["Environment feedback: " + " ".join(effects or ["every action took effect"])]

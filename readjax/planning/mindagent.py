"""MindAgent (Gong et al.): a central planner given the full history with the environment's
feedback on every executed step (what each robot's action did), plus the task's rules as
inference knowledge. Departure: no one-shot demonstration (none exists for these tasks)."""

from readjax.planning.central import CentralPlan
from readjax.planning.planner import StepPlan


class MindAgent(CentralPlan):
    method = "mindagent"
    system_extra = ("You are the central dispatcher. Use the environment feedback of past steps to avoid "
                    "repeating actions that had no effect.")

    def end_step(self, t: int, joint_action, reward: float, plan: StepPlan) -> None:
        super().end_step(t, joint_action, reward, plan)
        effects = self.last_effects or ["every action took effect"]
        self.rounds[-1] += " Environment feedback: " + " ".join(effects)

    def plan(self, state, t: int) -> StepPlan:
        p = super().plan(state, t)
        self.last_effects = self.violations(state, p.joint_action)
        return p

    def begin_episode(self, seed: int) -> None:
        super().begin_episode(seed)
        self.last_effects: list[str] = []


"""ReAct (Yao et al.): the central planner writes a thought, then the action. Departure: one
thought per step (no tool calls; the environment's feedback is the observation)."""

from readjax.planning.central import CentralPlan


class ReAct(CentralPlan):
    method = "react"
    lead = ("Thought:",)
    instruction = ("First write one line 'Thought: ...' reasoning about what the team should do next, "
                   "then the joint action of all robots.")

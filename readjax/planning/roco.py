"""RoCo (Mandi et al.): the robots talk in turn, each from its own view of the state, with the
whole dialog so far; a robot ends its turn with PROCEED (pass to the next robot) or EXECUTE
(the plan is agreed), always followed by the joint plan it proposes. At most
`max_dialog_calls` calls per dialog; the agreed (or last) plan gets RoCo's physical check, and a
failing plan starts a new dialog with the feedback, at most `max_replans` times per step.

History (RoCo's prompter): every earlier round, each with the state as the asking robot saw it,
the dialog of the attempt that was executed, the executed joint plan and its team reward
(`planner.Round`), within `PlannerConfig.history_tokens`.

- RoCo-L: only the last round of history in the prompt.
- RoCo-P: told when the environment was reset (the paper's disturbance test): a note in its
  history saying at which step the environment went back to the state it started the episode in.
"""

from __future__ import annotations

from readjax.planning import prompts
from readjax.planning.planner import Planner, Query, StepPlan

TURN = ("You are {who}. Talk with the other robots to agree on the next joint action. Write one line "
        "'Message: ...' to the others, then PROCEED to let the next robot speak, or EXECUTE when the plan "
        "is agreed, then the joint action of all robots.")


class RoCo(Planner):
    method, history = "roco", "all"

    def plan(self, state, t: int) -> StepPlan:
        env, feedback = self.env, []
        log: list[Query] = []
        out = prompts.output_format(env, lead=("Message:",), decision=True)
        last, last_dialog, problem_text = None, [], ""
        for _ in range(self.cfg.attempts(env)):
            dialog, plan = [], None
            for call in range(self.cfg.max_dialog_calls):
                agent = call % env.n_agents
                who = env.agents[agent]
                turn = ((f"{problem_text}\n" if problem_text else "")
                        + ("[Dialog]:\n" + "\n".join(dialog) + "\n" if dialog else "") + TURN.format(who=who))
                q = self.ask(log, self.messages(state, turn, view=agent), out, state, t, agent=agent, kind="dialog")
                joint, problem = self.parse_answer(q)
                dialog.append(f"[{who}]: " + (" ".join(q.response.split()) if q.ok and not q.context_overflow else "(no answer)"))
                if joint is None:
                    feedback.append(problem)
                    continue
                plan = joint
                if "EXECUTE" in q.response.upper().split():
                    break
            if plan is None:
                problem_text = "[Environment Feedback]: the robots agreed on no plan; agree on one."
                continue
            last, last_dialog = plan, dialog
            bad = self.violations(state, plan)
            if not bad:
                return StepPlan(plan, log, [], feedback, accepted=True, state=state, dialog=dialog)
            problem_text = prompts.physical_feedback(bad, prompts.plan_line(env, plan))
            feedback.append(problem_text)
        return StepPlan(last if last is not None else self.wait(), log, [], feedback, accepted=False, state=state,
                        dialog=last_dialog)


class RoCoL(RoCo):
    method, history = "roco-l", "last"


class RoCoP(RoCo):
    method = "roco-p"

    def told_reset(self, t: int) -> None:
        self.notes.append(f"[Notice]: at step {t} the environment was reset to the state it started "
                          f"the episode in.")

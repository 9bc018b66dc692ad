"""Reflexion (Shinn et al.): after each failed plan the LLM writes a self-reflection, kept in
memory and shown in every later prompt of the episode (costs one query each). Departure: the
failure signal is RoCo's physical verification, there is no separate evaluator."""

from readjax.planning import prompts
from readjax.planning.central import CentralPlan
from readjax.planning.planner import Query

REFLECT = ("Your plan failed. In one or two sentences, reflect on why it failed and what you will do "
           "differently. Do not give actions.")


class Reflexion(CentralPlan):
    method = "reflexion"

    def begin_episode(self, seed: int) -> None:
        super().begin_episode(seed)
        self.memory: list[str] = []

    def history_text(self, view: int | None = None, room: int | None = None) -> str:
        mem = "\n".join(f"[Reflection]: {m}" for m in self.memory[-5:])
        room = None if room is None else room - self._count_text(mem)
        return super().history_text(view, room) + ("\n" + mem if mem else "")

    def on_failed_plan(self, state, t: int, log: list[Query], answer: str, problem: str) -> None:
        messages = [{"role": "system", "content": prompts.system_prompt(self.env)},
                    {"role": "user", "content": f"[Current State]:\n{self.env.describe(state)}\n"
                                                f"Your plan:\n{answer}\n{problem}\n{REFLECT}"}]
        q = self.ask(log, messages, None, state, t, kind="reflect")
        if q.ok and q.response.strip():
            self.memory.append(" ".join(q.response.split())[:400])

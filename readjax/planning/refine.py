"""The refinement loop of a planning step: propose -> parse -> score -> check -> feedback.

Each turn asks the LLM (`Proposal`: the prompt, the answer's format, the agent asked), parses the
answer, scores the parsed proposal (`Scoring`: a critic advantage against a threshold alpha that
relaxes after every low score; no scoring for the baselines), checks it (RoCo's physical
verification, `check`), and on any failure sends the reason back as the next user turn (a low
score: the paper's "[Advantage Feedback]:" with its [Evaluation Score] and [Improve Feedback],
`prompts.advantage_feedback`). The loop ends at the first proposal that passes both, or when
`budget` queries are spent (counted in the step's log since the loop began, so queries a hook adds
count too); then the best-scoring proposal (scored) or the last parsed one (unscored, or
`PlannerConfig.fallback` "last") is the fallback, not accepted. The paper does not say what runs
when the re-plan budget is spent; executing the best-scoring proposal is our choice, and
"last" (the final proposal, as a loop that simply stops would run) is the alternative it is
measured against (docs/planning.md).

What the budget counts: the queries of one `refine` call, the first proposal and its re-plans
(`cfg.attempts` = `max_replans` + 1 by default). ReAd-J and Central Plan make one call per step,
so their budget is per step; ReAd-S makes one call per agent, so its budget is per agent (a step
of ReAd-S may cost up to n_agents times as many queries). alpha starts from `Scoring.alpha` (the
task's threshold) at every call: at every step, and for ReAd-S at every agent (the paper's
Algorithm 2 relaxes one alpha through the agents of a step; see `advantage_planners.py`).

A proposal that passes the score gets the paper's pass message ("[Advantage Feedback]: ...
[Evaluation Score]: ... The advantage score is high enough.", appendix H); the loop sends no
further turn, so it is not in `feedback` (the turns sent) but in `Refined.evaluation`, which ends
the agent's dialog d that ReAd-S shows its later agents (Algorithm 2: H <- H u {d}) and that
`StepPlan.evaluations` records. `Refined.score` is the executed proposal's score (the accepted one,
else the fallback), which is not `scores[-1]` when nothing passed.

`single_step=True` is ReAd's ablation (the paper's Table 2: the critic's second role, refinement,
removed): every parsed proposal is still scored (the score is recorded, and shown in the history),
but the score never rejects it and sends no feedback (nor the pass message), and alpha never
relaxes. The physical check stays exactly as in Central Plan: a proposal that fails it gets RoCo's
physical feedback and is re-planned within the same budget, an unreadable answer is asked again,
and if the budget runs out the last parsed proposal is the fallback (not the best-scoring one:
choosing by score would be the critic's refinement again).

ReAd-J and Central Plan (and the baselines built on it) refine one joint plan (`refine_joint`);
ReAd-S refines each agent's action in turn, sharing the step's log. RoCo's dialog is its own loop
(`roco.py`): a proposal there is a whole dialog.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Callable

from readjax.planning import prompts
from readjax.planning.llm.base import Message, OutputFormat
from readjax.planning.planner import Query, StepPlan, extend, relax

if TYPE_CHECKING:
    from readjax.planning.planner import Planner


@dataclasses.dataclass(frozen=True)
class Proposal:
    """How a method asks: the first prompt (each feedback turn extends it), the answer's format,
    and the agent asked (None: the joint plan; else that agent's own action is parsed)."""
    messages: list[Message]
    output: OutputFormat | None
    agent: int | None = None
    kind: str = "plan"


@dataclasses.dataclass(frozen=True)
class Scoring:
    """How proposals are scored: a proposal passes when `advantage(proposal) > alpha`; a lower
    score gets the paper's feedback on `who`'s plan (`joint`) or action, and alpha relaxes."""
    advantage: Callable[[Any], float]
    alpha: float
    who: str
    joint: bool = False
    relax: Callable[[float], float] = relax

    def feedback(self, score: float, alpha: float, answer: str, passed: bool = False) -> str:
        return prompts.advantage_feedback(self.who, score, alpha, answer, passed=passed, joint=self.joint)


@dataclasses.dataclass
class Refined:
    proposal: Any | None     # the accepted proposal, else the fallback; None when no answer parsed
    accepted: bool
    scores: list[float]      # of every scored proposal, in order
    feedback: list[str]      # every feedback turn sent, in order
    score: float | None = None       # the executed `proposal`'s score; None: unscored or none parsed
    response: str = ""               # the executed `proposal`'s answer
    evaluation: str | None = None    # the pass message that accepted it (scored, not single-step)


# What a refinement made of each query (Query.verdict): a failed query (server), a prompt over the
# model's window, an answer that did not parse, a score not above alpha, a proposal that failed
# RoCo's physical check, the accepted one.
VERDICTS = ("failed", "overflow", "parse", "advantage", "physics", "accepted")

Check = Callable[[Any], list[str]]                     # a proposal -> its physical feedback lines
FailedCheckHook = Callable[[list[Query], Query, str], None]   # (log, query, physical feedback)


def refine(planner: Planner, log: list[Query], state, t: int, proposal: Proposal, *,
           scoring: Scoring | None = None, check: Check | None = None,
           on_failed_check: FailedCheckHook | None = None, single_step: bool = False,
           budget: int | None = None) -> Refined:
    """Refine one proposal; every query is appended to `log`. `budget`: queries at the most, None:
    the planner's `cfg.attempts`. `on_failed_check` runs after a proposal fails the check (before
    its feedback is sent back), e.g. Reflexion's self-reflection. `single_step`: scores are
    recorded but never gate (the module's docstring); the check and its re-plans still apply."""
    budget = planner.cfg.attempts(planner.env) if budget is None else budget
    messages, start = proposal.messages, len(log)
    alpha = scoring.alpha if scoring is not None else None     # from the threshold at every call
    scores, feedback, best, last = [], [], None, None          # best, last: (action, score, answer)
    while len(log) - start < budget:
        q = planner.ask(log, messages, proposal.output, state, t, agent=proposal.agent, kind=proposal.kind)
        action, problem = planner.parse_answer(q, proposal.agent)
        q.verdict = "failed" if not q.ok else "overflow" if q.context_overflow else "parse"
        if action is not None:
            s, passed = None, True
            if scoring is not None:
                s = q.score = float(scoring.advantage(action))
                scores.append(s)
                if best is None or s > best[1]:
                    best = (action, s, q.response)
                passed = single_step or s > alpha
                q.threshold = None if single_step else alpha
            last = (action, s, q.response)
            q.verdict = "accepted" if passed else "advantage"
            if passed:
                bad = check(action) if check is not None else []
                if not bad:
                    evaluation = (scoring.feedback(s, alpha, q.response, passed=True)
                                  if scoring is not None and not single_step else None)
                    return Refined(action, True, scores, feedback, s, q.response, evaluation)
                q.verdict = "physics"
                problem = prompts.physical_feedback(bad, q.response)
                if on_failed_check is not None:
                    on_failed_check(log, q, problem)
            else:
                problem = scoring.feedback(s, alpha, q.response)
                alpha = scoring.relax(alpha)
        feedback.append(problem)
        messages = extend(messages, q.response, problem)
    fallback = best if best is not None and not single_step and planner.cfg.fallback == "best" else last
    if fallback is None:
        return Refined(None, False, scores, feedback)
    return Refined(fallback[0], False, scores, feedback, fallback[1], fallback[2])


def refine_joint(planner: Planner, state, t: int, proposal: Proposal, **kw) -> StepPlan:
    """A step that refines one joint plan (`refine`'s keywords); all WAIT when no answer parsed."""
    log: list[Query] = []
    r = refine(planner, log, state, t, proposal, **kw)
    joint = r.proposal if r.proposal is not None else planner.wait()
    executed = {"joint": r.score} if r.score is not None else {}
    return StepPlan(joint, log, r.scores, r.feedback, r.accepted, executed_scores=executed,
                    evaluations=[r.evaluation] if r.evaluation else [], state=state)

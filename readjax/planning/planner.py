"""What every planner shares: the per-step query log, asking the LLM, parsing, and verification.

A planner is host code. Per episode: `begin_episode(seed)`; per step: `plan(state, t)` returns a
`StepPlan` (the joint action to execute and every query it cost, as `Query` records), then
`end_step(...)` tells it what happened. The runner (`episode.py`) owns the environment; planners
never step it. How a proposal is refined within a step is `refine.py`.

History (the paper's baselines table): each executed step is a `Round` in `rounds`; a method
with `history = "all"` (RoCo, Central Plan, ReAct, Reflexion, MindAgent) shows every earlier
round, one with "last" (ReAd-J, ReAd-S, RoCo-L, the LLM policy) only the previous one; the block
is bounded by `PlannerConfig.history_tokens` (`prompts.history_text`). `notes` (RoCo-P's reset
notice) are always shown.

Context window. With a backend that knows its model's window (`context_tokens`, `count_tokens`:
smollm2), every prompt is fitted to it: the history gets what the system prompt, the state and the
instruction leave (less `REPLAN_ROOM` for a re-plan exchange), counted in the model's own tokens,
and a re-plan conversation drops its oldest exchanges first (`fit_prompt`). A prompt that still
does not fit comes back as `context_overflow`: a failed attempt of the planner (the episode stays
complete), never a server failure that a resumed sweep would run again forever.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from readjax.envs.base import Task, checks_motion
from readjax.envs.compiled import compiled
from readjax.envs.errors import ParseError
from readjax.planning import prompts
from readjax.planning.llm.base import Backend, Completion, Message, OutputFormat, QueryContext

if TYPE_CHECKING:
    from readjax.critic.score import Critic


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    max_replans: int | None = None      # None: the task profile's `max_replans`
    threshold: float | None = None      # ReAd's alpha in critic units; None: the critic's calibrated, else the task profile's
    max_dialog_calls: int = 10          # RoCo: LLM calls per dialog round
    history_tokens: int = 2000          # the history's budget (the model's tokens where the backend counts them, else
                                        # prompts.estimate_tokens); oldest rounds go first
    fallback: str = "best"              # ReAd when no proposal passes: execute the best-scoring ("best") or the last ("last")

    def replans(self, env: Task) -> int:
        return self.max_replans if self.max_replans is not None else env.profile.max_replans

    def attempts(self, env: Task) -> int:
        """Proposals per step at the most: the first and its re-plans."""
        return self.replans(env) + 1

    def alpha_and_source(self, env: Task, critic: Critic | None = None, agent: str | None = None) -> tuple[float, str]:
        """ReAd's starting alpha and where it came from: "--threshold" when set, else "critic" (the
        alpha `python -m experiments.calibrate` stored in the critic's critic.json; with `agent`,
        ReAd-S's local alpha of that agent, "critic-local", when the calibration has one), else
        "profile" (the task profile's threshold)."""
        if self.threshold is not None:
            return float(self.threshold), "--threshold"
        if agent is not None and calibrated_alpha(critic, agent) is not None:
            return calibrated_alpha(critic, agent), "critic-local"
        calibrated = calibrated_alpha(critic)
        if calibrated is not None:
            return calibrated, "critic"
        return float(env.profile.threshold), "profile"

    def alpha(self, env: Task, critic: Critic | None = None, agent: str | None = None) -> float:
        return self.alpha_and_source(env, critic, agent)[0]


def calibrated_alpha(critic: Critic | None, agent: str | None = None) -> float | None:
    """The alpha stored with the critic by experiments.calibrate (critic.json "calibration"): the
    joint score's, or with `agent` that agent's local one (ReAd-S); None when there is none."""
    cal = (getattr(critic, "meta", None) or {}).get("calibration")
    if not isinstance(cal, dict):
        return None
    if agent is not None:
        cal = ((cal.get("local") or {}).get("agents") or {}).get(agent)
    alpha = cal.get("alpha") if isinstance(cal, dict) else None
    if isinstance(alpha, (int, float)) and not isinstance(alpha, bool) and np.isfinite(alpha):
        return float(alpha)
    return None


@dataclasses.dataclass
class Query:
    """One LLM request of a step, as `episodes.jsonl` records it (`to_json`). `parse_error` is set
    when the answer could not be read, `score` when the parsed proposal was scored, `threshold`
    when that score was held against ReAd's alpha (the one then in force), `verdict` when a
    refinement judged it (`refine.VERDICTS`), `truncated` / `original_chars` when the backend
    capped the answer's size; each appears in the record only when set."""
    kind: str                       # "plan", "dialog" (RoCo) or "reflect" (Reflexion)
    agent: int | None               # the agent asked; None: the joint plan
    response: str
    error: str | None               # the backend's failure, None when answered
    cached: bool
    prompt_tokens: int
    completion_tokens: int
    seconds: float
    parse_error: str | None = None
    score: float | None = None
    original_chars: int | None = None   # set when the backend cut the answer at its size cap
    context_overflow: bool = False      # the prompt did not fit the model's context window
    threshold: float | None = None      # ReAd's alpha the score was held against
    verdict: str | None = None          # what the refinement made of it (refine.VERDICTS)

    @classmethod
    def from_completion(cls, c: Completion, kind: str = "plan", agent: int | None = None) -> Query:
        return cls(kind, agent, c.text, c.error, c.cached, c.prompt_tokens, c.completion_tokens,
                   round(c.seconds, 4), original_chars=c.original_chars if c.truncated else None,
                   context_overflow=c.context_overflow)

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_json(self) -> dict:
        record = {"kind": self.kind, "agent": self.agent, "response": self.response, "error": self.error,
                  "cached": self.cached, "prompt_tokens": self.prompt_tokens,
                  "completion_tokens": self.completion_tokens, "seconds": self.seconds}
        if self.parse_error is not None:
            record["parse_error"] = self.parse_error
        if self.score is not None:
            record["score"] = self.score
        if self.original_chars is not None:
            record["truncated"], record["original_chars"] = True, self.original_chars
        if self.context_overflow:
            record["context_overflow"] = True
        if self.threshold is not None:
            record["threshold"] = self.threshold
        if self.verdict is not None:
            record["verdict"] = self.verdict
        return record


@dataclasses.dataclass
class StepPlan:
    """A step's plan. `scores`: every scored proposal's score, in order (unchanged meaning);
    `executed_scores`: the score of what is executed, {"joint": s} for a joint plan (ReAd-J), else
    {agent name: s} in planning order for each agent's executed action (ReAd-S; None for an agent
    with no scored proposal), empty when unscored; when nothing passed it is the fallback's score,
    not `scores[-1]`. `evaluations`: the paper's pass message ("[Advantage Feedback]: ... The
    advantage score is high enough.") of each accepted proposal, in order (never sent as a turn, so
    not in `feedback`, the turns sent)."""
    joint_action: np.ndarray
    queries: list[Query]
    scores: list[float]
    feedback: list[str]
    accepted: bool           # a proposal passed every check (else the best or last one is executed)
    executed_scores: dict[str, float | None] = dataclasses.field(default_factory=dict)
    evaluations: list[str] = dataclasses.field(default_factory=list)
    state: Any = None        # the state it was planned in (the round's state text in the history)
    dialog: list[str] = dataclasses.field(default_factory=list)   # the executed attempt's dialog lines


@dataclasses.dataclass
class Round:
    """One executed step as the history shows it: the state the planner saw (described from the
    asking agent's view when rendered, so a partial-view method keeps its partial view), the
    executed attempt's dialog (RoCo's turns, ReAd-S's accepted answers), the outcome line (executed
    joint action, team reward, the executed action's advantage score(s) and the pass message) and
    feedback lines (MindAgent's environment feedback)."""
    t: int
    env: Task
    state: Any
    dialog: list[str]
    outcome: str
    feedback: list[str]
    _texts: dict = dataclasses.field(default_factory=dict, repr=False)

    def text(self, view: int | None = None) -> str:
        if view not in self._texts:
            lines = [f"[Round {self.t}]"]
            if self.state is not None:
                lines += ["[State]:", self.env.describe(self.state, view)]
            if self.dialog:
                lines += ["[Dialog]:", *self.dialog]
            self._texts[view] = "\n".join(lines + [self.outcome, *self.feedback])
        return self._texts[view]


class Planner:
    method = "planner"
    needs_critic = False
    history = "all"          # "all" rounds or the "last" round in the prompt

    def __init__(self, env: Task, llm: Backend, critic: Critic | None = None, cfg: PlannerConfig = PlannerConfig()):
        if self.needs_critic and critic is None:
            raise ValueError(f"{self.method} scores proposals with a critic: pass --critic DIR "
                             f"(train one with python -m experiments.train_critic --task {env.name} --out DIR)")
        self.env, self.llm, self.critic, self.cfg = env, llm, critic, cfg
        self._verify = compiled(env).verify
        self.seed, self.rounds, self.notes = 0, [], []

    # ------------------------------------------------------------ episode hooks
    def begin_episode(self, seed: int) -> None:
        self.seed, self.rounds, self.notes = seed, [], []

    def end_step(self, t: int, joint_action, reward: float, plan: StepPlan) -> None:
        """The step's `Round` in the history. Its outcome line: what was executed, its reward, and
        the executed action's score(s) (`plan.executed_scores`: the joint plan's, or each agent's for
        ReAd-S), with the paper's pass message when the executed joint plan passed the score (ReAd-J's
        H <- {d})."""
        line = f"Step {t}: executed {prompts.plan_line(self.env, joint_action)}; team reward {reward:g}."
        scores = plan.executed_scores
        if list(scores) == ["joint"]:
            line += f" Advantage score {scores['joint']:.4f}."
            if plan.evaluations:
                line += " " + prompts.PASS_MESSAGE
        elif scores:
            line += " Advantage scores: " + ", ".join(
                f"{who} {'none' if s is None else f'{s:.4f}'}" for who, s in scores.items()) + "."
        self.rounds.append(Round(t, self.env, plan.state, list(plan.dialog), line, self.round_feedback(plan)))

    def round_feedback(self, plan: StepPlan) -> list[str]:
        """Feedback lines a method adds to the step's round (MindAgent: the environment's)."""
        return []

    def told_reset(self, t: int) -> None:
        """The episode runner reset the environment before step `t` to the state the episode started
        in (its step counter still at `t`), without the planner's doing; only RoCo-P is told, the
        other methods ignore it (the paper's disturbance test gives them no hint)."""

    def plan(self, state, t: int) -> StepPlan:
        raise NotImplementedError

    # ------------------------------------------------------------ shared parts
    def history_text(self, view: int | None = None, room: int | None = None) -> str:
        """The earlier rounds ("all", or the "last" one) as agent `view` sees them, within
        `cfg.history_tokens` and `room` (the prompt's space left in the model's window; None:
        unknown), the oldest dropped first, after the notes (RoCo-P's reset notice), which are
        always shown."""
        rounds = self.rounds[-1:] if self.history == "last" else self.rounds
        budget = self.cfg.history_tokens if room is None else min(self.cfg.history_tokens, room)
        return prompts.history_text(self.notes, [r.text(view) for r in rounds], budget, count=self._count_text)

    def _count_text(self, text: str) -> int:
        """A text's tokens: the model's count where the backend has one, else the estimate."""
        count = getattr(self.llm, "count_tokens", None)
        if count is None:
            return prompts.estimate_tokens(text)
        empty = vars(self).get("_empty_message_tokens")
        if empty is None:      # the chat template's own tokens, counted once per planner
            empty = self._empty_message_tokens = count([{"role": "user", "content": ""}])
        return count([{"role": "user", "content": text}]) - empty

    def ask(self, log: list[Query], messages: list[Message], output: OutputFormat | None, state, t: int,
            agent: int | None = None, kind: str = "plan") -> Query:
        """One LLM request, appended to the step's `log`; its sample key numbers it within the step."""
        ctx = QueryContext(seed=self.seed, step=t, query=len(log), agent=agent, env=self.env, state=state)
        q = Query.from_completion(self.llm.complete(fit_prompt(messages, self.llm), output, ctx), kind, agent)
        log.append(q)
        return q

    def parse_answer(self, q: Query, agent: int | None = None) -> tuple[Any, str | None]:
        """The joint action (or `agent`'s action) in an answer, or (None, feedback text) for a failed
        query or a parse error (recorded on the query)."""
        if not q.ok:
            return None, prompts.failed_query_feedback(q.error)
        if q.context_overflow:
            return None, prompts.OVERFLOW_FEEDBACK
        try:
            return self.env.parse(q.response, agent), None
        except ParseError as e:
            q.parse_error = str(e)
            return None, prompts.parse_feedback(str(e))

    def violations(self, state, joint_action, agents=None) -> list[str]:
        """RoCo-style physical feedback lines for the actions that would fail (empty when fine): the
        task's rules, then, where they pass, the host-side motion check of a task that has one
        (`checks_motion`, `MotionCheckedTask.motion_feedback`: the arms' motion planning of a
        tabletop task made with arms=True), in RoCo's order."""
        v = np.asarray(self._verify(state, np.asarray(joint_action, np.int32)))
        if agents is not None:
            only = np.zeros(v.shape, bool)
            only[list(agents)] = True
            v = np.where(only, v, 0)
        lines = self.env.violation_text(v, joint_action)
        if lines or not checks_motion(self.env):
            return lines
        return self.env.motion_feedback(state, joint_action, agents)

    def wait(self) -> np.ndarray:
        return np.full(self.env.n_agents, self.env.wait_action, np.int32)

    def messages(self, state, instruction: str, view: int | None = None, agents: tuple[str, ...] | None = None,
                 system_extra: str = "") -> list[Message]:
        """The system prompt (the rules and the action syntax for `agents`, all when None) and the
        user turn: the history, the state (as agent `view` sees it; None: the global state), then
        the instruction."""
        system = {"role": "system", "content": prompts.system_prompt(self.env, agents, system_extra)}
        tail = f"[Current State]:\n{self.env.describe(state, view)}\n{instruction}"
        room = None
        if getattr(self.llm, "count_tokens", None) is not None:
            room = self.llm.context_tokens - REPLAN_ROOM - self.llm.count_tokens([system, {"role": "user", "content": tail}])
        return [system, {"role": "user", "content": f"{self.history_text(view, room)}\n{tail}"}]


# The model's tokens a prompt leaves free, past its history, for one re-plan exchange (an answer of
# a few lines and the feedback on it: ReAd's advantage feedback is the longest, ~150 tokens).
REPLAN_ROOM = 400


def fit_prompt(messages: list[Message], llm) -> list[Message]:
    """`messages` within the backend's context window where it knows it: a re-plan conversation
    (system, user, then answer/feedback pairs) drops its oldest pairs first; the newest pair stays."""
    count = getattr(llm, "count_tokens", None)
    if count is None:
        return messages
    head, turns = messages[:2], messages[2:]
    while len(turns) > 2 and count(head + turns) > llm.context_tokens:
        turns = turns[2:]
    return head + turns


def relax(alpha: float) -> float:
    """The threshold after a failed attempt: halved when positive, its magnitude doubled when
    negative (the paper's Algorithm 2/3 and its run logs); 0 stays 0."""
    return alpha / 2 if alpha > 0 else alpha * 2


def extend(messages: list[Message], answer: str, feedback: str) -> list[Message]:
    return messages + [{"role": "assistant", "content": answer or "(no answer)"},
                       {"role": "user", "content": feedback}]

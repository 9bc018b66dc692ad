"""Prompt texts: the system prompt per task, the state, history, and the feedback formats.

The advantage feedback follows the paper's appendix H word for word; the physical feedback and
the parse-failure feedback follow RoCo. A task's rules and action help come from its family's
profile (`env.profile`, kept beside the env code); the state text (`env.describe`) says what
varies by level: the cubes, the targets, the recipe.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from readjax.envs.base import MOTION_FAILED, Task
from readjax.planning.llm.base import OutputFormat

# Vocabularies larger than this are described by their verb patterns and object names: listing
# every multi-word action of a large vocabulary would fill the prompt of a small model.
# The prompts' version: part of an evaluation's identity (experiments.evaluate run.json), so that a
# run is never continued with prompts that say other things. Raise it when what a prompt says changes.
# 3: the history and re-plan turns fitted to the model's context window where the backend counts
# tokens (smollm2); 2: rounds of history with the state, dialog and feedback; 1: one line per step.
PROMPT_VERSION = 3
ENUMERATE_UP_TO = 30
SLOT_LABELS = ("object", "target")


def rules(env: Task) -> str:
    """The task profile's rules, filled in with the agents and the task's parameters."""
    return env.profile.rules.format(agents=_and(env.agents), **dataclasses.asdict(env.params))


def _and(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def action_patterns(actions) -> str:
    """A vocabulary as verb patterns and the names in their slots, derived from the texts:
    upper-case words are verbs, a position whose word varies among actions of one shape is a slot
    ("PICK <object>; PUT <object> on <target>; ..., where <object> is one of: ...")."""
    groups: dict[tuple, list[list[str]]] = {}
    for a in actions:
        words = a.split()
        groups.setdefault(tuple(w if w.isupper() else None for w in words), []).append(words)
    patterns, slots = [], {}          # slot label -> its names
    for shape, members in groups.items():
        parts, n = [], 0
        for k, verb in enumerate(shape):
            names = list(dict.fromkeys(m[k] for m in members))
            if verb is not None or len(names) == 1:
                parts.append(names[0])
                continue
            label = SLOT_LABELS[min(n, len(SLOT_LABELS) - 1)]
            n += 1
            base, j = label, 2
            while slots.get(label, names) != names:     # the same label for another set of names
                label, j = f"{base}{j}", j + 1
            slots[label] = names
            parts.append(f"<{label}>")
        patterns.append(" ".join(parts))
    where = "; ".join(f"<{label}> is one of: {', '.join(names)}" for label, names in slots.items())
    return "; ".join(patterns) + (f"; where {where}" if where else "")


def action_syntax(env: Task, agents: tuple[str, ...]) -> str:
    names = env.action_names(0)
    acts = ", ".join(names) if len(names) <= ENUMERATE_UP_TO else action_patterns(names)
    lines = "\n".join(f"NAME {a} ACTION <action>" for a in agents)
    return (f"Actions: {acts}. {env.profile.action_help}\n"
            f"End your answer with exactly these lines, one per robot:\n{lines}")


def output_format(env: Task, agents: tuple[str, ...] | None = None, lead: tuple[str, ...] = (),
                  decision: bool = False) -> OutputFormat:
    return OutputFormat(agents=tuple(agents or env.agents), actions=tuple(env.action_names(0)), lead=lead,
                        decision=decision)


def system_prompt(env: Task, agents: tuple[str, ...] | None = None, extra: str = "") -> str:
    agents = tuple(agents or env.agents)
    text = rules(env) + "\n" + action_syntax(env, agents)
    return text + ("\n" + extra if extra else "")


def plan_line(env: Task, joint_action) -> str:
    return ", ".join(f"NAME {env.agents[i]} ACTION {env.action_names(i)[int(a)]}" for i, a in enumerate(joint_action))


# ---------------------------------------------------------------- feedback (paper appendix H)
ADVANTAGE_HEADER = "[Advantage Feedback]:"
PHYSICS_HEADER = "[Environment Feedback]:"     # RoCo's (`physical_feedback`)
PASS_MESSAGE = "The advantage score is high enough."
DIALOG_CHARS = 600       # an earlier agent's answer in ReAd-S's dialog: its last this many characters


def advantage_feedback(who: str, score: float, threshold: float, previous: str, passed: bool,
                       joint: bool = False) -> str:
    """The paper's advantage feedback on `who`'s action (`joint`: "`who`'s plan"), appendix H:

        "The Advantage Feedback comprises of [Evaluation Score] and [Improvement Feedback]. If the
        advantage score of the action is higher than a threshold, the response will only contain
        [Evaluation Score]. Otherwise, we perform a re-plan to improve the previous action, and the
        response will include both [Evaluation Score] and [Improvement Feedback]."

    and its examples, after each "[Bob Response]":

        [Advantage Feedback]:
        [Evaluation Score]:
        The advantage score of Bob's action is -3.2211!
        The score is low and the plan needs to be changed!
        [Improve Feedback]
        Bob's previous response:
        ...
        The advantage score score is -3.221, it is too low to run, the answer may contain a
        misunderstanding of the state of the environment, you must change your action to raise the
        advantage score over -0.2!

    and, when it passes, "[Advantage Feedback]: [Evaluation Score]: The advantage score of Bob's
    action is 0.6383! The advantage score is high enough." (the examples' typo "score score" is
    not copied). A low score's text is sent to the LLM as the re-plan turn; a passing score's text
    ends the agent's dialog (`accepted_dialog`), which ReAd-S's later agents see."""
    head = evaluation_score(who, score, joint) + "\n"
    if passed:
        return head + PASS_MESSAGE
    return (head + "The score is low and the plan needs to be changed!\n[Improve Feedback]\n"
            f"{who}'s previous response:\n{previous.strip()}\n"
            f"The advantage score is {score:.3f}, it is too low to run, the answer may contain a misunderstanding "
            f"of the state of the environment, you must change your action to raise the advantage score over "
            f"{threshold:.3g}!")


def evaluation_score(who: str, score: float, joint: bool = False) -> str:
    """The header and the [Evaluation Score] line of the advantage feedback, alone: what ReAd-S's
    later agents see of an earlier agent whose proposals all scored too low (the best-scoring one
    is executed; the paper's loop never ends without a pass, so it gives no text for this)."""
    subject = f"{who}'s plan" if joint else f"{who}'s action"
    return f"{ADVANTAGE_HEADER}\n[Evaluation Score]:\nThe advantage score of {subject} is {score:.4f}!"


def accepted_dialog(who: str, response: str, evaluation: str | None = None, limit: int = DIALOG_CHARS) -> str:
    """An agent's dialog d as appendix H lays it out ("[Alice Response]: ...", then the advantage
    feedback that accepted it), for ReAd-S's later agents (Algorithm 2: H <- H u {d}). The answer
    keeps its last `limit` characters (its NAME ... ACTION line is last); `evaluation`: the
    feedback that ended the dialog (`advantage_feedback(..., passed=True)`; for a fallback that
    never passed, its `evaluation_score` alone), None: none (the single-step ablation)."""
    text = response.strip()
    if len(text) > limit:
        text = "..." + text[-limit:]
    return f"[{who} Response]:\n{text}" + (f"\n{evaluation}" if evaluation else "")


def physical_feedback(lines: list[str], previous: str) -> str:
    """RoCo's environment feedback on a plan. Lines that start with RoCo's line for a failed arm
    motion (`MOTION_FAILED`, tasks made with arms=True) put it before the plan, as RoCo does."""
    head = "Your previous plan:"
    if lines and lines[0] == MOTION_FAILED:
        head, lines = lines[0], lines[1:]
    return (PHYSICS_HEADER + "\n" + head + "\n" + previous.strip() + "\n"
            + "\n".join(lines) + "\nRe-plan: change the failing actions.")


def parse_feedback(error: str) -> str:
    return (f"[Format Feedback]:\nYour response could not be parsed: {error}.\n"
            "Answer again and end with one line per robot of the form NAME <robot> ACTION <action>.")


OVERFLOW_FEEDBACK = ("[System]: the previous prompt did not fit your context window and got no answer. "
                     "Answer again, briefly.")


def failed_query_feedback(error: str) -> str:
    return f"[System]: the previous request failed ({error}). Answer the question again."


def estimate_tokens(text: str) -> int:
    """A prompt's size in tokens, estimated as one token per 4 characters (rounded up): the same
    for every backend (the oracle asks no tokenizer; a server's costs a request)."""
    return -(-len(text) // 4)


def omitted_line(n: int) -> str:
    return f"[{n} earlier round{'s' if n != 1 else ''} omitted to keep the history short.]"


def history_text(notes: list[str], rounds: list[str], budget: int | None = None,
                 count: Callable[[str], int] = estimate_tokens) -> str:
    """The [History] block: the `notes` (always shown), then the newest `rounds` that fit `budget`
    tokens (`count`, counting the notes) in order; the oldest go first and one line says how many
    were omitted. The newest round is kept even when it alone exceeds the budget."""
    if not notes and not rounds:
        return "[History]: none yet."
    used, kept = sum(count(n) for n in notes), []
    for r in reversed(rounds):
        cost = count(r)
        if kept and budget is not None and used + cost > budget:
            break
        kept.insert(0, r)
        used += cost
    omitted = len(rounds) - len(kept)
    return "[History]:\n" + "\n".join(list(notes) + ([omitted_line(omitted)] if omitted else []) + kept)

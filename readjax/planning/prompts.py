"""Prompt texts: the system prompt per task, the state, history, and the feedback formats.

The advantage feedback follows the paper's appendix H word for word; the physical feedback and
the parse-failure feedback follow RoCo. A task's rules and action help come from its family's
profile (`env.profile`, kept beside the env code); the state text (`env.describe`) says what
varies by level: the cubes, the targets, the recipe.
"""

from __future__ import annotations

import dataclasses

from readjax.envs.base import Task
from readjax.planning.llm.base import OutputFormat

# Vocabularies larger than this are described by their verb patterns and object names: listing
# every multi-word action of a large vocabulary would fill the prompt of a small model.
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
def advantage_feedback(who: str, score: float, threshold: float, previous: str, passed: bool,
                       joint: bool = False) -> str:
    subject = f"{who}'s plan" if joint else f"{who}'s action"
    head = f"[Evaluation Score]:\nThe advantage score of {subject} is {score:.4f}!\n"
    if passed:
        return head + "The advantage score is high enough."
    return (head + "The score is low and the plan needs to be changed!\n[Improve Feedback]\n"
            f"{who}'s previous response:\n{previous.strip()}\n"
            f"The advantage score is {score:.3f}, it is too low to run, the answer may contain a misunderstanding "
            f"of the state of the environment, you must change your action to raise the advantage score over "
            f"{threshold:.3g}!")


def physical_feedback(lines: list[str], previous: str) -> str:
    return ("[Environment Feedback]:\nYour previous plan:\n" + previous.strip() + "\n"
            + "\n".join(lines) + "\nRe-plan: change the failing actions.")


def parse_feedback(error: str) -> str:
    return (f"[Format Feedback]:\nYour response could not be parsed: {error}.\n"
            "Answer again and end with one line per robot of the form NAME <robot> ACTION <action>.")


def failed_query_feedback(error: str) -> str:
    return f"[System]: the previous request failed ({error}). Answer the question again."


def history_text(rounds: list[str]) -> str:
    return "[History]:\n" + "\n".join(rounds) if rounds else "[History]: none yet."

"""The tabletop tasks' text on the host, apart from the jitted task: RoCo's action syntax parsed
to action ids (`ActionParser`) and the feedback lines for refused actions (`violation_text`).
A task holds its parser (`env.parser`); its `parse`, `parse_action` and `violation_text` are these.
Each family's `describe` (the prompt's state) stays with the family's rules."""

from __future__ import annotations

import re

import numpy as np

from readjax.envs import plan_text
from readjax.envs.errors import ParseError
from readjax.envs.rocobench.codes import OK


class ActionParser:
    """Action texts -> ids for one task: `actions` (texts, WAIT first), `verbs` (verb -> syntax, for
    the errors), the object names and the other targets an action may name (`extra`), and
    `shape_hint(words)`, the task's hint for a known verb with a wrong shape."""

    def __init__(self, actions, verbs: dict[str, str], objects: tuple[str, ...], extra: tuple[str, ...], shape_hint):
        self.verbs, self.objects, self.extra, self.shape_hint = verbs, tuple(objects), tuple(extra), shape_hint
        self.lookup = {norm(a): i for i, a in enumerate(actions)}

    def action(self, text: str) -> int:
        """One action's text ("PICK cheese", "PUT ham on cutting_board") -> its id, or a ParseError
        that says what is wrong (unknown verb, unknown object, wrong shape)."""
        key = norm(text)
        if key in self.lookup:
            return self.lookup[key]
        words = key.split()
        verbs = ", ".join(self.verbs.values())
        if not words:
            raise ParseError(f"empty action; the actions are {verbs}")
        if words[0] not in self.verbs:
            raise ParseError(f"unknown action {words[0]!r}; the actions are {verbs}")
        names = set(self.objects) | set(self.extra)
        unknown = [w for w in words[1:] if w not in names and w not in ("on", "place")]
        if unknown:
            raise ParseError(f"unknown object {unknown[0]!r} in {text.strip()!r}; the objects are "
                             f"{', '.join(self.objects + self.extra)}")
        raise ParseError(f"{text.strip()!r} is not a valid action: {self.verbs[words[0]]} "
                         f"({self.shape_hint(words)})")

    def plan(self, text, agents: tuple[str, ...], agent: int | str | None = None):
        """RoCo's syntax: ``NAME <robot> ACTION <action>`` lines (an ``EXECUTE`` line and any other
        text are ignored). Returns the joint action, or with `agent` that robot's action id alone."""
        return plan_text.parse_plan(text, agents, lambda i, words: self.action(words), agent, "robot")


def violation_text(violation_line, actions, violations, joint_action) -> list[str]:
    """RoCo-style feedback lines (`violation_line(agent, action text, code)`) for the agents whose
    actions fail."""
    lines = []
    for i, (v, a) in enumerate(zip(np.asarray(violations).tolist(), np.asarray(joint_action).tolist())):
        if v != OK:
            lines.append(violation_line(i, actions[a], v))
    return lines


def norm(text: str) -> str:
    """Case, surrounding punctuation, brackets and repeated spaces do not matter."""
    t = text.strip().strip(".,;").replace("[", "").replace("]", "")
    t = re.sub(r"\s+", " ", t).lower()
    return t

"""RoCo's plan syntax, shared by every task: ``NAME <agent> ACTION <action>`` lines.

Other lines (an ``EXECUTE`` line, reasoning) are ignored. A task supplies only how one action's
text becomes an id; the line handling and its ParseErrors live here once.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import numpy as np

from readjax.envs.errors import ParseError

MAX_TEXT = 1_000_000  # characters inspected; longer answers are rejected, not scanned
_NAME = re.compile(r"^\s*NAME\b", re.IGNORECASE)
_LINE = re.compile(r"^\s*NAME\s+(\S+)\s+ACTION\s+(.+?)\s*$", re.IGNORECASE)


def agent_index(agents: Sequence[str], agent, noun: str = "agent") -> int:
    """An agent given by index or (case-insensitive) name -> its index, else a ParseError."""
    if isinstance(agent, (int, np.integer)) and 0 <= agent < len(agents):
        return int(agent)
    if isinstance(agent, str):
        for i, name in enumerate(agents):
            if name.lower() == agent.strip().lower():
                return i
    raise ParseError(f"unknown {noun} {agent!r}; the {noun}s are {', '.join(agents)}")


def parse_plan(text, agents: Sequence[str], parse_action: Callable[[int, str], int], agent=None,
               noun: str = "agent", example: str = "WAIT"):
    """The joint action (one id per agent) in `text`, or with `agent` that agent's id alone.
    `parse_action(i, action_text)` reads agent i's action. Raises ParseError, and only that."""
    if not isinstance(text, str):
        raise ParseError(f"expected the answer as text, got {type(text).__name__}")
    if len(text) > MAX_TEXT:
        raise ParseError(f"the answer is {len(text)} characters long; at most {MAX_TEXT} are read")
    wanted = list(range(len(agents))) if agent is None else [agent_index(agents, agent, noun)]
    found: dict[int, int] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not _NAME.match(line):
            continue
        m = _LINE.match(line)
        if not m:
            raise ParseError(f"line {lineno} {_quote(line)} is not of the form 'NAME <{noun}> ACTION <action>'")
        i = agent_index(agents, m.group(1), noun)
        if i in found:
            raise ParseError(f"{agents[i]} has more than one ACTION line (line {lineno} {_quote(line)})")
        if i not in wanted:
            raise ParseError(f"expected only {agents[wanted[0]]}'s action, got one for {agents[i]}")
        found[i] = parse_action(i, m.group(2))
    if not found:
        raise ParseError(f"no line of the form 'NAME <{noun}> ACTION <action>', e.g. "
                         f"'NAME {agents[0]} ACTION {example}'")
    missing = [agents[i] for i in wanted if i not in found]
    if missing:
        raise ParseError(f"no action for {', '.join(missing)}")
    if agent is not None:
        return found[wanted[0]]
    return np.array([found[i] for i in wanted], np.int32)


def _quote(line: str, limit: int = 80) -> str:
    line = line.strip()
    return repr(line if len(line) <= limit else line[:limit] + "...")

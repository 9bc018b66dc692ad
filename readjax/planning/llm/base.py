"""The one LLM interface every planner uses: chat messages in, text out, with token counts.

A backend implements ``complete(messages, output=None, context=None) -> Completion``.
`output` optionally constrains the answer to the task's action syntax (a GBNF grammar for
llama.cpp, a regex for servers with guided decoding); `context` carries the simulator state for
the simulated `noisy-oracle` only; real models see nothing but the messages.

A backend never raises for a failed query: it returns a Completion with `error` set, so a sweep
records the failure and goes on.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Protocol, Sequence

from readjax.errors import UserError

Message = dict   # {"role": "system" | "user" | "assistant", "content": str}


@dataclasses.dataclass
class Completion:
    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cached: bool = False
    error: str | None = None        # set when the query failed after its retries
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclasses.dataclass(frozen=True)
class OutputFormat:
    """The legal shape of an answer: optional free-text lines, an optional PROCEED/EXECUTE line,
    then one ``NAME <agent> ACTION <action>`` line per agent (the syntax `env.parse` reads)."""
    agents: tuple[str, ...]
    actions: tuple[str, ...]
    lead: tuple[str, ...] = ()             # prefixes of free-text lines before the actions, e.g. ("Thought:",)
    decision: bool = False                 # a PROCEED or EXECUTE line before the actions (RoCo's dialog)
    max_free_chars: int = 200

    def gbnf(self) -> str:
        """A llama.cpp grammar that only accepts answers of this shape."""
        rules = [f'root ::= {" ".join([f"lead{i}" for i in range(len(self.lead))] + (["decision"] if self.decision else []) + [f"agent{i}" for i in range(len(self.agents))])}']
        for i, prefix in enumerate(self.lead):
            rules.append(f'lead{i} ::= {_gbnf_str(prefix + " ")} free "\\n"')
        if self.lead:
            rules.append(f'free ::= [^\\n]{{1,{self.max_free_chars}}}')
        if self.decision:
            rules.append('decision ::= ("PROCEED" | "EXECUTE") "\\n"')
        acts = " | ".join(_gbnf_str(a) for a in self.actions)
        rules.append(f"action ::= {acts}")
        for i, a in enumerate(self.agents):
            rules.append(f'agent{i} ::= {_gbnf_str(f"NAME {a} ACTION ")} action "\\n"')
        return "\n".join(rules) + "\n"

    def regex(self) -> str:
        """The same shape as a regular expression (vLLM's guided_regex, structured outputs)."""
        parts = [re.escape(p + " ") + f"[^\\n]{{1,{self.max_free_chars}}}\\n" for p in self.lead]
        if self.decision:
            parts.append("(PROCEED|EXECUTE)\\n")
        acts = "(" + "|".join(re.escape(a) for a in self.actions) + ")"
        parts += [re.escape(f"NAME {a} ACTION ") + acts + "\\n" for a in self.agents]
        return "".join(parts)


def _gbnf_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


@dataclasses.dataclass(frozen=True)
class QueryContext:
    """Where a query comes from. `sample_key` (seed, step, query number within the step, agent)
    keys the cache and seeds sampling, so a rerun replays the same answers and different seeds
    sample differently; `env` and `state` are read by the simulated noisy-oracle only."""
    seed: int = 0
    step: int = 0
    query: int = 0
    agent: int | None = None        # None: a joint plan
    env: Any = None
    state: Any = None

    @property
    def sample_key(self) -> tuple:
        return (self.seed, self.step, self.query, self.agent)

    def sampling_seed(self) -> int:
        import zlib
        return zlib.crc32(repr(self.sample_key).encode()) & 0x7FFFFFFF


class Backend(Protocol):
    name: str      # the spec it was made from, e.g. "openai:gpt-4o" (never a key)
    simulated: bool

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion: ...


class LLMSpecError(UserError, ValueError):
    """A --llm spec that names no backend, or a backend that cannot start (with what to do)."""

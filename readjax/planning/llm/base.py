"""The one LLM interface every planner uses: chat messages in, text out, with token counts.

A backend implements ``complete(messages, output=None, context=None) -> Completion``.
`output` optionally constrains the answer to the task's action syntax (a GBNF grammar for
llama.cpp, a regex for servers with guided decoding); `context` carries the simulator state for
the simulated `noisy-oracle` only; real models see nothing but the messages.

A backend never raises for a failed query: it returns a Completion with `error` set, so a sweep
records the failure and goes on. An answer longer than the backend's `max_response_chars` is cut
to that length and flagged (`truncated`, `original_chars`): what is stored stays small.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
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
    truncated: bool = False         # the answer was longer than the backend's max_response_chars and was cut
    original_chars: int | None = None   # its length before the cut (None when not truncated)
    # The prompt did not fit the model's context window: the prompt's fault, not the server's (it
    # fails again on every retry), so it is no `error`: the planner treats it as a failed attempt.
    context_overflow: bool = False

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
    """A backend that holds a secret (openai) also has ``scrub(text) -> text`` (scrub.Scrubber); it
    applies it to everything it returns, and the cache applies it again to what it stores."""
    name: str      # the spec it was made from, e.g. "openai:gpt-4o" (never a key)
    simulated: bool

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion: ...

# A backend that knows its model's context window also has ``context_tokens`` (the prompt tokens
# that fit next to its ``max_tokens`` answer) and ``count_tokens(messages) -> int`` (the model's own
# tokenizer, chat template included); the planner then fits every prompt to it (planner.fit_prompt).

# What an OpenAI-compatible server (OpenAI, vLLM, llama.cpp) or llama-cpp-python says when a
# prompt exceeds the context window.
CONTEXT_OVERFLOW = re.compile(r"context[ _]length|context window|maximum context|too many tokens|"
                              r"prompt is too long|exceeds? (the )?(model'?s? )?(context|maximum)", re.I)


class LLMSpecError(UserError, ValueError):
    """A --llm spec that names no backend, or a backend that cannot start (with what to do)."""


# A stored answer is cut at this many characters. A plan is a few lines (a free-text line of at
# most 200 characters per lead, a PROCEED/EXECUTE line, ~40 characters per agent), and an
# unconstrained answer of max_tokens=256 tokens is about 1,000 characters: 16,000 keeps every
# real answer whole (also at max_tokens of a few thousand) and bounds a runaway server at 16 kB a
# query instead of megabytes.
DEFAULT_MAX_RESPONSE_CHARS = 16_000
MIN_RESPONSE_CHARS = 1_000      # below this even a legal plan could be cut
MAX_TOKENS = 32_768             # the largest --max-tokens (RoCo asks for 1,000; the default is each backend's)


def cap_text(text: str, limit: int) -> tuple[str, bool, int | None]:
    """(text cut to `limit` characters, whether it was cut, its length before the cut or None)."""
    if len(text) <= limit:
        return text, False, None
    return text[:limit], True, len(text)


def _num(x) -> str:
    return f"{x:,}" if isinstance(x, numbers.Integral) else f"{x:g}"


def check_number(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, integer: bool = False, none_ok: bool = False, hint: str = "") -> None:
    """Raise an LLMSpecError naming `owner`'s field `name` and its range when `value` is not a finite
    number (an integer with `integer`) in [lo, hi] (lo excluded with `lo_open`)."""
    if value is None and none_ok:
        return
    if lo is not None and hi is not None:
        rng = f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}]"
    elif lo is not None:
        rng = f"{'>' if lo_open else '>='} {_num(lo)}"
    else:
        rng = f"<= {_num(hi)}"
    what = f"{owner} {name} must be {'an integer' if integer else 'a number'} {rng}{hint}"
    wanted = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, wanted):
        raise LLMSpecError(f"{what}, got {value!r}")
    if not math.isfinite(value):
        raise LLMSpecError(f"{what}, got {value}")
    if (lo is not None and (value < lo or (lo_open and value == lo))) or (hi is not None and value > hi):
        raise LLMSpecError(f"{what}, got {_num(value)}")

"""`openai:MODEL`: the `openai` package's chat-completions client against any OpenAI-compatible
server: OpenAI itself, vLLM, llama.cpp's server, Ollama (`base_url`).

The API key is read from the environment variable `api_key_env` (default OPENAI_API_KEY; local
servers get a placeholder) and is never logged or written: `name` is the spec without it.
Rate limits (429), server faults (5xx), timeouts, connection errors and malformed responses are
retried with exponential backoff; after the last retry the query returns a Completion with
`error` set. Other client errors (400, 401, 404) fail at once, also as a recorded error.
"""

from __future__ import annotations

import dataclasses
import os
import random
import time
from typing import Sequence

from readjax.planning.llm.base import Completion, LLMSpecError, Message, OutputFormat, QueryContext

CONSTRAIN_MODES = ("none", "vllm", "llama-cpp")


@dataclasses.dataclass(frozen=True)
class OpenAIConfig:
    model: str
    base_url: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    temperature: float = 0.0
    max_tokens: int = 256
    timeout: float = 60.0           # seconds per request
    retries: int = 4                # after the first try
    backoff: float = 1.0            # seconds before the first retry, doubled each time (with jitter)
    constrain: str = "none"         # how to pass the action syntax: vLLM guided_regex, llama.cpp grammar

    def __post_init__(self):
        if self.constrain not in CONSTRAIN_MODES:
            raise LLMSpecError(f"constrain must be one of {', '.join(CONSTRAIN_MODES)}, got {self.constrain!r}")


class OpenAIBackend:
    simulated = False

    def __init__(self, cfg: OpenAIConfig):
        try:
            import openai
        except ImportError as e:
            raise LLMSpecError("the openai backend needs the openai package: pip install 'readjax[llm]'") from e
        self._openai = openai
        self.cfg = cfg
        self.name = f"openai:{cfg.model}"
        key = os.environ.get(cfg.api_key_env)
        if not key:
            if cfg.base_url is None:
                raise LLMSpecError(f"openai:{cfg.model} talks to api.openai.com and needs a key in ${cfg.api_key_env}; "
                                   f"for a local server pass --base-url http://127.0.0.1:PORT/v1")
            key = "not-needed"      # local servers accept any key
        self._secret = key
        self._client = openai.OpenAI(api_key=key, base_url=cfg.base_url, timeout=cfg.timeout, max_retries=0)

    def _extra(self, output: OutputFormat | None) -> dict:
        if output is None or self.cfg.constrain == "none":
            return {}
        if self.cfg.constrain == "vllm":
            return {"guided_regex": output.regex()}
        return {"grammar": output.gbnf()}

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion:
        o = self._openai
        delay, t0, last = self.cfg.backoff, time.perf_counter(), "no attempt"
        for attempt in range(self.cfg.retries + 1):
            try:
                r = self._client.chat.completions.create(
                    model=self.cfg.model, messages=list(messages), temperature=self.cfg.temperature,
                    max_tokens=self.cfg.max_tokens, seed=context.sampling_seed() if context else None,
                    extra_body=self._extra(output) or None)
                text = r.choices[0].message.content
                if not isinstance(text, str):
                    raise ValueError(f"the response holds no text ({type(text).__name__})")
                usage = r.usage
                return Completion(text, getattr(usage, "prompt_tokens", 0) or 0,
                                  getattr(usage, "completion_tokens", 0) or 0, seconds=time.perf_counter() - t0)
            except o.APIStatusError as e:
                last = f"HTTP {e.status_code}: {_short(e.message)}"
                if e.status_code != 429 and e.status_code < 500:
                    break       # a client error does not heal by retrying
            except (o.APIConnectionError, o.APITimeoutError) as e:
                last = f"{type(e).__name__}: {_short(str(e))}"
            except Exception as e:        # malformed JSON, missing fields
                last = f"malformed response: {type(e).__name__}: {_short(str(e))}"
            if attempt < self.cfg.retries:
                time.sleep(delay * (1 + 0.25 * random.random()))
                delay *= 2
        return Completion("", error=last.replace(self._secret, "***"), seconds=time.perf_counter() - t0)


def _short(s: str, n: int = 200) -> str:
    s = " ".join(str(s).split())
    return s if len(s) <= n else s[:n] + "..."

"""`openai:MODEL`: the `openai` package's chat-completions client against any OpenAI-compatible
server: OpenAI itself, vLLM, llama.cpp's server, Ollama (`base_url`).

Key. Read from the environment variable `api_key_env` (default OPENAI_API_KEY; local servers
get a placeholder). `name` is the spec without it. Everything the backend returns passes
through one `Scrubber` of that key (scrub.py): the answer text, every error message, and so
everything the cache and episodes.jsonl store. The placeholder is no secret and is not scrubbed.

Deadline. `timeout` bounds one attempt as a whole: connecting, sending, waiting, and reading
the whole body. The http client's own timeout is per read (a server that sends one byte every
second never trips it), so each attempt runs in a worker thread that is abandoned at the
deadline; the attempt then counts as a timeout. The abandoned thread stops reading at its next
chunk (or by the per-read timeout). With retries, every attempt gets the full `timeout`: a query
takes at most (retries + 1) * timeout plus the backoff sleeps.

Faults. Rate limits (429), server faults (5xx), timeouts, connection errors and malformed
responses are retried with exponential backoff; after the last retry the query returns a
Completion with `error` set. Other client errors (400, 401, 404) fail at once, also as a recorded
error, except a 400 that says the prompt exceeds the context window: that is the prompt's fault
(`Completion.context_overflow`, which the planner treats as a failed attempt, not a server fault). A body larger than `max(8 MiB, 16 * max_response_chars)` bytes is a malformed response.

Size. An answer longer than `max_response_chars` is cut to that length and flagged
(`Completion.truncated`, `.original_chars`).
"""

from __future__ import annotations

import dataclasses
import os
import random
import sys
import threading
import time
from typing import Sequence

from readjax.planning.llm.base import (CONTEXT_OVERFLOW, DEFAULT_MAX_RESPONSE_CHARS, MAX_TOKENS, MIN_RESPONSE_CHARS, Completion, LLMSpecError,
                                       Message, OutputFormat, QueryContext, cap_text, check_number)
from readjax.planning.llm.scrub import NO_SECRET, Scrubber

CONSTRAIN_MODES = ("none", "vllm", "llama-cpp")
MAX_RETRIES = 20
PLACEHOLDER_KEY = "not-needed"      # sent to local servers when no key is set; not a secret


@dataclasses.dataclass(frozen=True)
class OpenAIConfig:
    model: str
    base_url: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    temperature: float = 0.0
    max_tokens: int = 256           # --max-tokens, in [1, 32768] (RoCo uses 1000)
    top_p: float | None = None      # --top-p, in (0, 1]; None: not sent (the server's default)
    timeout: float = 60.0           # seconds for one attempt, start to last byte (a deadline, not per read)
    retries: int = 4                # after the first try
    backoff: float = 1.0            # seconds before the first retry, doubled each time (with jitter)
    constrain: str = "none"         # how to pass the action syntax: vLLM guided_regex, llama.cpp grammar
    max_response_chars: int = DEFAULT_MAX_RESPONSE_CHARS   # longer answers are cut and flagged

    def __post_init__(self):
        if self.constrain not in CONSTRAIN_MODES:
            raise LLMSpecError(f"constrain must be one of {', '.join(CONSTRAIN_MODES)}, got {self.constrain!r}")
        check_number("openai", "temperature", self.temperature, 0.0, 2.0, hint=" (--temperature)")
        check_number("openai", "max_tokens", self.max_tokens, 1, MAX_TOKENS, integer=True, hint=" (--max-tokens)")
        check_number("openai", "top_p", self.top_p, 0.0, 1.0, lo_open=True, none_ok=True, hint=" (--top-p)")
        check_number("openai", "timeout", self.timeout, 0.0, lo_open=True,
                     hint=" seconds (the deadline of one attempt; --llm-timeout)")
        check_number("openai", "retries", self.retries, 0, MAX_RETRIES, integer=True, hint=" (--llm-retries)")
        check_number("openai", "backoff", self.backoff, 0.0, 600.0, hint=" seconds")
        check_number("openai", "max_response_chars", self.max_response_chars, MIN_RESPONSE_CHARS, integer=True)

    @property
    def max_body_bytes(self) -> int:
        """The largest response body read (JSON escapes take up to 6 bytes a character)."""
        return max(8 << 20, 16 * self.max_response_chars)


class ResponseTooLarge(Exception):
    pass


class _Deadline(Exception):
    pass


_attempt = threading.local()     # the deadline of the attempt running in this (worker) thread
_GUARDS: dict = {}               # http library module -> its guarded byte-stream class


def _guarded_stream_class(lib):
    """A byte stream of `lib` (httpx or httpx2, whichever the openai package uses) that stops reading
    at the attempt's deadline and past the body limit."""
    cls = _GUARDS.get(lib)
    if cls is None:
        class Guarded(lib.SyncByteStream):
            def __init__(self, inner, request, deadline, limit):
                self._inner, self._request, self._deadline, self._limit = inner, request, deadline, limit

            def __iter__(self):
                n = 0
                for chunk in self._inner:
                    n += len(chunk)
                    if n > self._limit:
                        raise ResponseTooLarge(f"the response body passed {self._limit:,} bytes")
                    if self._deadline is not None and time.monotonic() > self._deadline:
                        raise lib.ReadTimeout("the attempt's deadline passed while reading the body",
                                              request=self._request)
                    yield chunk

            def close(self):
                self._inner.close()

        cls = _GUARDS[lib] = Guarded
    return cls


class OpenAIBackend:
    simulated = False

    def __init__(self, cfg: OpenAIConfig):
        try:
            import openai
        except ImportError as e:
            raise LLMSpecError("the openai backend needs the openai package: pip install 'readjax[llm]'") from e
        self._openai = openai
        self.cfg = cfg
        key = os.environ.get(cfg.api_key_env)
        if not key:
            if cfg.base_url is None:
                raise LLMSpecError(f"openai:{cfg.model} talks to api.openai.com and needs a key in ${cfg.api_key_env}; "
                                   f"for a local server pass --base-url http://127.0.0.1:PORT/v1")
            key, self.scrub = PLACEHOLDER_KEY, NO_SECRET      # local servers accept any key
        else:
            self.scrub = Scrubber(key)
        self.name = self.scrub(f"openai:{cfg.model}")
        http = openai.DefaultHttpxClient(timeout=cfg.timeout, event_hooks={"response": [self._guard_body]})
        self._client = openai.OpenAI(api_key=key, base_url=cfg.base_url, timeout=cfg.timeout, max_retries=0,
                                     http_client=http)
        self._client.chat.completions       # loaded lazily: here, not inside the first attempt's deadline

    def _guard_body(self, response) -> None:
        """httpx response hook (runs in the worker thread, before the body is read)."""
        lib = sys.modules.get(type(response).__module__.partition(".")[0])
        if lib is None or not hasattr(lib, "SyncByteStream") or not isinstance(response.stream, lib.SyncByteStream):
            return      # an http library this does not know: the worker-thread deadline still holds
        response.stream = _guarded_stream_class(lib)(response.stream, response.request,
                                                     getattr(_attempt, "deadline", None), self.cfg.max_body_bytes)

    def _extra(self, output: OutputFormat | None) -> dict:
        if output is None or self.cfg.constrain == "none":
            return {}
        if self.cfg.constrain == "vllm":
            return {"guided_regex": output.regex()}
        return {"grammar": output.gbnf()}

    def _request(self, messages, output, context):
        """One attempt, abandoned at its deadline (raises _Deadline)."""
        timeout = self.cfg.timeout
        deadline = time.monotonic() + timeout
        box: dict = {}
        done = threading.Event()
        kwargs = dict(model=self.cfg.model, messages=list(messages), temperature=self.cfg.temperature,
                      max_tokens=self.cfg.max_tokens, seed=context.sampling_seed() if context else None,
                      extra_body=self._extra(output) or None)
        if self.cfg.top_p is not None:      # unset: not in the request, the server's default applies
            kwargs["top_p"] = self.cfg.top_p

        def work():
            _attempt.deadline = deadline
            try:
                box["response"] = self._client.chat.completions.create(**kwargs)
            except BaseException as e:       # handed to the caller (or dropped if it gave up)
                box["error"] = e
            finally:
                done.set()

        threading.Thread(target=work, name="readjax-llm-request", daemon=True).start()
        if not done.wait(timeout):
            raise _Deadline()
        if "error" in box:
            raise box["error"]
        return box["response"]

    def complete(self, messages: Sequence[Message], output: OutputFormat | None = None,
                 context: QueryContext | None = None) -> Completion:
        o, cfg = self._openai, self.cfg
        delay, t0, last = cfg.backoff, time.perf_counter(), "no attempt"
        timed_out = (f"Timeout: no complete answer within {cfg.timeout:g} s "
                     f"(the deadline of one attempt, --llm-timeout)")
        for attempt in range(cfg.retries + 1):
            try:
                r = self._request(messages, output, context)
                text = r.choices[0].message.content
                if not isinstance(text, str):
                    raise ValueError(f"the response holds no text ({type(text).__name__})")
                text, truncated, original = cap_text(text, cfg.max_response_chars)
                usage = r.usage
                return Completion(self.scrub(text), getattr(usage, "prompt_tokens", 0) or 0,
                                  getattr(usage, "completion_tokens", 0) or 0, seconds=time.perf_counter() - t0,
                                  truncated=truncated, original_chars=original)
            except _Deadline:
                last = timed_out
            except o.APIStatusError as e:
                last = f"HTTP {e.status_code}: {self._short(e.message)}"
                if e.status_code == 400 and CONTEXT_OVERFLOW.search(str(e.message)):
                    return Completion("", context_overflow=True, seconds=time.perf_counter() - t0)
                if e.status_code != 429 and e.status_code < 500:
                    break       # a client error does not heal by retrying
            except o.APITimeoutError:
                last = timed_out
            except (o.APIConnectionError, ResponseTooLarge) as e:
                if isinstance(e, ResponseTooLarge) or isinstance(e.__cause__, ResponseTooLarge):
                    last = f"malformed response: {e if isinstance(e, ResponseTooLarge) else e.__cause__}"
                else:
                    last = f"{type(e).__name__}: {self._short(str(e))}"
            except Exception as e:        # malformed JSON, missing fields
                last = f"malformed response: {type(e).__name__}: {self._short(str(e))}"
            if attempt < cfg.retries:
                time.sleep(delay * (1 + 0.25 * random.random()))
                delay *= 2
        return Completion("", error=self.scrub(last), seconds=time.perf_counter() - t0)

    def _short(self, s: str, n: int = 200) -> str:
        """One line of at most n characters, scrubbed before it is cut (so no cut hides a piece of the key
        from the scrubber)."""
        s = self.scrub(" ".join(str(s)[:20 * n].split()))
        return s if len(s) <= n else s[:n] + "..."

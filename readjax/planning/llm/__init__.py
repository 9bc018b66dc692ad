"""LLM backends behind one interface (`base.Backend`), made from a spec string:

  openai:MODEL              any OpenAI-compatible server (--base-url; key from $OPENAI_API_KEY)
  smollm2[:FILE.gguf][:threads=N]
                            the embedded SmolLM2-135M-Instruct via llama-cpp-python (offline default;
                            threads: llama.cpp's, default every core)
  noisy-oracle[:eps=0.3]    a simulated LLM (expert + plausible mistakes); results say "simulated"
"""

from __future__ import annotations

from pathlib import Path

from readjax.planning.llm.base import Backend, Completion, LLMSpecError, OutputFormat, QueryContext  # noqa: F401
from readjax.planning.llm.cache import CachedBackend, prepare_cache

SPECS = ("openai:MODEL", "smollm2[:FILE.gguf][:threads=N]", "noisy-oracle[:eps=E]")
SPEC_HELP = " | ".join(SPECS) + " (SIMULATED)"    # --llm's help text


def make(spec: str, base_url: str | None = None, api_key_env: str = "OPENAI_API_KEY", constrain: str = "none",
         temperature: float | None = None, timeout: float = 60.0, retries: int = 4,
         cache: str | Path | None = None, max_response_chars: int | None = None,
         max_tokens: int | None = None, top_p: float | None = None) -> Backend:
    """A backend for `spec`; with `cache`, its answers are kept in that SQLite file (not for the
    simulated oracle, whose answers cost nothing). `timeout` is the deadline of one attempt (seconds,
    > 0), `retries` in [0, 20]; answers longer than `max_response_chars` (default 16,000) are cut and
    flagged. `temperature`, `max_tokens` (in [1, 32768]) and `top_p` (in (0, 1]) default to the
    backend's (None); top_p unset is not sent at all. The backend's `settings` are the sampling values
    it uses ({"temperature", "max_tokens", "top_p"}; top_p None: the server's / llama.cpp's default;
    all None for the simulated oracle, which samples no text, and names its token counter:
    readjax.planning.llm.tokenizer). Out-of-range values and an unusable
    cache file are an LLMSpecError (a UserError)."""
    kind, _, arg = spec.partition(":")
    given = {"temperature": temperature, "max_response_chars": max_response_chars, "max_tokens": max_tokens,
             "top_p": top_p}
    overrides = {k: v for k, v in given.items() if v is not None}
    if kind == "openai":
        from readjax.planning.llm.openai_client import OpenAIBackend, OpenAIConfig
        if not arg:
            raise LLMSpecError("openai needs a model name: --llm openai:MODEL, e.g. openai:gpt-4o-mini")
        cfg = OpenAIConfig(model=arg, base_url=base_url, api_key_env=api_key_env, constrain=constrain,
                           timeout=timeout, retries=retries, **overrides)
        params = {"temperature": cfg.temperature, "max_tokens": cfg.max_tokens, "base_url": base_url,
                  "constrain": cfg.constrain, "max_response_chars": cfg.max_response_chars}
        backend_class = OpenAIBackend
    elif kind == "smollm2":
        from readjax.planning.llm.smollm2 import SmolLM2Backend, SmolLM2Config
        cfg = SmolLM2Config(**_smollm2_options(arg), **overrides)
        params = {"temperature": cfg.temperature, "max_tokens": cfg.max_tokens,
                  "max_response_chars": cfg.max_response_chars}
        backend_class = SmolLM2Backend
    elif kind == "noisy-oracle":
        from readjax.planning.llm.noisy_oracle import NoisyOracle, NoisyOracleConfig
        eps = 0.3
        if arg:
            key, _, value = arg.partition("=")
            if key != "eps" or not value:
                raise LLMSpecError(f"noisy-oracle takes eps=E, e.g. noisy-oracle:eps=0.3; got {arg!r}")
            try:
                eps = float(value)
            except ValueError:
                raise LLMSpecError(f"noisy-oracle eps must be a number, got {value!r}") from None
        oracle = NoisyOracle(NoisyOracleConfig(eps=eps))
        from readjax.planning.llm import tokenizer
        oracle.settings = {"temperature": None, "max_tokens": None, "top_p": None, "token_counter": tokenizer.name()}
        return oracle
    else:
        raise LLMSpecError(f"unknown LLM spec {spec!r}; use one of: {', '.join(SPECS)}")
    if cfg.top_p is not None:     # only when set: the keys of caches written before top_p stay the same
        params["top_p"] = cfg.top_p
    if cache:
        prepare_cache(cache)      # an unusable file fails here, before a model is loaded
    backend = backend_class(cfg)
    backend.settings = {"temperature": cfg.temperature, "max_tokens": cfg.max_tokens, "top_p": cfg.top_p}
    return CachedBackend(backend, cache, params) if cache else backend


def _smollm2_options(arg: str) -> dict:
    """smollm2's spec after the colon: a .gguf file and/or threads=N, joined by ':' (either order)."""
    options = {}
    for item in (arg.split(":") if arg else ()):
        key, eq, value = item.partition("=")
        if not eq:
            if "model_path" in options:
                raise LLMSpecError(f"smollm2 takes one model file; got {arg!r}")
            options["model_path"] = item
        elif key == "threads" and value.isdigit():
            options["threads"] = int(value)
        else:
            raise LLMSpecError(f"smollm2 takes FILE.gguf and threads=N (a whole number), e.g. smollm2:threads=2; "
                               f"got {item!r}")
    return options

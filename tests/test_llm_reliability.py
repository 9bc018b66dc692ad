"""The openai backend against servers that leak the key, answer too much, trickle, and
configs or cache files that are wrong. One test per finding; each failed on the code before the
fix (noted in its docstring)."""

import dataclasses
import json
import sqlite3
import time

import pytest

from experiments import evaluate
from readjax import config
from readjax.errors import UserError
from readjax.planning import evaluation
from readjax.planning.llm import LLMSpecError, make
from readjax.planning.llm.base import DEFAULT_MAX_RESPONSE_CHARS, QueryContext
from readjax.planning.llm.cache import CachedBackend
from readjax.planning.llm.noisy_oracle import NoisyOracleConfig
from readjax.planning.llm.openai_client import OpenAIBackend, OpenAIConfig
from readjax.planning.llm.scrub import MIN_FRAGMENT, Scrubber
from readjax.planning.llm.smollm2 import SmolLM2Config
from llm_servers import BIG_CHARS, MESSAGES, OK_TEXT, SECRET, openai_backend

def _backend(url, **kw):
    return openai_backend(url, **{**dict(retries=0, backoff=0.0, timeout=2.0), **kw})


def _fragments(secret=SECRET, n=MIN_FRAGMENT):
    return [secret[i:i + n] for i in range(len(secret) - n + 1)]


def _leaks(data: bytes | str) -> list[str]:
    text = data.decode(errors="ignore") if isinstance(data, bytes) else data
    return [f for f in _fragments() if f in text]


def _files(root) -> bytes:
    """Every byte under root (the SQLite file, its -wal and -shm, episodes.jsonl, ...)."""
    return b"".join(p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file())


# ------------------------------------------------------------------ secrets
def test_a_key_echoed_inside_a_completion_is_neither_returned_nor_cached(faults, key, tmp_path):
    """Before: the key was scrubbed from error text only; an answer holding it was returned and cached."""
    backend = _backend(faults.base_url("echo"))
    cached = CachedBackend(backend, tmp_path / "c.sqlite", {"p": 1})
    first = cached.complete(MESSAGES, context=QueryContext(seed=1))
    again = cached.complete(MESSAGES, context=QueryContext(seed=1))
    assert first.ok and not first.cached and again.cached
    for c in (first, again):
        assert c.text.startswith(OK_TEXT) and "***" in c.text       # the plan is kept, the key masked
        assert not _leaks(c.text), c.text
    assert SECRET in faults.headers_seen[-1]                          # the key did go out
    assert not _leaks(_files(tmp_path)) and SECRET not in backend.name


def test_a_500_body_with_most_of_the_key_is_not_stored(faults, key, tmp_path):
    """Before: only the exact key was replaced; a body quoting SECRET[:-2] kept that prefix in the error,
    and so in episodes.jsonl (the planner feeds the error back into the next prompt too)."""
    c = _backend(faults.base_url("500-partial")).complete(MESSAGES)
    assert not c.ok and c.error.startswith("HTTP 500") and "***" in c.error
    assert SECRET[:-2] not in c.error and not _leaks(c.error), c.error
    cfg = evaluation.EvaluateConfig(task=("overcooked/cramped_room",), method=("central",), llm="openai:m",
                                    base_url=faults.base_url("500-partial"), api_key_env="READJAX_TEST_KEY", seeds=1,
                                    max_replans=0, llm_retries=0, out=str(tmp_path), progress=False)
    evaluation.run(cfg)
    stored = _files(tmp_path)
    assert b"invalid key" in stored and b"***" in stored         # the failure is recorded, masked
    assert not _leaks(stored)


def test_the_scrubber_masks_pieces_of_real_keys_and_leaves_placeholders_and_words(faults, monkeypatch):
    scrub = Scrubber(SECRET)
    assert scrub(f"a {SECRET} b") == "a *** b"
    assert scrub(f"x{SECRET[3:11]}y {SECRET[-7:]}") == f"x***y {SECRET[-7:]}"   # 8 chars masked, 7 kept
    assert scrub(SECRET[:10] + SECRET[5:20]) == "***"                             # overlapping pieces: one run
    assert scrub(OK_TEXT) == OK_TEXT and scrub("") == "" and scrub(None) is None
    assert Scrubber("EMPTY")("EMPTY key, EMPTYING bins") == "*** key, EMPTYING bins"   # short: whole words only
    assert Scrubber("ab")("ab cab") == "ab cab" and not Scrubber("ab") and not Scrubber(None)
    # No key in the environment: the backend's own placeholder is no secret, nothing is masked.
    monkeypatch.delenv("READJAX_TEST_KEY", raising=False)
    backend = _backend(faults.base_url("echo"))
    c = backend.complete(MESSAGES)
    assert c.ok and "key=not-needed" in c.text and "***" not in c.text


# ------------------------------------------------------------------ size
def test_a_1mb_answer_is_capped_and_flagged(faults, key, tmp_path):
    """Before: the whole 1 MB answer was returned and stored (Completion had no `truncated`)."""
    path = tmp_path / "c.sqlite"
    llm = make("openai:m", base_url=faults.base_url("big"), api_key_env="READJAX_TEST_KEY", retries=0, cache=path)
    c = llm.complete(MESSAGES, context=QueryContext(seed=0))
    assert c.ok and c.truncated and c.original_chars == BIG_CHARS
    assert len(c.text) == DEFAULT_MAX_RESPONSE_CHARS and c.text.startswith(OK_TEXT)
    again = llm.complete(MESSAGES, context=QueryContext(seed=0))
    assert again.cached and again.truncated and again.original_chars == BIG_CHARS and again.text == c.text
    assert len(_files(tmp_path)) < 200_000          # the cache holds 16 kB of answer, not 1 MB
    # The cap is part of the cache key: another cap asks again.
    other = make("openai:m", base_url=faults.base_url("big"), api_key_env="READJAX_TEST_KEY", retries=0,
                 cache=path, max_response_chars=2_000)
    d = other.complete(MESSAGES, context=QueryContext(seed=0))
    assert not d.cached and d.truncated and len(d.text) == 2_000
    ok = _backend(faults.base_url("ok")).complete(MESSAGES)
    assert ok.ok and not ok.truncated and ok.original_chars is None and ok.text == OK_TEXT
    huge = _backend(faults.base_url("huge")).complete(MESSAGES)     # a body past 8 MiB is not even read whole
    assert not huge.ok and huge.error == "malformed response: the response body passed 8,388,608 bytes"


# ------------------------------------------------------------------ deadline
@pytest.mark.parametrize("mode", ["trickle", "trickle-headers"])
def test_a_trickling_server_is_cut_at_the_deadline(faults, key, mode):
    """Before: the timeout was per read; a byte every 0.5 s never tripped it and the query took 8 s
    (and then succeeded)."""
    timeout, before, cut_before = 1.0, faults.hits.get(mode, 0), faults.cut.get(mode, 0)
    backend = _backend(faults.base_url(mode), timeout=timeout, retries=1)
    t0 = time.perf_counter()
    c = backend.complete(MESSAGES)
    elapsed = time.perf_counter() - t0
    assert faults.hits[mode] - before == 2                  # the deadline is per attempt: two attempts
    assert 2 * timeout - 0.05 <= elapsed < 2 * timeout + 0.6, elapsed
    assert not c.ok and c.text == "" and c.error.startswith("Timeout: no complete answer within 1 s"), c.error
    if mode == "trickle":   # the abandoned attempts stop reading at their next byte: the server sees them hang up
        t0 = time.perf_counter()
        while faults.cut.get(mode, 0) - cut_before < 2 and time.perf_counter() - t0 < 3:
            time.sleep(0.05)
        assert faults.cut.get(mode, 0) - cut_before == 2


# ------------------------------------------------------------------ config values
BAD = [
    (OpenAIConfig, "timeout", 0), (OpenAIConfig, "timeout", -1), (OpenAIConfig, "timeout", float("nan")),
    (OpenAIConfig, "timeout", float("inf")), (OpenAIConfig, "retries", -1), (OpenAIConfig, "retries", 21),
    (OpenAIConfig, "retries", 1.5), (OpenAIConfig, "retries", True), (OpenAIConfig, "temperature", -0.1),
    (OpenAIConfig, "temperature", 2.5), (OpenAIConfig, "max_tokens", 0), (OpenAIConfig, "backoff", -1),
    (OpenAIConfig, "max_response_chars", 10), (OpenAIConfig, "timeout", "60"),
    (OpenAIConfig, "max_tokens", 32769), (OpenAIConfig, "max_tokens", 1.5), (OpenAIConfig, "top_p", 0.0),
    (OpenAIConfig, "top_p", 1.01), (OpenAIConfig, "top_p", float("nan")), (OpenAIConfig, "top_p", "0.1"),
    (SmolLM2Config, "temperature", 3.0), (SmolLM2Config, "max_tokens", 0), (SmolLM2Config, "n_ctx", 0),
    (SmolLM2Config, "max_tokens", 40_000), (SmolLM2Config, "top_p", 0.0), (SmolLM2Config, "top_p", 2.0),
    (SmolLM2Config, "threads", 0), (SmolLM2Config, "max_response_chars", 0),
    (NoisyOracleConfig, "eps", float("nan")), (NoisyOracleConfig, "eps", "0.3"), (NoisyOracleConfig, "eps", -0.5),
]


@pytest.mark.parametrize("cls,field,value", BAD, ids=[f"{c.__name__}.{f}={v!r}" for c, f, v in BAD])
def test_bad_config_values_raise_llm_spec_error_naming_the_field(cls, field, value):
    """Before: OpenAIConfig and SmolLM2Config took any number (timeout 0, retries -1: every query failed)."""
    kwargs = {"model": "m"} if cls is OpenAIConfig else {}
    with pytest.raises(LLMSpecError, match=rf"\b{field} must be"):
        cls(**kwargs, **{field: value})


def test_bad_timeout_and_retries_through_make(key):
    for kwargs, field in [({"timeout": 0}, "timeout must be a number > 0"), ({"retries": -1}, r"retries .* in \[0, 20\]")]:
        with pytest.raises(LLMSpecError, match=field):
            make("openai:m", base_url="http://127.0.0.1:9/v1", api_key_env="READJAX_TEST_KEY", **kwargs)


# ------------------------------------------------------------------ cache file
@pytest.mark.parametrize("kind", ["garbage", "directory", "other-table"])
def test_an_unusable_cache_file_is_a_clear_error_when_the_backend_is_made(faults, key, tmp_path, kind, capsys):
    """Before: sqlite3.DatabaseError ("file is not a database") as a traceback."""
    path = tmp_path / "llm_cache.sqlite"
    if kind == "garbage":
        path.write_bytes(b"this is not a database\n" * 200)
    elif kind == "directory":
        path.mkdir()
    else:
        with sqlite3.connect(path) as db:
            db.execute("CREATE TABLE responses (a TEXT, b TEXT)")
    with pytest.raises(LLMSpecError, match=r"delete it .*\(--cache false\)") as e:
        make("openai:m", base_url=faults.base_url("ok"), api_key_env="READJAX_TEST_KEY", cache=path)
    assert str(path) in str(e.value)
    argv = ["--task", "overcooked/cramped_room", "--method", "central", "--llm", "openai:m", "--base-url",
            faults.base_url("ok"), "--api-key-env", "READJAX_TEST_KEY", "--seeds", "1", "--out", str(tmp_path),
            "--progress", "false"]
    with pytest.raises(SystemExit) as exit_:
        config.guard(evaluate.main, argv)
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and err.startswith("error: the LLM response cache") and "\n" not in err
    assert not (tmp_path / "episodes.jsonl").exists()      # it stopped before any episode


def test_a_cache_written_before_the_cap_keeps_working(faults, key, tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as db:       # the first schema: no truncated / original_chars columns
        db.execute("CREATE TABLE responses (key TEXT PRIMARY KEY, text TEXT, prompt_tokens INTEGER, "
                   "completion_tokens INTEGER)")
        db.execute("INSERT INTO responses VALUES ('k', 'old answer', 1, 2)")
    cached = CachedBackend(_backend(faults.base_url("ok")), path)
    assert cached.complete(MESSAGES).text == OK_TEXT and cached.complete(MESSAGES).cached
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT text, truncated FROM responses WHERE key='k'").fetchone() == ("old answer", 0)


def test_no_output_file_holds_the_key_after_a_sweep_against_an_echoing_server(faults, key, tmp_path):
    """The whole path: answers holding the key go through planner, episodes.jsonl, the cache."""
    cfg = evaluation.EvaluateConfig(task=("overcooked/cramped_room",), method=("central",), llm="openai:m",
                                    base_url=faults.base_url("echo"), api_key_env="READJAX_TEST_KEY", seeds=1,
                                    max_replans=0, llm_retries=0, out=str(tmp_path), progress=False)
    evaluation.run(cfg)
    stored = _files(tmp_path)
    assert b"NAME Agent0 ACTION north" in stored and not _leaks(stored)
    eps = [json.loads(l) for l in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(eps) == 1 and eps[0]["nq"] > 0


# ------------------------------------------------------------------ sampling settings
def _eval_cfg(out, **kw):
    base = dict(task=("overcooked/cramped_room",), method=("central",), llm="noisy-oracle", seeds=1, out=str(out),
                progress=False)
    return evaluation.EvaluateConfig(**{**base, **kw})


@pytest.mark.slow       # 6 s on the 2-core CPU: the full suite only
def test_another_top_p_or_max_tokens_is_another_run(tmp_path):
    from readjax.errors import UserError
    cfg = _eval_cfg(tmp_path, top_p=0.1)
    evaluation.run(cfg)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["identity"]["top_p"] == 0.1 and run["identity"]["max_tokens"] is None
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["top_p"] == 0.1 and config["max_tokens"] is None
    for change, flag in [(dict(top_p=0.2), "--top-p 0.1 there, 0.2 here"), (dict(top_p=None), "--top-p 0.1 there, unset"),
                         (dict(max_tokens=1000), "--max-tokens unset there, 1000 here")]:
        with pytest.raises(UserError, match=f"holds a run of another config.*{flag}.*--new-run true"):
            evaluation.run(dataclasses.replace(cfg, **change))
    evaluation.run(dataclasses.replace(cfg, seeds=2))     # the same settings continue the run


def test_a_run_recorded_before_the_sampling_flags_resumes_with_them_unset(tmp_path):
    cfg = _eval_cfg(tmp_path)
    evaluation.run(cfg)
    run = json.loads((tmp_path / "run.json").read_text())
    for k in ("max_tokens", "top_p"):
        del run["identity"][k]
    (tmp_path / "run.json").write_text(json.dumps(run))
    assert evaluation.run(dataclasses.replace(cfg, seeds=2))[0]["seeds"] == 2
    with pytest.raises(UserError, match="--top-p unset there, 0.1 here"):
        evaluation.run(dataclasses.replace(cfg, top_p=0.1))


@pytest.mark.parametrize("argv,msg", [(["--top-p", "0"], r"--top-p must be in \(0, 1\]"),
                                      (["--top-p", "1.5"], r"--top-p must be in \(0, 1\]"),
                                      (["--max-tokens", "0"], r"--max-tokens must be in \[1, 32,768\]"),
                                      (["--max-tokens", "40000"], r"--max-tokens must be in \[1, 32,768\]")])
def test_sampling_flags_out_of_range_are_refused(argv, msg):
    from readjax.errors import UserError
    with pytest.raises(UserError, match=msg):
        config.parse(evaluation.EvaluateConfig, argv)


def test_summary_records_the_sampling_settings_and_the_server_sees_them(faults, key, tmp_path):
    cfg = _eval_cfg(tmp_path, llm="openai:m", base_url=faults.base_url("settings"), api_key_env="READJAX_TEST_KEY",
                    max_replans=0, llm_retries=0, temperature=0.0, top_p=0.1, max_tokens=1000)
    evaluation.run(cfg)
    body = faults.bodies["settings"]
    assert (body["temperature"], body["top_p"], body["max_tokens"]) == (0.0, 0.1, 1000)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["llm_settings"] == {"temperature": 0.0, "max_tokens": 1000, "top_p": 0.1}
    config = json.loads((tmp_path / "config.json").read_text())
    assert (config["temperature"], config["top_p"], config["max_tokens"]) == (0.0, 0.1, 1000)
    other = tmp_path / "defaults"           # unset: the backend's values as used; top_p not sent
    evaluation.run(_eval_cfg(other, llm="openai:m", base_url=faults.base_url("defaults"),
                             api_key_env="READJAX_TEST_KEY", max_replans=0, llm_retries=0))
    assert "top_p" not in faults.bodies["defaults"]
    assert json.loads((other / "summary.json").read_text())["llm_settings"] == \
        {"temperature": 0.0, "max_tokens": 256, "top_p": None}

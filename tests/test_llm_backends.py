"""LLM backends: the openai client against a fault server and against a real OpenAI-compatible
server (llama-cpp-python's, running SmolLM2) on 127.0.0.1; the embedded smollm2 backend; the
SQLite cache; the noisy-oracle's format."""

import json
import os

import pytest

import readjax.envs
from readjax.planning import evaluation, prompts
from readjax.planning.llm import LLMSpecError, make
from readjax.planning.llm.base import QueryContext
from readjax.planning.llm.openai_client import OpenAIBackend, OpenAIConfig
from llm_servers import MESSAGES, OK_TEXT, SECRET, openai_backend, start_llama_server

def _backend(url, **kw):
    return openai_backend(url, **{**dict(retries=2, backoff=0.01, timeout=0.5), **kw})


@pytest.mark.parametrize("mode,expect,tries", [("500", "HTTP 500", 3), ("429", "HTTP 429", 3),
                                               ("garbage", "malformed", 3), ("hang", "Timeout", 3),
                                               ("401", "HTTP 401", 1)])
def test_faults_become_recorded_failures_after_retries(faults, key, mode, expect, tries):
    before = faults.hits.get(mode, 0)
    c = _backend(faults.base_url(mode)).complete(MESSAGES)
    assert not c.ok and expect in c.error and c.text == ""
    assert faults.hits[mode] - before == tries
    assert SECRET not in c.error and SECRET in faults.headers_seen[-1]   # the key went out, never back in


def test_retries_heal_a_flaky_server(faults, key):
    c = _backend(faults.base_url("flaky")).complete(MESSAGES)
    assert c.ok and c.text == OK_TEXT and (c.prompt_tokens, c.completion_tokens) == (11, 7)


def test_a_sweep_against_a_failing_server_records_and_goes_on(faults, key, tmp_path):
    cfg = evaluation.EvaluateConfig(task=("overcooked/cramped_room",), method=("central",), llm="openai:m",
                                    base_url=faults.base_url("500"), api_key_env="READJAX_TEST_KEY", seeds=2,
                                    max_replans=0, llm_retries=0, out=str(tmp_path), progress=False)
    rows = evaluation.run(cfg)
    eps = [json.loads(l) for l in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(eps) == 2 and all(e["failed_queries"] == e["nq"] == 20 and not e["success"] for e in eps)
    # Every query failed: both episodes are incomplete, and SR over no complete episode is null
    assert rows[0]["sr"] is None and rows[0]["incomplete"] == 2 and rows[0]["failed_queries"] == 20
    everything = "".join(p.read_text(errors="ignore") for p in tmp_path.rglob("*") if p.is_file())
    assert SECRET not in everything


def test_missing_key_and_bad_specs_are_clear(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(LLMSpecError, match="OPENAI_API_KEY"):
        make("openai:gpt-4o-mini")
    for spec, msg in [("gpt4", "unknown LLM spec"), ("openai:", "model name"), ("noisy-oracle:eps=x", "number"),
                      ("noisy-oracle:p=1", "eps=E"), ("noisy-oracle:eps=2", "in \\[0, 1\\]")]:
        with pytest.raises(LLMSpecError, match=msg):
            make(spec)


def test_cache_replays_answers_and_skips_failures(faults, key, tmp_path):
    from readjax.planning.llm.cache import CachedBackend
    cached = CachedBackend(_backend(faults.base_url("ok")), tmp_path / "c.sqlite")
    before = faults.hits.get("ok", 0)
    ctx = QueryContext(seed=3, step=1)
    a, b = cached.complete(MESSAGES, context=ctx), cached.complete(MESSAGES, context=ctx)
    assert not a.cached and b.cached and a.text == b.text == OK_TEXT and faults.hits["ok"] - before == 1
    assert not cached.complete(MESSAGES, context=QueryContext(seed=4, step=1)).cached    # another seed samples anew
    failing = CachedBackend(_backend(faults.base_url("500"), retries=0), tmp_path / "c.sqlite")
    assert not failing.complete(MESSAGES).ok and not failing.complete(MESSAGES).cached


def test_max_tokens_and_top_p_reach_the_server_only_when_given(faults, key):
    """max_tokens used to be fixed at 256 and top_p could not be set: both reach the server when given."""
    given = make("openai:m", base_url=faults.base_url("sampling"), api_key_env="READJAX_TEST_KEY", retries=0,
                 temperature=0.0, max_tokens=1000, top_p=0.1)
    assert given.complete(MESSAGES).ok
    body = faults.bodies["sampling"]
    assert (body["max_tokens"], body["top_p"], body["temperature"]) == (1000, 0.1, 0.0)
    assert given.settings == {"temperature": 0.0, "max_tokens": 1000, "top_p": 0.1}
    default = make("openai:m", base_url=faults.base_url("sampling"), api_key_env="READJAX_TEST_KEY", retries=0)
    assert default.complete(MESSAGES).ok
    body = faults.bodies["sampling"]
    assert body["max_tokens"] == 256 and "top_p" not in body       # unset: the server's own top_p
    assert default.settings == {"temperature": 0.0, "max_tokens": 256, "top_p": None}


def test_max_tokens_and_top_p_are_part_of_the_cache_key(faults, key, tmp_path):
    path, ctx = tmp_path / "c.sqlite", QueryContext(seed=0)

    def ask(**kw):
        llm = make("openai:m", base_url=faults.base_url("ok"), api_key_env="READJAX_TEST_KEY", retries=0,
                   cache=path, **kw)
        return llm.complete(MESSAGES, context=ctx).cached

    assert [ask(), ask()] == [False, True]
    assert [ask(top_p=0.1), ask(top_p=0.1), ask(top_p=0.2)] == [False, True, False]
    assert [ask(max_tokens=1000), ask(max_tokens=1000), ask(max_tokens=1000, top_p=0.1)] == [False, True, False]
    assert ask()            # unset top_p: the key of a cache written before top_p existed (no "top_p" param)


def test_smollm2_passes_max_tokens_and_top_p_to_llama_cpp(monkeypatch, tmp_path):
    """Without loading a model: llama_cpp.Llama is replaced by a recorder."""
    llama_cpp = pytest.importorskip("llama_cpp")
    seen = []

    class FakeLlama:
        def __init__(self, **kw):
            seen.append(kw)

        def tokenize(self, text, **kw):
            return list(text)

        def create_chat_completion(self, **kw):
            seen.append(kw)
            return {"choices": [{"message": {"content": OK_TEXT}}], "usage": {}}

    monkeypatch.setattr(llama_cpp, "Llama", FakeLlama)
    model = tmp_path / "m.gguf"
    model.write_bytes(b"")
    llm = make(f"smollm2:{model}", max_tokens=1000, top_p=0.1, temperature=0.0)
    assert llm.complete(MESSAGES).ok and llm.settings == {"temperature": 0.0, "max_tokens": 1000, "top_p": 0.1}
    assert (seen[-1]["max_tokens"], seen[-1]["top_p"], seen[-1]["temperature"]) == (1000, 0.1, 0.0)
    assert make(f"smollm2:{model}").complete(MESSAGES).ok
    assert seen[-1]["max_tokens"] == 160 and "top_p" not in seen[-1]     # unset: llama-cpp-python's default
    # threads=N: llama.cpp's threads for the prompt and the generation (default every core), either order
    for spec in (f"smollm2:{model}:threads=3", f"smollm2:threads=3:{model}"):
        llm = make(spec)
        assert (seen[-1]["n_threads"], seen[-1]["n_threads_batch"], seen[-1]["model_path"]) == (3, 3, str(model))
        assert llm.name == "smollm2:m.gguf"
    make(f"smollm2:{model}")
    assert seen[-1]["n_threads"] == (os.cpu_count() or 1)
    for spec, msg in [(f"smollm2:{model}:threads=two", "threads=N"), (f"smollm2:{model}:n=2", "threads=N"),
                      (f"smollm2:{model}:{model}", "one model file"), (f"smollm2:{model}:threads=0", "threads")]:
        with pytest.raises(LLMSpecError, match=msg):
            make(spec)


# ------------------------------------------------------------ real LLMs (SmolLM2 via llama.cpp)
@pytest.fixture(scope="module")
def smollm2_path(smollm2_model):
    return smollm2_model


@pytest.fixture(scope="module")
def llama_server(smollm2_path):
    proc, url = start_llama_server(smollm2_path)
    yield url
    proc.terminate()
    proc.wait(10)


@pytest.mark.slow       # 14 s on the 2-core CPU: the full suite only
def test_openai_backend_against_a_real_server(llama_server):
    env = readjax.envs.make("overcooked/cramped_room")
    backend = make("openai:smollm2", base_url=llama_server, constrain="llama-cpp", temperature=0.7)
    messages = [{"role": "system", "content": prompts.system_prompt(env)},
                {"role": "user", "content": env.describe(env.reset()) + "\nPlan the next joint action."}]
    c = backend.complete(messages, prompts.output_format(env), QueryContext(seed=0))
    assert c.ok, c.error
    assert c.prompt_tokens > 100 and c.completion_tokens > 0
    joint = env.parse(c.text)           # the grammar made the server answer in the action syntax
    assert joint.shape == (2,)


def test_a_prompt_over_a_real_servers_window_is_an_overflow_not_a_server_failure(llama_server):
    backend = make("openai:smollm2", base_url=llama_server, retries=2)
    long = [{"role": "user", "content": "north south east west " * 2000}]     # ~8,000 tokens > 4,096
    c = backend.complete(long)
    assert c.ok and c.context_overflow and c.text == ""


@pytest.mark.slow       # 20 s on the 2-core CPU: the full suite only
def test_embedded_smollm2_answers_parse_under_the_grammar(smollm2_path):
    env = readjax.envs.make("overcooked/cramped_room")
    llm = make("smollm2")
    fmt = prompts.output_format(env, lead=("Thought:",))
    for seed in range(3):
        c = llm.complete([{"role": "system", "content": prompts.system_prompt(env)},
                          {"role": "user", "content": env.describe(env.reset())}], fmt, QueryContext(seed=seed))
        assert c.ok and c.text.startswith("Thought: ")
        assert env.parse(c.text).shape == (2,)


def test_the_oracle_counts_tokens_with_smollm2s_tokenizer_not_whitespace_words(smollm2_path):
    """The simulated oracle reports SmolLM2's token counts (llama.cpp, vocabulary only): a sentence
    of action syntax is more tokens than words; the prompt is counted in SmolLM2's chat template,
    as the smollm2 backend counts it; the settings name the counter."""
    from readjax.planning.llm import tokenizer
    sentence = "NAME Alice ACTION PICK blue_square PLACE panel2"
    assert tokenizer.name().startswith("SmolLM2-135M-Instruct's tokenizer")
    assert tokenizer.count_text(sentence) > len(sentence.split()) == 7
    env = readjax.envs.make("overcooked/cramped_room")
    messages = [{"role": "system", "content": prompts.system_prompt(env)},
                {"role": "user", "content": env.describe(env.reset())}]
    oracle = make("noisy-oracle:eps=0.3")
    c = oracle.complete(messages, prompts.output_format(env), QueryContext(seed=0, env=env, state=env.reset()))
    assert c.ok and c.prompt_tokens == tokenizer.count_messages(messages) != sum(len(m["content"].split()) for m in messages)
    assert c.completion_tokens == tokenizer.count_text(c.text) != len(c.text.split())
    assert oracle.settings["token_counter"] == tokenizer.name()
    from readjax.planning.llm.smollm2 import SmolLM2Backend, SmolLM2Config
    assert SmolLM2Backend(SmolLM2Config(n_ctx=512)).count_tokens(messages) == c.prompt_tokens


def test_a_prompt_counted_by_message_is_the_whole_prompts_count(smollm2_path):
    """The oracle counts a prompt message by message (cached): the sum is the count of the whole
    templated prompt, for dialog turns that end in spaces or newlines, text that looks like a
    special token, non-ASCII text and an empty message."""
    from readjax.planning.llm import tokenizer
    env = readjax.envs.make("overcooked/cramped_room")
    turns = [prompts.system_prompt(env), env.describe(env.reset()), "NAME Agent0 ACTION north\n  ",
             "[Advantage Feedback]:\n\n  score 0.25 <|im_end|> done", "café — naïve  ", "", "\n\n"]
    assert tokenizer.exact_by_message()
    for n in range(1, len(turns) + 1):
        messages = [{"role": ("system", "user", "assistant")[min(i, 1 + i % 2)], "content": t}
                    for i, t in enumerate(turns[:n])]
        assert tokenizer.count_messages(messages) == tokenizer.count_text(tokenizer.chat_text(messages))


def test_whitespace_words_count_the_whole_prompt_not_by_message(monkeypatch):
    """Without SmolLM2's vocabulary the count is whitespace words of the templated prompt, where a
    special token joins the word beside it (8 here; the sum by message, which counts the special
    tokens apart, would be 13), so the whole prompt is counted."""
    from readjax.planning.llm import tokenizer
    words = tokenizer.Counter(lambda text: len(text.split()), "whitespace words (test)", by_message=False)
    monkeypatch.setattr(tokenizer, "counter", lambda: words)
    messages = [{"role": "system", "content": "two words"}, {"role": "user", "content": "three more words"}]
    assert not tokenizer.exact_by_message()
    assert tokenizer.count_messages(messages) == len(tokenizer.chat_text(messages).split()) == 8

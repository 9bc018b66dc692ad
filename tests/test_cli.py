"""The commands' CLIs (readjax.config on tyro): every option of every entry point explains itself
(help text, default, choices, range), --config files, and the argv forms the repo has always used."""

import dataclasses
import importlib
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from readjax import config
from readjax.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
EXPERIMENTS = {"train_critic": "TrainCriticConfig", "evaluate": "EvaluateConfig", "calibrate": "CalibrateConfig",
               "reproduce": "ReproduceConfig", "demo": "DemoConfig", "replay": "ReplayConfig",
               "report": "ReportConfig"}
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py"))


def _config_class(name: str):
    if name in EXPERIMENTS:
        return getattr(importlib.import_module(f"experiments.{name}"), EXPERIMENTS[name])
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    return importlib.import_module(name).Config


def _help(cls, argv, capsys, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "400")      # one line per option where it fits
    with pytest.raises(SystemExit) as e:
        config.parse(cls, argv + ["--help"])
    assert e.value.code in (0, None)
    return capsys.readouterr().out


def _options(text: str) -> dict[str, str]:
    """{--flag: its help text} from a help page (an option's help may start on the next line)."""
    options, current = {}, None
    for raw in text.splitlines():
        raw = raw.strip("│")
        line = raw.strip()
        indent = len(raw) - len(raw.lstrip())     # a wrapped help line is indented past the flags' column
        m = re.match(r"(--[a-z0-9-]+)(?:, --[a-z0-9-]+)?(?: \S+)*?(?:\s{2,}(.*))?$", line)
        if m and line.startswith("--") and indent <= 2:
            current = m.group(1)
            options[current] = (m.group(2) or "").strip()
        elif current and line and not line.startswith(("╰", "╭", "-h")):
            options[current] = (options[current] + " " + line).strip()
        else:
            current = None
    return options


def _pages(name, capsys, monkeypatch):
    """Each help page of an entry point: reproduce has one per TABLE."""
    cls = _config_class(name)
    if name != "reproduce":
        return cls, [_help(cls, [], capsys, monkeypatch)]
    from readjax.paper.runs import TABLES
    pages = []
    for table in TABLES:
        with pytest.raises(SystemExit):
            config.parse(cls, [table, "--help"], subcommands=("table", TABLES))
        pages.append(capsys.readouterr().out)
    return cls, pages


@pytest.mark.parametrize("name", list(EXPERIMENTS) + SCRIPTS)
def test_every_option_has_help_and_its_default(name, capsys, monkeypatch):
    cls, pages = _pages(name, capsys, monkeypatch)
    for page in pages:
        options = _options(page)
        for f in dataclasses.fields(cls):
            if f.name == "table" and name == "reproduce":
                continue                        # the subcommand
            positional = f.name == "run" or (name == "peers" and f.name == "batches")
            if positional:
                assert re.search(r"(RUN|INT \[INT \.\.\.\]\]\])\s{2,}\S", page), page
                continue
            opt = config.flag(f.name)
            aliases = [opt, opt.replace("--", "--no-")] if name in ("critic_train", "overcooked_throughput") else [opt]
            found = [options[a] for a in aliases if a in options]
            assert found, f"{name}: {opt} is not in --help:\n{page}"
            text = found[0]
            assert re.search(r"\((default: .*|required)\)$", text), f"{name} {opt}: no default shown: {text!r}"
            assert re.sub(r"\((default: .*|required)\)$", "", text).strip(), f"{name} {opt} has no help text"
        for extra in ("--config", "--debug"):
            assert extra in options and options[extra]


def test_choices_ranges_and_the_llm_spec_are_in_the_help(capsys, monkeypatch):
    from readjax.planning import methods
    ev = _help(_config_class("evaluate"), [], capsys, monkeypatch)
    for m in methods.METHODS:
        assert m in ev
    assert "{none,vllm,llama-cpp}" in ev and "{offline,online,disabled}" in ev
    assert "openai:MODEL | smollm2[:FILE.gguf][:threads=N] | noisy-oracle[:eps=E] (SIMULATED)" in ev
    assert "(in (0, 1])" in ev and "(in [1, 32,768])" in ev           # --top-p, --max-tokens
    tc = _help(_config_class("train_critic"), [], capsys, monkeypatch)
    assert "{None,eps-expert,expert,random,llm}" in tc and "{constant,cosine}" in tc and "{true,false}" in tc
    from readjax.paper.runs import TABLES
    with pytest.raises(SystemExit):
        config.parse(_config_class("reproduce"), ["--help"], subcommands=("table", TABLES))
    top = capsys.readouterr().out
    for table, text in TABLES.items():
        assert table in top and text.split(" ")[0] in top


@pytest.mark.slow       # a subprocess per entry point
@pytest.mark.parametrize("cmd", [["-m", f"experiments.{n}"] for n in EXPERIMENTS]
                         + [[str(BENCHMARKS / f"{n}.py")] for n in SCRIPTS] + [["-m", "experiments.reproduce", "roco"]],
                         ids=lambda c: " ".join(c[-2:]) if c[0] == "-m" else Path(c[0]).name)
def test_help_runs(cmd):
    """--help answers; an entry point's (experiments.*) without importing jax (2-3 s of the 3 s it
    took): `-X importtime` names every module the process imported."""
    entry_point = cmd[0] == "-m"
    p = subprocess.run([sys.executable, *(["-X", "importtime"] if entry_point else []), *cmd, "--help"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "usage:" in p.stdout and "--config FILE" in p.stdout
    if entry_point:
        imported = [line.rsplit("|", 1)[-1].strip() for line in p.stderr.splitlines() if line.startswith("import time:")]
        assert "readjax.config" in imported and "tyro" in imported
        assert not [m for m in imported if m == "jax" or m.startswith("jax.")], [m for m in imported if "jax" in m]


def test_the_jax_free_names_are_their_owners():
    """readjax.names copies the registry's, the planners' and the collection's names (their modules
    import jax); train_critic's config writes out the libraries' defaults for the same reason."""
    import typing

    import readjax.envs
    from readjax import names
    from readjax.critic.collect import Behavior, CollectConfig
    from readjax.critic.model import ModelConfig
    from readjax.critic.config import TrainCriticConfig
    from readjax.critic.train import TrainConfig
    from readjax.envs.rocobench.profiles import LEVELS
    from readjax.planning.methods import METHODS
    assert names.METHODS == tuple(METHODS)
    assert typing.get_args(names.Behavior) == typing.get_args(Behavior)
    assert names.LEVELS == LEVELS
    registered = {t for t in readjax.envs.names() if t.split("/")[0] in names.LEVELS}
    assert registered == {f"{family}/{level}" for family, levels in names.LEVELS.items() for level in levels}
    cli = {f.name: f.default for f in dataclasses.fields(TrainCriticConfig)}
    compared = set()
    for owner in (CollectConfig, TrainConfig, ModelConfig):
        for f in dataclasses.fields(owner):
            # --behavior's, --patience's, --refused-as-wait's and --explore-legal's defaults are the profile's
            if f.name in cli and f.name not in ("behavior", "patience", "refused_as_wait", "explore_legal"):
                assert cli[f.name] == f.default, f"--{f.name}: {cli[f.name]!r}, {owner.__name__}'s {f.default!r}"
                compared.add(f.name)
    assert compared >= {"eps", "random_start", "explore", "gamma", "steps", "batch", "lr", "lr_schedule", "chunk",
                        "checkpoint_seconds", "held_out", "fused", "hidden", "depth"}


def test_lazy_import_imports_at_the_first_attribute_and_patches_the_module(monkeypatch):
    monkeypatch.delitem(sys.modules, "tabnanny", raising=False)
    lazy = config.lazy_import("tabnanny")
    assert "tabnanny" not in sys.modules
    assert lazy.check is sys.modules["tabnanny"].check
    with pytest.MonkeyPatch.context() as mp:            # on the module itself, and undone there
        mp.setattr(lazy, "verbose", 7)
        mp.setattr(lazy, "check", None)
        assert sys.modules["tabnanny"].verbose == 7 == lazy.verbose and lazy.check is None
    assert lazy.verbose == 0 and callable(sys.modules["tabnanny"].check)


# ------------------------------------------------------------------ today's argv forms
def test_todays_argv_forms_parse_to_the_same_configs(tmp_path):
    from experiments import calibrate, replay
    from readjax.critic.config import TrainCriticConfig
    from readjax.paper.reproduce import ReproduceConfig
    from readjax.paper.runs import TABLES
    from readjax.planning import evaluation
    from readjax.planning.report import ReportConfig
    assert config.parse(TrainCriticConfig, [
        "--task", "overcooked/cramped_room", "--out", "o", "--episodes", "24", "--steps", "300", "--batch", "64",
        "--progress", "false", "--wandb-mode", "disabled", "--data", "a.npz", "b.jsonl", "--fused", "False",
        "--lr-schedule", "constant"]) == TrainCriticConfig(
        task="overcooked/cramped_room", out="o", episodes=24, steps=300, batch=64, progress=False,
        wandb_mode="disabled", data=("a.npz", "b.jsonl"), lr_schedule="constant")
    assert config.parse(TrainCriticConfig, [
        "--task", "sweep/Y3_G3", "--out", "o", "--mix", "llm:50,expert:50", "--llm", "noisy-oracle:eps=0.3",
        "--llm-episodes", "4"]) == TrainCriticConfig(
        task="sweep/Y3_G3", out="o", mix="llm:50,expert:50", llm="noisy-oracle:eps=0.3", llm_episodes=4)
    assert config.parse(evaluation.EvaluateConfig, [
        "--task", "overcooked/cramped_room", "sweep/Y3_G3", "--method", "read-j", "central", "--llm",
        "noisy-oracle:eps=0.3", "--seeds", "3", "--max-replans", "2", "--threshold", "-0.1", "--cache", "no",
        "--new-run", "1", "--critic", "c1", "c2", "--disturb-at", "2"]) == evaluation.EvaluateConfig(
        task=("overcooked/cramped_room", "sweep/Y3_G3"), method=("read-j", "central"), llm="noisy-oracle:eps=0.3",
        seeds=3, max_replans=2, threshold=-0.1, cache=False, new_run=True, critic=("c1", "c2"), disturb_at=2)
    assert config.parse(evaluation.EvaluateConfig, []) == evaluation.EvaluateConfig()
    assert config.parse(calibrate.CalibrateConfig, ["--critic", "d", "--write", "false", "--seeds", "2"]) == \
        calibrate.CalibrateConfig(critic="d", write=False, seeds=2)
    assert config.parse(ReproduceConfig, ["single-step", "--quick", "true", "--out", "o", "--table-only",
                                          "true"], subcommands=("table", TABLES)) == \
        ReproduceConfig(table="single-step", quick=True, out="o", table_only=True)
    assert config.parse(replay.ReplayConfig, ["runs/x", "--task", "t", "--method", "read-j", "--seed", "0",
                                              "--render", "false", "--out", "f.gif"]) == \
        replay.ReplayConfig(run="runs/x", task="t", method="read-j", seed=0, render=False, out="f.gif")
    assert config.parse(ReportConfig, ["runs/x", "--replays", "2", "--method", "read-s"]) == \
        ReportConfig(run="runs/x", replays=2, method=("read-s",))
    oc, ct, peers = (_config_class(n) for n in ("overcooked_throughput", "critic_train", "peers"))
    assert config.parse(oc, ["--batches", "1", "16", "--no-jaxmarl", "--reference-steps", "0"], bool_values=False) == \
        oc(batches=(1, 16), jaxmarl=False, reference_steps=0)
    assert config.parse(ct, ["--variants", "--sweep-unroll", "1", "16"], bool_values=False) == \
        ct(variants=True, sweep_unroll=(1, 16))
    assert config.parse(peers, ["1", "64"]) == peers(batches=(1, 64))


def test_reproduce_takes_the_table_as_its_first_word():
    from readjax.paper.reproduce import ReproduceConfig
    from readjax.paper.runs import TABLES
    cfg = config.parse(ReproduceConfig, ["all", "--llm", "noisy-oracle:eps=0.3", "--seeds", "2"],
                       subcommands=("table", TABLES))
    assert (cfg.table, cfg.seeds) == ("all", 2)
    with pytest.raises(UserError, match=r"unknown TABLE 'robocop': the first word is one of roco, overcooked"):
        config.parse(ReproduceConfig, ["robocop"], subcommands=("table", TABLES))


# ------------------------------------------------------------------ config files
@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_a_config_file_is_read_and_flags_override_it(tmp_path, suffix):
    from readjax.paper.reproduce import ReproduceConfig
    from readjax.paper.runs import TABLES
    from readjax.planning import evaluation
    values = {"task": ["overcooked/forced_coordination"], "method": ["read-s", "central"], "seeds": 3,
              "progress": False, "max_replans": 4, "llm": "noisy-oracle:eps=0.1"}
    path = tmp_path / f"sweep{suffix}"
    if suffix == ".yaml":
        import yaml
        path.write_text(yaml.safe_dump(values))
    else:
        path.write_text(json.dumps(values))
    cfg = config.parse(evaluation.EvaluateConfig, ["--config", str(path), "--seeds", "5", "--method", "read-j"])
    assert cfg == evaluation.EvaluateConfig(task=("overcooked/forced_coordination",), method=("read-j",), seeds=5,
                                            progress=False, max_replans=4, llm="noisy-oracle:eps=0.1")
    # a required option may come from the file; with subcommands the first word still picks the table
    path.write_text(json.dumps({"seeds": 2, "quick": True}))
    cfg = config.parse(ReproduceConfig, ["overcooked", "--config", str(path), "--out", "o"],
                       subcommands=("table", TABLES))
    assert (cfg.table, cfg.seeds, cfg.quick, cfg.out) == ("overcooked", 2, True, "o")


def test_a_config_file_is_checked_like_the_command_line(tmp_path):
    from readjax.critic.config import TrainCriticConfig
    from readjax.planning import evaluation
    bad = tmp_path / "bad.json"
    for values, msg in [({"sedes": 3}, r"unknown option\(s\) 'sedes'; the options are task, method"),
                        ({"seeds": "ten"}, r"seeds is 'ten', not a value of --seeds"),
                        ({"method": ["read-x"]}, r"method is \['read-x'\], not a value of --method"),
                        ({"seeds": 0}, r"--seeds must be in \[1, 1,000,000\], got 0")]:
        bad.write_text(json.dumps(values))
        with pytest.raises(UserError, match=msg):
            config.parse(evaluation.EvaluateConfig, ["--config", str(bad)])
    bad.write_text("[1, 2]")
    with pytest.raises(UserError, match="holds no mapping"):
        config.parse(evaluation.EvaluateConfig, ["--config", str(bad)])
    (tmp_path / "c.yaml").write_text("task: overcooked/cramped_room\nout: o\nsteps: 10\n")
    cfg = config.parse(TrainCriticConfig, ["--config", str(tmp_path / "c.yaml")])
    assert (cfg.task, cfg.out, cfg.steps) == ("overcooked/cramped_room", "o", 10)


# ------------------------------------------------------------------ bad input: one line, exit code 2
@pytest.mark.parametrize("argv,msg", [
    (["--methd", "central"], r"^error: Unrecognized options: --methd"),
    (["--method", "read-x"], r"^error: invalid choice 'read-x' for argument '--method'. Expected one of \('read-j', 'read-s'"),
    (["--seeds", "0"], r"^error: --seeds must be in \[1, 1,000,000\], got 0$"),
    (["--seeds", "ten"], r"^error: .*--seeds.*'ten'"),
    (["--progress", "maybe"], r"^error: .*--progress: expected true or false, got 'maybe'"),
    (["--config", "/nonexistent.yaml"], r"^error: .*No such file or directory: '/nonexistent.yaml'$"),
])
def test_bad_input_is_one_line_and_exit_code_2(argv, msg, capsys):
    from experiments import evaluate
    with pytest.raises(SystemExit) as e:
        config.guard(evaluate.main, argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and re.search(msg, err.strip()), err


def test_an_unknown_task_is_one_line_and_exit_code_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "experiments.evaluate", "--task", "overcooked/nowhere", "--method",
                        "central", "--llm", "noisy-oracle", "--out", str(tmp_path)], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert p.stderr.startswith("error: ") and "overcooked/nowhere" in p.stderr and "overcooked/cramped_room" in p.stderr


def test_debug_keeps_the_traceback():
    from experiments import evaluate
    with pytest.raises(UserError, match="--seeds must be"):
        config.guard(evaluate.main, ["--seeds", "0", "--debug"])


def test_compare_runs_refuses_a_method_the_run_does_not_hold(tmp_path, capsys):
    """A method name not in the run is one line naming the run's methods, exit 2, not an empty row."""
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    compare_runs = importlib.import_module("compare_runs")
    per = {"seed": [0, 1], "success": [1, 0], "nq": [3, 5], "es": [4, 6]}
    rows = [{"task": "sort/sort1", "method": m, "per_seed": per} for m in ("central", "read-j")]
    (tmp_path / "summary.json").write_text(json.dumps({"rows": rows}))
    with pytest.raises(SystemExit) as e:
        config.guard(compare_runs.main, ["--runs", str(tmp_path), "--methods", "read-j", "central-plan"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no method 'central-plan'" in err[0] and "central, read-j" in err[0]
    text = compare_runs.main(["--runs", str(tmp_path), "--methods", "read-j", "central"])
    assert "| all tasks | read-j vs central | 2 |" in text

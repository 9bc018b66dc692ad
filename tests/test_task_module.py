"""A task family outside the library, from the command line: `--task MODULE:family/level` imports
MODULE before the name is looked up, the files a run writes name the module so that the commands
reading them make the task again unasked, an installed package registers through the
`readjax.tasks` entry points, and a bad module is one line and exit code 2.

The family is the one docs/architecture.md shows (`my_lamps.py`), taken from the page itself and
written into a folder outside the package that only PYTHONPATH points to.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import readjax.envs
from readjax.config import guard
from readjax.envs import plugins

ROOT = Path(__file__).resolve().parents[1]
SPEC = "my_lamps:lamps/two"


def doc_module() -> str:
    """The ```python block of docs/architecture.md's "Your family from the shell" section."""
    page = (ROOT / "docs" / "architecture.md").read_text()
    section = page.split("### Your family from the shell", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def tasks_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("my_tasks")
    (folder / "my_lamps.py").write_text(doc_module())
    (folder / "broken_lamps.py").write_text("raise RuntimeError('the lamp factory is out of bulbs')\n")
    return folder


def run(folders, *argv, timeout=600):
    """`python *argv` in the repository's root with `folders` (one or a list) on PYTHONPATH."""
    folders = folders if isinstance(folders, list) else [folders]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*map(str, folders), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=timeout)


def ok(p):
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


def test_split_parts_a_spec():
    assert plugins.split("sort/sort1") == (None, "sort/sort1")
    assert plugins.split("pkg.tasks:lamps/two") == ("pkg.tasks", "lamps/two")
    with pytest.raises(readjax.envs.UnknownTaskError, match="not a module name"):
        plugins.split("my lamps:lamps/two")
    with pytest.raises(ValueError, match="no ':'"):
        readjax.envs.register("my_lamps:lamps/two", dict, readjax.envs.profile("sort/sort1"))


def test_a_module_spec_registers_and_names_the_task(tasks_dir, monkeypatch):
    from readjax.critic import run_dir
    monkeypatch.syspath_prepend(str(tasks_dir))
    try:
        env = readjax.envs.make(SPEC, horizon=4)
        assert env.name == SPEC and env.params.horizon == 4 and env.profile.family == "lamps"
        assert readjax.envs.profile(SPEC) is env.profile
        assert "lamps/two" in readjax.envs.names()
        assert readjax.envs.match("my_lamps:lamps/*") == [SPEC]
        assert run_dir.task_names(("my_lamps:lamps/*", "sort/sort1")) == [SPEC, "sort/sort1"]
        assert readjax.envs.make("lamps/two").name == "lamps/two"      # once imported, the plain name too
        with pytest.raises(readjax.envs.UnknownTaskError, match="module my_lamps registers no task 'lamps/three'"):
            readjax.envs.make("my_lamps:lamps/three")
    finally:
        readjax.envs._REGISTRY.pop("lamps/two", None)
        sys.modules.pop("my_lamps", None)


@pytest.mark.parametrize("spec, says", [
    ("no_such_module:lamps/two", "error: task 'no_such_module:lamps/two': no module named 'no_such_module'"),
    ("broken_lamps:lamps/two", "error: task 'broken_lamps:lamps/two': importing module 'broken_lamps' failed: "
                               "RuntimeError: the lamp factory is out of bulbs"),
])
def test_a_bad_module_is_one_line_and_exit_2(tasks_dir, monkeypatch, capsys, spec, says):
    from experiments import evaluate, train_critic
    monkeypatch.syspath_prepend(str(tasks_dir))
    for main, argv in ((train_critic.main, ["--task", spec, "--out", str(tasks_dir / "never")]),
                       (evaluate.main, ["--task", spec, "--method", "central", "--llm", "noisy-oracle",
                                        "--seeds", "1", "--out", str(tasks_dir / "never")])):
        with pytest.raises(SystemExit) as e:
            guard(main, argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith(says) and err.count("\n") == 1, err
    assert not (tasks_dir / "never").exists()


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_a_bad_module_from_the_shell_is_one_line_and_exit_2(tasks_dir):
    p = run(tasks_dir, "-m", "experiments.train_critic", "--task", "no_such_module:lamps/two", "--out",
            str(tasks_dir / "never"), timeout=300)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert p.stderr.startswith("error: task 'no_such_module:lamps/two': no module named 'no_such_module'")


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_an_installed_package_registers_through_its_entry_point(tasks_dir, tmp_path):
    dist = tmp_path / "my_lamps-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-lamps\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{plugins.GROUP}]\nlamps = my_lamps\n")
    code = ("import sys, readjax.envs\n"
            "readjax.envs.make('overcooked/cramped_room')\n"
            "print('my_lamps' in sys.modules)\n"                 # a known name loads no entry point
            "print(readjax.envs.make('lamps/two').name)\n"
            "print('lamps/two' in readjax.envs.names())\n")
    p = ok(run([tmp_path, tasks_dir], "-c", code, timeout=300))
    assert p.stdout.split() == ["False", "lamps/two", "True"]


@pytest.mark.slow       # five commands in subprocesses, one trains
def test_a_module_family_from_the_shell_end_to_end(tasks_dir, tmp_path):
    critic, out = tmp_path / "critic", tmp_path / "eval"
    ok(run(tasks_dir, "-m", "experiments.train_critic", "--task", SPEC, "--out", str(critic), "--episodes", "200",
           "--steps", "1000", "--batch", "64", "--ranking-states", "8", "--ranking-rollouts", "2",
           "--progress", "false", "--wandb-mode", "disabled"))
    meta = json.loads((critic / "critic.json").read_text())
    assert meta["task"] == SPEC and meta["env_params"] == {"horizon": 6}

    p = ok(run(tasks_dir, "-m", "experiments.calibrate", "--critic", str(critic), "--seeds", "2"))
    assert p.stdout.startswith(f"{SPEC}: ")
    assert "calibration" in json.loads((critic / "critic.json").read_text())

    ok(run(tasks_dir, "-m", "experiments.evaluate", "--task", SPEC, "--method", "read-j", "central", "--llm",
           "noisy-oracle:eps=0.3", "--critic", str(critic), "--seeds", "1", "--out", str(out), "--progress", "false"))
    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted(e["method"] for e in episodes) == ["central", "read-j"] and all(e["task"] == SPEC for e in episodes)
    assert SPEC in json.dumps(json.loads((out / "run.json").read_text()))

    ok(run(tasks_dir, "-m", "experiments.replay", str(out), "--task", SPEC, "--method", "read-j", "--seed", "0",
           "--render", "false"))
    ok(run(tasks_dir, "-m", "experiments.report", str(out), "--replays", "0"))
    assert SPEC in (out / "report.html").read_text()


def test_a_module_spec_in_file_names_has_no_colon(tmp_path):
    """':' is no file-name character on Windows: a spec's module is set apart by '+' in paths, and
    a file written before (with the ':') is still found."""
    from readjax.planning.replay_animation import gif_path
    assert readjax.envs.path_part(SPEC) == "my_lamps+lamps/two"
    assert readjax.envs.path_part(SPEC, flat=True) == "my_lamps+lamps_two"
    assert readjax.envs.path_part("sort/sort1") == "sort/sort1"                  # built-in names unchanged
    assert gif_path(tmp_path, "sort/sort1", "read-j", 0) == tmp_path / "replays" / "sort_sort1_read-j_s0.gif"
    new = gif_path(tmp_path, SPEC, "read-j", 0)
    assert new == tmp_path / "replays" / "my_lamps+lamps_two_read-j_s0.gif" and ":" not in new.name
    # An old run's GIF, named with the ':', is read where no new one exists.
    old = tmp_path / "replays" / "my_lamps:lamps_two_read-j_s1.gif"
    old.parent.mkdir()
    old.write_bytes(b"GIF89a")
    assert gif_path(tmp_path, SPEC, "read-j", 1) == old
    (tmp_path / "replays" / "my_lamps+lamps_two_read-j_s1.gif").write_bytes(b"GIF89a")
    assert gif_path(tmp_path, SPEC, "read-j", 1).name == "my_lamps+lamps_two_read-j_s1.gif"
    # A per-task folder (train_critic's OUT/TASK) likewise.
    assert readjax.envs.task_path(tmp_path, SPEC) == tmp_path / "my_lamps+lamps" / "two"
    (tmp_path / "my_lamps:lamps" / "two").mkdir(parents=True)
    assert readjax.envs.task_path(tmp_path, SPEC) == tmp_path / "my_lamps:lamps" / "two"

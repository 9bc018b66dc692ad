"""`python -m experiments.reproduce TABLE --quick true` end to end for every TABLE (the noisy
oracle, small critics, one seed; the tables beside single-step and disturbance on fewer tasks and
methods), the tables' layout beside the paper's values, and resuming."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest

from experiments import reproduce
from readjax.errors import UserError
from readjax.paper import runs, tables, values
from readjax.paper.reproduce import ReproduceConfig, critic_config, critic_dir, rows_of
from readjax.planning import run_store


def tiny_runs(table: str) -> list[runs.Run]:
    """A table's runs at their smallest, for `quick_all`: single-step and disturbance as they are;
    roco on sweep/Y3_G3 alone and overcooked on cramped_room alone (all their methods); data-mix's
    five runs with read-j and the 100% critic (single-step's; the mixes' own critics are tested
    below from their configurations); open-llm with Central Plan (no critic); proposer's first two
    eps on sweep/Y3_G3 (single-step's critic). Three critics in all
    instead of 20; the full tables' layouts are tested below from summary rows."""
    full = runs.runs_of(table)
    if table == "roco":
        return [dataclasses.replace(r, tasks=("sweep/Y3_G3",)) for r in full]
    if table == "overcooked":
        return [dataclasses.replace(r, tasks=("overcooked/cramped_room",)) for r in full]
    if table == "data-mix":
        return [dataclasses.replace(r, methods=("read-j",), mix=100) for r in full]
    if table == "open-llm":
        return [dataclasses.replace(r, methods=("central",)) for r in full]
    if table == "proposer":
        return [dataclasses.replace(r, tasks=("sweep/Y3_G3",)) for r in full[:2]]
    return full


@pytest.fixture(scope="module")
def quick_all(tmp_path_factory):
    """`reproduce all --quick true` once with every table's runs at their smallest (`tiny_runs`);
    every table's assertions read its output."""
    out = tmp_path_factory.mktemp("reproduce")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("readjax.paper.reproduce.runs_of", tiny_runs)
        folders = reproduce.main(["all", "--quick", "true", "--out", str(out), "--progress", "false"])
    return out, folders


def _cells(folder: Path) -> list[dict]:
    with open(folder / "table.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow       # the reproduce fixture
@pytest.mark.parametrize("table", runs.TABLE_NAMES)
def test_every_table_is_written_with_paper_values_and_the_simulated_label(quick_all, table):
    out, folders = quick_all
    folder = out / table
    assert folder in folders
    md = (folder / "table.md").read_text()
    assert "SIMULATED" in md and "noisy-oracle:eps=0.3" in md and "QUICK" in md
    assert (folder / "table.png").stat().st_size > 1000
    cells = _cells(folder)
    ran = [c for c in cells if c["ours_mean"] != ""]
    assert ran, f"{table}: no cell has our value"
    assert all(c["simulated"] == "True" for c in ran)
    with_paper = [c for c in cells if c["paper_mean"] != ""]
    if table == "proposer":          # not one of the paper's tables: no paper value anywhere
        assert not with_paper and "SIMULATED proposer" in md
    else:
        assert with_paper, f"{table}: no cell has the paper's value"


@pytest.mark.slow       # the reproduce fixture
def test_roco_table_has_every_level_and_method_and_the_papers_numbers(quick_all, tmp_path):
    """The roco table of all 14 levels, from the quick run's sweep/Y3_G3 summary rows given to every
    level (each level's NQ shifted by its index, so the average is of 14 different means)."""
    out, _ = quick_all
    assert runs.runs_of("roco")[0].tasks == runs.ROCO_LEVELS         # the table's run evaluates every level
    measured = rows_of(out / "roco" / "runs")
    assert {r["method"] for r in measured} == set(runs.runs_of("roco")[0].methods)
    rows = []
    for i, level in enumerate(runs.ROCO_LEVELS):
        for r in measured:
            per = dict(r["per_seed"], nq=[x + i for x in r["per_seed"]["nq"]])
            rows.append(dict(r, task=level, nq=r["nq"] + i, per_seed=per))
    tables.build("roco", {"runs": rows}).write_csv(tmp_path / "table.csv")
    cells = _cells(tmp_path)
    levels = {c["row"] for c in cells} - {"average"}
    assert levels == set(runs.ROCO_LEVELS)
    alpha0 = {tables.NAMES[m] + " (alpha = 0)" for m in runs.runs_of("roco")[1].methods}   # its own run: "-" here
    assert {c["group"] for c in cells} == {tables.NAMES[m] for m in runs.runs_of("roco")[0].methods} | alpha0
    sr = next(c for c in cells if c["row"] == "sweep/Y1_G1" and c["group"] == "RoCo" and c["metric"] == "SR")
    assert (float(sr["paper_mean"]), float(sr["paper_spread"])) == values.parse(
        values.ROCO["roco"]["sweep/Y1_G1"])["SR"]
    # every cell was run with one seed, and the average is the mean of the levels' means
    nq = [float(c["ours_mean"]) for c in cells if c["group"] == "ReAd-J" and c["metric"] == "NQ" and c["row"] != "average"]
    avg = next(c for c in cells if c["group"] == "ReAd-J" and c["metric"] == "NQ" and c["row"] == "average")
    assert len(nq) == 14 and float(avg["ours_mean"]) == pytest.approx(sum(nq) / 14, rel=1e-5)


@pytest.mark.slow       # the reproduce fixture
def test_dv_rocobench_critics_use_llm_policy_data_and_overcooked_expert_data(quick_all):
    out, _ = quick_all
    sweep = json.loads((out / "critics-quick" / "sweep/Y3_G3@noisy-oracle_eps=0.3" / "config.json").read_text())
    assert sweep["mix"] == "llm:100,expert:0" and sweep["llm"] == "noisy-oracle:eps=0.3"
    cramped = json.loads((out / "critics-quick" / "overcooked/cramped_room" / "config.json").read_text())
    assert cramped.get("mix") in (None, "") and cramped.get("behavior") in (None, "expert")
    for d in ("sweep/Y3_G3@noisy-oracle_eps=0.3", "overcooked/cramped_room"):
        meta = json.loads((out / "critics-quick" / d / "critic.json").read_text())
        assert isinstance(meta["calibration"]["alpha"], float)
    run = json.loads((out / "single-step" / "runs" / "run.json").read_text())
    assert run["alpha"]["sweep/Y3_G3"]["source"] == "critic"


@pytest.mark.slow       # the reproduce fixture
def test_disturbance_runs_reset_at_each_n(quick_all):
    out, _ = quick_all
    for n in range(4):
        eps = [json.loads(line) for line in (out / "disturbance" / f"n{n}" / "episodes.jsonl").read_text().splitlines()]
        assert {e["method"] for e in eps} == {"read-s", "roco", "roco-l", "roco-p"}
        assert all(e["disturb_at"] == n for e in eps)
        assert all(e["reset_at"] == (n or None) for e in eps if e["steps_executed"] > n)


@pytest.mark.slow       # the reproduce fixture
def test_data_mix_critics_hold_the_stated_shares(quick_all):
    """Each mix's critic folder and the training config reproduce gives it (what its config.json
    holds); the 100% critic is the one the quick run trained."""
    out, _ = quick_all
    cfg = ReproduceConfig(table="data-mix", quick=True, out=str(out), progress=False)
    assert [r.mix for r in runs.runs_of("data-mix")] == list(runs.MIXES)
    for x in runs.MIXES:
        name = {0: "sweep/Y3_G3@llm0", 100: "sweep/Y3_G3@noisy-oracle_eps=0.3"}.get(
            x, f"sweep/Y3_G3@noisy-oracle_eps=0.3-llm{x}")      # 100%: the task's default critic
        d = critic_dir(cfg, "sweep/Y3_G3", x)
        assert d == out / "critics-quick" / name
        assert critic_config(cfg, "sweep/Y3_G3", x, d).mix == f"llm:{x},expert:{100 - x}"
    cfg = json.loads((out / "critics-quick" / "sweep/Y3_G3@noisy-oracle_eps=0.3" / "config.json").read_text())
    assert cfg["mix"] == "llm:100,expert:0"


@pytest.mark.slow       # the reproduce fixture
def test_open_llm_uses_the_papers_sampling_settings(quick_all):
    out, _ = quick_all
    ident = json.loads((out / "open-llm" / "runs" / "run.json").read_text())["identity"]
    assert ident["temperature"] == 0.0 and ident["top_p"] == 0.1


@pytest.mark.slow       # the reproduce fixture
def test_tokens_reuse_the_runs_without_new_queries(quick_all):
    out, _ = quick_all
    cells = _cells(out / "tokens")
    plan = {c["group"]: float(c["ours_mean"]) for c in cells if c["row"] == "roco" and c["metric"] == "planning"}
    eps = [json.loads(line) for line in (out / "roco" / "runs" / "episodes.jsonl").read_text().splitlines()]
    want = sum(e["prompt_tokens"] + e["completion_tokens"] for e in eps if e["method"] == "read-j") / 1e6
    assert plan["ReAd-J"] == pytest.approx(want, rel=1e-4)
    # the roco runs were evaluated once: one record per (task, method, seed)
    keys = [(e["task"], e["method"], e["seed"]) for e in eps]
    assert len(keys) == len(set(keys))


@pytest.mark.slow       # the reproduce fixture
def test_resume_after_a_crash_runs_only_what_is_missing(quick_all, tmp_path):
    """Cut single-step's episodes file mid-line (a crash), rerun: the finished records stay byte for
    byte, the cut and missing episodes run once, no critic is retrained."""
    src, _ = quick_all
    out = tmp_path / "r"
    import shutil
    shutil.copytree(src / "critics-quick", out / "critics-quick")
    argv = ["single-step", "--quick", "true", "--seeds", "2", "--out", str(out), "--progress", "false"]
    reproduce.main(argv)
    path = out / "single-step" / "runs" / "episodes.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    assert len(lines) == 8                                     # 4 methods x 2 seeds
    critic = out / "critics-quick" / "sweep/Y3_G3@noisy-oracle_eps=0.3" / "critic.json"
    before = critic.stat().st_mtime_ns
    path.write_bytes(b"".join(lines[:5]) + lines[5][: len(lines[5]) // 2])
    reproduce.main(argv)
    after = path.read_bytes().splitlines(keepends=True)
    assert after[:5] == lines[:5]
    keys = [(json.loads(x)["method"], json.loads(x)["seed"]) for x in after]
    assert len(keys) == 8 and len(set(keys)) == 8
    assert critic.stat().st_mtime_ns == before
    assert "QUICK" in (out / "single-step" / "table.md").read_text()


def test_bad_table_name_is_one_line_error(capsys):
    from readjax import config
    with pytest.raises(SystemExit) as e:
        config.guard(reproduce.main, ["robocop", "--quick", "true"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "robocop" in err and "roco" in err and err.count("\n") == 1


@pytest.mark.slow       # the reproduce fixture
def test_a_finished_critic_is_reused_with_other_agreement_settings(quick_all):
    """The advantage-sign check reads a critic without changing it: a finished critic rerun with
    other --agreement-states is reused as it is, not refused as another configuration."""
    from readjax.critic import pipeline
    out, _ = quick_all
    d = out / "critics-quick" / "overcooked/cramped_room"
    before = (d / "metrics.json").read_text()
    cfg = ReproduceConfig(table="overcooked", quick=True, out=str(out), progress=False, agreement_states=3)
    pipeline.run(critic_config(cfg, "overcooked/cramped_room", None, d))
    assert (d / "metrics.json").read_text() == before


@pytest.mark.slow       # the reproduce fixture
def test_table_only_writes_what_is_finished_and_runs_nothing(quick_all, tmp_path):
    out, _ = quick_all
    full = _cells(out / "single-step")
    partial_out = tmp_path / "copy"
    import shutil
    shutil.copytree(out / "single-step", partial_out / "single-step")
    reproduce.main(["single-step", "--quick", "true", "--out", str(partial_out), "--table-only", "true"])
    copy = _cells(partial_out / "single-step")
    gates, full_gates = [c.pop("critic_gate") for c in copy], [c.pop("critic_gate") for c in full]
    assert copy == full                       # the critics are not in the copy: only their gate is unknown
    assert all(g == "" or g.startswith("sweep/Y3_G3: no critic at ") for g in gates) and any(gates)
    assert [bool(g) for g in gates] == [c["row"].startswith("ReAd") for c in copy]
    assert all(g == "" or "no critic" not in g for g in full_gates)
    text = (partial_out / "single-step" / "table.md").read_text()
    assert "PARTIAL" not in text and "every cell has all its seeds (1 per cell)" in text      # all finished: not partial
    empty = tmp_path / "empty"
    reproduce.main(["overcooked", "--quick", "true", "--out", str(empty), "--table-only", "true"])
    assert all(c["ours_mean"] == "" for c in _cells(empty / "overcooked"))
    assert "PARTIAL" in (empty / "overcooked" / "table.md").read_text()
    assert not (empty / "critics-quick").exists() and not (empty / "overcooked" / "runs").exists()


@pytest.mark.slow       # the reproduce fixture
def test_critics_only_trains_and_calibrates_and_evaluates_nothing(quick_all, tmp_path):
    """--critics-only: the critics a table needs (a copy of the quick ones, one removed) are
    trained and calibrated with ReAd-S's per-agent alphas; no evaluation runs; a later run with the
    same --critics uses them as they are."""
    src, _ = quick_all
    import shutil
    out, critics = tmp_path / "out", tmp_path / "shared"
    shutil.copytree(src / "critics-quick", critics / "critics-quick")
    gone = critics / "critics-quick" / "sweep/Y3_G3@noisy-oracle_eps=0.3"
    shutil.rmtree(gone)
    argv = ["single-step", "--quick", "true", "--out", str(out), "--critics", str(critics), "--progress", "false"]
    reproduce.main(argv + ["--critics-only", "true"])
    cal = json.loads((gone / "critic.json").read_text())["calibration"]
    assert set(cal["local"]["agents"]) == {"Alice", "Bob"}
    assert "ReAd-S alphas" in (out / "single-step" / "critics.md").read_text()
    assert not (out / "single-step" / "runs").exists() and not (out / "single-step" / "table.md").exists()
    before = (gone / "critic.json").stat().st_mtime_ns
    reproduce.main(argv)
    assert (gone / "critic.json").stat().st_mtime_ns == before
    run = json.loads((out / "single-step" / "runs" / "run.json").read_text())
    assert run["alpha"]["sweep/Y3_G3"]["local"]["Alice"]["source"] == "critic-local"
    with pytest.raises(UserError, match="exclude"):
        reproduce.main(argv + ["--critics-only", "true", "--table-only", "true"])


@pytest.mark.slow       # the reproduce fixture
def test_the_default_flow_calibrates_on_seeds_no_table_evaluates(quick_all):
    out, _ = quick_all
    for meta_file in (out / "critics-quick").rglob("critic.json"):
        cal = json.loads(meta_file.read_text())["calibration"]
        assert min(cal["seeds"]) >= 1000, meta_file
    assert "thresholds calibrated on seeds 1000-" in (out / "single-step" / "table.md").read_text()
    md = (out / "single-step" / "critics.md").read_text()
    assert "gate" in md and "(1000-1001)" in md


@pytest.mark.slow       # the reproduce fixture
def test_a_rerun_recalibrates_critics_calibrated_on_the_evaluated_seeds(quick_all, tmp_path):
    """A critic calibrated the old way (on seeds 0 ...) is recalibrated on held-out seeds before it
    is used; --table-only before that names the overlap and reads no episode of another critic."""
    src, _ = quick_all
    import shutil
    out = tmp_path / "r"
    shutil.copytree(src / "critics-quick", out / "critics-quick")
    shutil.copytree(src / "single-step", out / "single-step")
    meta_file = out / "critics-quick" / "sweep/Y3_G3@noisy-oracle_eps=0.3" / "critic.json"
    meta = json.loads(meta_file.read_text())
    meta["calibration"]["seeds"] = [0, 1]
    del meta["calibration"]["starts"]              # a record of before --starts: from env.reset
    meta_file.write_text(json.dumps(meta))
    argv = ["single-step", "--quick", "true", "--out", str(out), "--progress", "false"]
    old = (out / "single-step" / "runs" / "episodes.jsonl").read_bytes()
    reproduce.main(argv + ["--table-only", "true"])        # runs nothing: the table names the overlap
    assert "CALIBRATION OVERLAP" in (out / "single-step" / "table.md").read_text()
    assert "PARTIAL" in (out / "single-step" / "table.md").read_text()     # the old run is of other critic files
    reproduce.main(argv)
    assert json.loads(meta_file.read_text())["calibration"]["seeds"] == [1000, 1001]
    # recalibrated on the same held-out seeds, the critic is again the one the old run used: reused
    assert (out / "single-step" / "runs" / "episodes.jsonl").read_bytes() == old
    run = json.loads((out / "single-step" / "runs" / "run.json").read_text())
    assert run["critics"]["sweep/Y3_G3"]["sha256"] == run_store.critic_fingerprint(meta_file.parent)
    text = (out / "single-step" / "table.md").read_text()
    assert "CALIBRATION OVERLAP" not in text and "PARTIAL" not in text


def test_the_table_header_notes_a_critic_with_a_positive_threshold(tmp_path):
    """critic_notices: a critic whose calibration holds a positive threshold is named with it (and one
    without none is not)."""
    from readjax.paper.reproduce import critic_notices
    cfg = ReproduceConfig(table="roco", llm="noisy-oracle:eps=0.3", out=str(tmp_path))
    q = {"passed": True, "failures": [], "sign_agreement_legal": 0.9, "rank_accuracy": 0.9}
    dirs = []
    import readjax.envs
    from readjax.planning import calibration
    for name, local in (("Y1_G1", 0.017), ("Y1_G2", -0.011)):
        d = tmp_path / name
        d.mkdir()
        cal = {"alpha": -0.05, "seeds": [1000, 1001], "local": {"agents": {"Alice": {"alpha": -0.003}, "Bob": {"alpha": local}}},
               "starts": "reset_random", "state_ids": ["0123456789ab"],
               "state_identity": calibration.identity_record(readjax.envs.make(f"sweep/{name}"))}
        (d / "critic.json").write_text(json.dumps({"task": f"sweep/{name}", "quality": q, "calibration": cal}))
        dirs.append(d)
    lines = critic_notices(cfg, dirs)
    assert len(lines) == 1 and "on sweep/Y1_G1 is positive (ReAd-S Bob 0.017)" in lines[0], lines


def test_the_table_header_names_a_critic_calibrated_on_unidentified_states(tmp_path):
    """critic_notices: a calibration that records no state identities (from before they were
    recorded) shows nothing held out: the header names it as an overlap with every evaluated seed."""
    from readjax.paper.reproduce import critic_notices
    cfg = ReproduceConfig(table="roco", llm="noisy-oracle:eps=0.3", out=str(tmp_path), seeds=3)
    d = tmp_path / "old"
    d.mkdir()
    cal = {"alpha": -0.05, "seeds": [1000, 1001], "local": {"agents": {"Alice": {"alpha": -0.003}}}}
    q = {"passed": True, "failures": [], "rank_accuracy": 0.9}
    (d / "critic.json").write_text(json.dumps({"task": "sweep/Y1_G1", "quality": q, "calibration": cal}))
    lines = critic_notices(cfg, [d])
    assert len(lines) == 1 and lines[0].startswith("CALIBRATION OVERLAP") and "states it does not identify" in lines[0]
    assert "seeds 0-2" in lines[0], lines


def test_a_critic_failing_its_gate_marks_its_cells_and_the_header_names_the_tests(tmp_path):
    """gate_failures reads each critic's quality record: the failing one's ReAd cells get † with its
    reason, a passing one's none, a missing one's "its gate is unknown"; the header names the
    paired tests and the Holm family."""
    from readjax.paper.reproduce import gate_failures, header
    from readjax.planning import methods, summary
    cfg = ReproduceConfig(table="roco", llm="noisy-oracle:eps=0.3", out=str(tmp_path), critic_seeds=1)   # K critics: below
    for task, q in (("sweep/Y1_G1", {"passed": False, "rank_accuracy": 0.9,
                                     "failures": ["held-out R^2 -0.539 on its worst head"]}),
                    ("sweep/Y1_G2", {"passed": True, "rank_accuracy": 0.9, "failures": []})):
        d = critic_dir(cfg, task)
        d.mkdir(parents=True)
        (d / "config.json").write_text("{}")
        (d / "critic.json").write_text(json.dumps({"task": task, "quality": q}))
    failing = gate_failures(cfg, "roco")
    assert failing[("sweep/Y1_G1", None)] == "held-out R^2 -0.539 on its worst head"
    assert ("sweep/Y1_G2", None) not in failing                     # passed
    assert failing[("sweep/Y2_G2", None)].startswith("no critic at ")  # not trained: its gate is unknown
    assert len(failing) == len(runs.ROCO_LEVELS) - 1
    eps = [{"task": t, "method": m, "seed": s, "llm": cfg.llm, "success": m == "read-j" or s % 2 == 0,
            "nq": 10 + s + (m == "read-j"), "es": 5,
            "prompt_tokens": 1, "completion_tokens": 1, "cache_hits": 0, "parse_errors": 0, "failed_queries": 0,
            "simulated": True, "steps": [], "complete": True}
           for t in ("sweep/Y1_G1", "sweep/Y1_G2") for m in ("read-j", "central") for s in range(4)]
    table = tables.mark_gate(tables.build("roco", {"runs": summary.summarize(eps)}), failing, methods.NEEDS_CRITIC)
    assert table.cell("sweep/Y1_G1", "ReAd-J").gate.startswith("sweep/Y1_G1: held-out R^2 -0.539")
    assert table.cell("sweep/Y1_G2", "ReAd-J").gate == "" and table.cell("sweep/Y1_G1", "Central Plan").gate == ""
    text = header(cfg, "roco", table)
    assert "Tests: against Central Plan on the same task, paired by seed" in text
    assert f"Holm family: the {table.family} tests of this table" in text and table.family > 0


def test_critics_per_task_defaults_to_three_on_the_roco_and_overcooked_tables():
    base = {"llm": "noisy-oracle:eps=0.3"}
    assert [ReproduceConfig(table=t, **base).critics_per_task(t) for t in ("roco", "overcooked", "single-step")] == [3, 3, 1]
    assert ReproduceConfig(table="roco", quick=True, **base).critics_per_task("roco") == 1
    assert ReproduceConfig(table="roco", quick=True, critic_seeds=2, **base).critics_per_task("single-step") == 2


def test_k_critics_train_together_in_their_own_folder(tmp_path):
    from readjax.paper.reproduce import member_dirs
    cfg = ReproduceConfig(table="roco", llm="noisy-oracle:eps=0.3", out=str(tmp_path), quick=True, critic_seeds=2)
    one, two = critic_dir(cfg, "sweep/Y1_G1"), critic_dir(cfg, "sweep/Y1_G1", critics=2)
    assert one.parent.parent.name == "critics-quick" and two.parent.parent.name == "critics-quick-seeds2"
    assert critic_config(cfg, "sweep/Y1_G1", None, two, 2).seeds == 2 and critic_config(cfg, "sweep/Y1_G1", None, one).seeds == 1
    assert member_dirs(two, 2) == [two / "seed_0", two / "seed_1"] and member_dirs(one, 1) == [one]


def test_methods_without_a_critic_run_once_and_read_methods_once_per_critic(monkeypatch, tmp_path):
    """run_views with K = 2: the roco run's methods without a critic in OUT/roco/runs with no
    critic, ReAd-S and ReAd-J in OUT/roco/runs/critic_i with critic i of every task; each view is
    the shared rows and its critic's; the alpha = 0 run fixes evaluate's --threshold at 0."""
    from readjax.paper import reproduce as rp
    cfg = ReproduceConfig(table="roco", llm="noisy-oracle:eps=0.3", out=str(tmp_path), critic_seeds=2)
    calls = []
    monkeypatch.setattr(rp, "run_critics", lambda cfg, run, k: [tuple(f"{t}/seed_{i}" for t in run.tasks) for i in range(k)])

    def rows(cfg, table, run, critics):
        calls.append((run.name, run.methods, critics, rp.eval_config(cfg, table, run, critics).threshold))
        return [{"run": run.name, "method": m} for m in run.methods]
    monkeypatch.setattr(rp, "run_rows", rows)
    main, alpha0 = runs.runs_of("roco")
    views = rp.run_views(cfg, "roco", main)
    assert calls == [("runs", ("roco", "central", "react", "reflexion", "mindagent"), (), None),
                     ("runs/critic_0", ("read-s", "read-j"), tuple(f"{t}/seed_0" for t in runs.ROCO_LEVELS), None),
                     ("runs/critic_1", ("read-s", "read-j"), tuple(f"{t}/seed_1" for t in runs.ROCO_LEVELS), None)]
    assert [[r["run"] for r in v] for v in views] == [["runs"] * 5 + ["runs/critic_0"] * 2, ["runs"] * 5 + ["runs/critic_1"] * 2]
    calls.clear()
    rp.run_views(cfg, "roco", alpha0)
    assert [(name, threshold) for name, _, _, threshold in calls] == [("alpha0/critic_0", 0.0), ("alpha0/critic_1", 0.0)]
    assert rp.eval_config(cfg, "roco", alpha0, ()).out == str(tmp_path / "roco" / "alpha0")


def test_table_10_says_it_is_the_simulated_run_under_llamas_settings(tmp_path):
    from readjax.paper.reproduce import header
    from readjax.planning import summary
    cfg = ReproduceConfig(table="open-llm", llm="noisy-oracle:eps=0.3", out=str(tmp_path))
    eps = [{"task": "sweep/Y2_G3", "method": m, "seed": s, "llm": cfg.llm, "success": True, "nq": 10, "es": 5,
            "prompt_tokens": 1, "completion_tokens": 1, "cache_hits": 0, "parse_errors": 0, "failed_queries": 0,
            "simulated": True, "steps": [], "complete": True} for m in ("read-j", "central") for s in range(3)]
    text = header(cfg, "open-llm", tables.build("open-llm", {"runs": summary.summarize(eps)}))
    assert "NOT AN OPEN MODEL: the same SIMULATED run as the roco table's sweep/Y2_G3 cells under Llama-3.1-70B's settings" in text


def test_the_tokens_table_names_the_counter_its_rows_were_counted_by():
    row = {"method": "central", "sr": 1.0, "prompt_tokens": 900, "completion_tokens": 100, "seeds": 10,
           "llm": "noisy-oracle:eps=0.3", "simulated": True, "token_counter": "SmolLM2-135M-Instruct's tokenizer (x)"}
    table = tables.tokens_table({"roco": [[row]], "overcooked": [[]]}, {}, values.TOKENS)
    assert table.cell("roco", "Central Plan").ours["planning"][0] == pytest.approx(0.01)
    assert "counted by SmolLM2-135M-Instruct's tokenizer (x)" in table.markdown()
    views = [[dict(row, method="read-j")], [dict(row, method="read-j", prompt_tokens=1900)]]
    two = tables.tokens_table({"roco": views}, {}, values.TOKENS)
    assert two.cell("roco", "ReAd-J").ours["planning"][0] == pytest.approx(0.015)     # the mean over the critics


def test_a_smaller_ranking_check_is_a_named_departure_in_its_own_critics_folder(tmp_path):
    """--critic-ranking-states / --critic-ranking-rollouts reach train_critic, put the critics in a
    folder of their own (their config differs: the same folder would refuse them) and are named
    in the table's header and its command line."""
    from readjax.paper import reproduce as rp
    cfg = ReproduceConfig(table="single-step", llm="noisy-oracle:eps=0.3", out=str(tmp_path),
                          critic_ranking_states=32, critic_ranking_rollouts=8)
    d = critic_dir(cfg, "sweep/Y1_G1")
    assert d.parent.parent.name == "critics-rankingstates32-rankingrollouts8"
    t = critic_config(cfg, "sweep/Y1_G1", None, d)
    assert (t.ranking_states, t.ranking_rollouts) == (32, 8)
    assert critic_config(dataclasses.replace(cfg, critic_ranking_states=None), "sweep/Y1_G1", None, d).ranking_states == 128
    text = rp.header(cfg, "single-step", rp.tables.Table("single-step", []))
    assert "--critic-ranking-states 32 --critic-ranking-rollouts 8" in text
    assert "Departure: --critic-ranking-states 32" in text and "Departure: --critic-ranking-rollouts 8" in text

"""The proposer-quality sweep (`reproduce proposer`, readjax.paper.proposer): its table from summary
rows (rows per level and eps, the paired tests against Central Plan with Holm over the figure, the
Wilson and bootstrap bands), and the command in --quick on one level with two eps values."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest

from experiments import reproduce
from readjax import stats
from readjax.paper import proposer, runs
from readjax.planning import summary


def _episodes(task: str, method: str, llm: str, successes: list[bool], nq: list[int]) -> list[dict]:
    return [{"task": task, "method": method, "llm": llm, "seed": s, "success": ok, "simulated": True, "es": 5,
             "nq": q, "prompt_tokens": 0, "completion_tokens": 0, "cache_hits": 0, "parse_errors": 0,
             "failed_queries": 0, "complete": True, "steps": []} for s, (ok, q) in enumerate(zip(successes, nq))]


def _csv(folder: Path) -> list[dict]:
    with open(folder / "table.csv") as fh:
        return list(csv.DictReader(fh))


def test_sweep_rows_tests_and_bands_from_summary_rows(tmp_path):
    """Two levels x two eps: a row per (level, eps), Central Plan the reference of ReAd-J and
    ReAd-S on the same row, Holm over every SR and NQ test of the figure, each point's Wilson
    (SR) or bootstrap (NQ) 95% interval in table.csv beside its level and eps."""
    levels, the_runs = ("sweep/Y2_G2", "sort/sort2"), [dataclasses.replace(r, tasks=("sweep/Y2_G2", "sort/sort2"))
                                                        for r in runs.runs_of("proposer")[:2]]
    results = {}
    for run in the_runs:
        eps = []
        for level in levels:
            eps += _episodes(level, "central", run.llm, [True, False, False, False, True, False], [5, 6, 7, 8, 9, 10])
            eps += _episodes(level, "read-j", run.llm, [True] * 6, [10, 12, 14, 16, 18, 20])
            eps += _episodes(level, "read-s", run.llm, [True, False] * 3, [5, 6, 7, 8, 9, 10])
        results[run.name] = summary.summarize(eps)
    sweep = proposer.build(results, the_runs)
    sweep.write(tmp_path)
    rows = _csv(tmp_path)
    assert [(r["level"], r["eps"]) for r in rows[::6]] == [(lv, e) for lv in levels for e in ("0.1", "0.3")]
    assert {r["row"] for r in rows} == {f"{lv}, eps {e}" for lv in levels for e in ("0.1", "0.3")}
    assert len(rows) == 4 * 3 * 2                     # rows x methods x (SR, NQ)
    assert all(r["simulated"] == "True" and r["paper_mean"] == "" for r in rows)
    tested = [r for r in rows if r["group"] != "Central Plan"]
    assert all(r["reference"] == "Central Plan" and r["holm_family"] == "16" for r in tested)
    assert all(r["reference"] == "" for r in rows if r["group"] == "Central Plan")
    sr = next(r for r in tested if r["group"] == "ReAd-J" and r["metric"] == "SR")
    raw = stats.mcnemar_p([1] * 6, [1, 0, 0, 0, 1, 0])
    assert float(sr["p_value"]) == pytest.approx(raw, rel=1e-5)
    adjusted = stats.holm([float(r["p_value"]) for r in tested])
    assert [float(r["p_holm"]) for r in tested] == pytest.approx(adjusted, rel=1e-5)
    central = next(r for r in rows if r["group"] == "Central Plan" and r["metric"] == "SR")
    assert (float(central["ci_low"]), float(central["ci_high"])) == pytest.approx(stats.wilson(2, 6), rel=1e-5)
    assert central["interval"] == "wilson95"
    nq = next(r for r in rows if r["group"] == "ReAd-J" and r["metric"] == "NQ")
    assert nq["interval"] == "bootstrap95" and 10 <= float(nq["ci_low"]) < 15 < float(nq["ci_high"]) <= 20
    assert (tmp_path / "table.png").stat().st_size > 1000
    md = (tmp_path / "table.md").read_text()
    assert "SIMULATED proposer" in md and "sort/sort2, eps 0.3" in md


@pytest.mark.slow       # trains a quick critic and runs 6 episodes (~1-2 minutes on a CPU)
def test_quick_sweep_on_one_level_with_two_eps_writes_its_rows(tmp_path, monkeypatch):
    """`reproduce proposer --quick true` with the sweep cut to sweep/Y1_G1 at eps 0.1 and 0.9: one
    critic for both runs, table.csv with the 2 rows x 3 methods x 2 metrics, table.png, and the
    SIMULATED label; each run planned with its own eps."""
    def two_eps(table):
        return [dataclasses.replace(r, tasks=("sweep/Y1_G1",)) for r in runs.runs_of(table)
                if table != "proposer" or proposer.eps_of(r) in (0.1, 0.9)]
    monkeypatch.setattr("readjax.paper.reproduce.runs_of", two_eps)
    out = tmp_path / "out"
    (folder,) = reproduce.main(["proposer", "--quick", "true", "--seeds", "2", "--out", str(out), "--progress", "false"])
    rows = _csv(folder)
    assert [(r["row"], r["group"], r["metric"]) for r in rows] == [
        (f"sweep/Y1_G1, eps {e}", g, m) for e in ("0.1", "0.9") for g in ("ReAd-J", "ReAd-S", "Central Plan")
        for m in ("SR", "NQ")]
    assert all(r["seeds"] == "2" and r["ours_mean"] != "" and r["ci_low"] != "" for r in rows)
    assert {r["llm"] for r in rows if r["eps"] == "0.9"} == {"noisy-oracle:eps=0.9"}
    assert (folder / "table.png").stat().st_size > 1000
    md = (folder / "table.md").read_text()
    assert "SIMULATED" in md and "QUICK" in md
    assert [d.name for d in (out / "critics-quick" / "sweep").iterdir()] == ["Y1_G1@noisy-oracle_eps=0.3"]

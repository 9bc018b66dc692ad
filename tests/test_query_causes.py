"""readjax.planning.query_causes on a constructed episode log: each re-query counted by the verdict
of the query before it, per refinement call (one per step for a joint planner, one per agent for
ReAd-S), the calls that ran out of budget, repeats of refused answers and refused answers
executed; and benchmarks/nq_causes.py writing those counts from an episodes.jsonl."""

from __future__ import annotations

import csv
import importlib
from pathlib import Path

from readjax.planning import episode_log, query_causes


def _q(verdict, response="NAME Alice ACTION A", agent=None, kind="plan"):
    return {"kind": kind, "agent": agent, "response": response, "error": None, "cached": False,
            "prompt_tokens": 1, "completion_tokens": 1, "seconds": 0.0, "verdict": verdict}


def _episode(method, steps, seed=0):
    queries = [q for s in steps for q in s]
    return {"task": "sweep/Y2_G2", "method": method, "llm": "noisy-oracle:eps=0.3", "seed": seed, "success": True,
            "simulated": True, "es": len(steps), "nq": len(queries), "prompt_tokens": 0, "completion_tokens": 0,
            "cache_hits": 0, "parse_errors": 0, "failed_queries": 0, "complete": True,
            "steps": [{"t": t, "queries": s} for t, s in enumerate(steps)]}


READ_J = _episode("read-j", [
    # t=0: a low score, a malformed answer, the same low-scored answer again, then that answer accepted
    [_q("advantage", "B"), _q("parse", "junk"), _q("advantage", "B"), _q("accepted", "B")],
    # t=1: physics refuses, then accepted
    [_q("physics", "C"), _q("accepted", "D")],
    # t=2: the budget runs out (3 low scores, one repeated): the fallback executes
    [_q("advantage", "E"), _q("advantage", "F"), _q("advantage", "E")],
])
CENTRAL = _episode("central", [[_q("accepted")], [_q("parse", "junk"), _q("physics", "C"), _q("accepted", "D")]])
READ_S = _episode("read-s", [[_q("advantage", "x", agent=0), _q("accepted", "y", agent=0),
                              _q("accepted", "z", agent=1)]])


def test_steps_count_requeries_by_the_cause_before_them():
    t0, t1, t2 = (query_causes.step_counts(s) for s in READ_J["steps"])
    assert (t0["queries"], t0["calls"], t0["requery_advantage"], t0["requery_parse"]) == (4, 1, 2, 1)
    assert (t0["repeats"], t0["executed_refused"], t0["exhausted"]) == (1, 1, 0)
    assert (t1["requery_physics"], t1["requery_advantage"], t1["exhausted"], t1["repeats"]) == (1, 0, 0, 0)
    # the last refusal of an exhausted call causes no re-query
    assert (t2["queries"], t2["requery_advantage"], t2["exhausted"], t2["repeats"]) == (3, 2, 1, 1)
    assert [(n["first_refused"], n["later"], n["later_refused"]) for n in (t0, t1, t2)] == [(1, 3, 2), (1, 1, 0), (1, 2, 2)]
    assert query_causes.refusal_rates(t0) == (1.0, 2 / 3)
    for s in READ_J["steps"]:
        n = query_causes.step_counts(s)
        assert n["queries"] == n["calls"] + sum(n[f"requery_{c}"] for c in query_causes.CAUSES) + n["requery_other"]


def test_read_s_calls_are_per_agent_and_other_kinds_are_their_own():
    n = query_causes.step_counts(READ_S["steps"][0])
    assert (n["calls"], n["requery_advantage"], n["exhausted"]) == (2, 1, 0)
    reflexion = query_causes.step_counts({"queries": [_q("physics", "C"), _q(None, "I failed", kind="reflect"),
                                                      _q("accepted", "D")]})
    assert (reflexion["calls"], reflexion["requery_physics"], reflexion["requery_other"]) == (1, 1, 1)


def test_by_method_and_by_step_are_per_episode_means():
    rows = {r["method"]: r for r in query_causes.by_method([READ_J, CENTRAL, dict(CENTRAL, seed=1)])}
    assert rows["read-j"]["queries"] == 9 and rows["read-j"]["requeries"] == 6
    assert query_causes.refusal_rates(rows["read-j"]) == (1.0, 4 / 6)
    assert query_causes.refusal_rates(rows["central"]) == (0.5, 0.5)
    assert (rows["read-j"]["requery_advantage"], rows["read-j"]["requery_physics"], rows["read-j"]["requery_parse"]) \
        == (4, 1, 1)
    assert rows["central"]["episodes"] == 2 and rows["central"]["queries"] == 4
    assert (rows["central"]["requery_parse"], rows["central"]["requery_physics"], rows["central"]["requery_advantage"]) \
        == (1, 1, 0)
    steps = {(r["method"], r["t"]): r for r in query_causes.by_step([READ_J, CENTRAL])}
    assert steps[("read-j", 2)]["exhausted"] == 1 and steps[("central", 1)]["queries"] == 3
    assert ("central", 2) not in steps


def test_nq_causes_benchmark_writes_the_counts(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    nq_causes = importlib.import_module("nq_causes")
    run = tmp_path / "run"
    run.mkdir()
    for ep in (READ_J, CENTRAL):
        episode_log.append(run / episode_log.EPISODES, ep)
    nq_causes.main(["--runs", str(run), "--methods", "read-j", "--out", str(tmp_path / "out")])
    with open(tmp_path / "out" / "nq_causes.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert (row["method"], float(row["requery_advantage"]), float(row["exhausted"])) == ("read-j", 4.0, 1.0)
    assert "critic below threshold" in (tmp_path / "out" / "nq_causes.md").read_text()

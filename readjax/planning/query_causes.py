"""Where an episode's queries go: each re-query of a planning step counted by what refused the
proposal before it, from the query verdicts that episodes.jsonl records (`refine.VERDICTS`).

A step's queries (its record's "queries", in order) fall into refinement calls: one per step for
the joint planners (ReAd-J, Central Plan and the baselines built on it: every query's agent is
null), one per agent for ReAd-S (a new call where the asked agent changes). A call's first query
is the proposal the step needs anyway; each later query is a re-query caused by the verdict of
the query before it:

- "advantage": the critic's score was not above the threshold (ReAd only),
- "physics": RoCo's physical verification refused the proposal,
- "parse": the answer was malformed (no readable action),
- "failed" / "overflow": the backend failed (server) or the prompt did not fit its window.

A call whose last verdict is not "accepted" ran out of its re-plan budget (`exhausted`, its
fallback executed). A refused query whose answer is the same text as an earlier refused answer of
the same call is a `repeat` (the proposer offered what it had just been told failed); `executed
refused` counts the steps whose executed answer (the accepted one) had been refused earlier in
the same call (a proposal refused on its score, accepted once alpha had relaxed). The refusal rate
of a call's first proposal beside that of its re-proposals (`refusal_rates`) says whether the
feedback helped the proposer (the SIMULATED noisy oracle draws every answer afresh: the two are
the same but for the relaxing threshold). Queries of other kinds (Reflexion's "reflect", RoCo's
"dialog") are counted by their kind.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Iterable

CAUSES = ("advantage", "physics", "parse", "failed", "overflow")
CAUSE_TEXT = {"advantage": "critic below threshold", "physics": "physical verification refused",
              "parse": "malformed answer", "failed": "backend failed", "overflow": "context overflow"}
COUNTS = ("queries", "calls", *(f"requery_{c}" for c in CAUSES), "requery_other", "exhausted", "repeats",
          "executed_refused", "first_refused", "later", "later_refused")


def calls(queries: list[dict]) -> list[list[dict]]:
    """A step's plan queries split into refinement calls (a new call where the agent asked changes)."""
    out: list[list[dict]] = []
    for q in queries:
        if q.get("kind", "plan") != "plan":
            continue
        if not out or out[-1][-1].get("agent") != q.get("agent"):
            out.append([])
        out[-1].append(q)
    return out


def step_counts(step: dict) -> dict[str, int]:
    """One step record's counts (COUNTS): its queries, its calls, its re-queries by cause, its
    calls that ran out of budget, its repeats of refused answers, whether an answer refused
    earlier in its call was executed, the calls whose first proposal was refused, and the plan
    queries after a call's first (`later`) and how many of them were refused: the refusal rates of
    first proposals and of re-proposals (`refusal_rates`)."""
    queries = step.get("queries") or []
    n = dict.fromkeys(COUNTS, 0)
    n["queries"] = len(queries)
    n["requery_other"] = sum(q.get("kind", "plan") != "plan" for q in queries)
    for call in calls(queries):
        n["calls"] += 1
        refused: set[str] = set()
        for q in call[:-1]:
            cause = q.get("verdict")
            n[f"requery_{cause}" if cause in CAUSES else "requery_other"] += 1
        for q in call:
            if q.get("verdict") == "accepted":
                n["executed_refused"] += q.get("response") in refused
            else:
                n["repeats"] += q.get("response") in refused
                refused.add(q.get("response"))
        n["exhausted"] += call[-1].get("verdict") != "accepted"
        n["first_refused"] += call[0].get("verdict") != "accepted"
        n["later"] += len(call) - 1
        n["later_refused"] += sum(q.get("verdict") != "accepted" for q in call[1:])
    return n


def refusal_rates(row: dict) -> tuple[float | None, float | None]:
    """(first proposals refused / calls, re-proposals refused / re-proposals) of a `by_method` row or
    of `step_counts`: a proposer that learns from the feedback has the second below the first."""
    first = row["first_refused"] / row["calls"] if row["calls"] else None
    later = row["later_refused"] / row["later"] if row["later"] else None
    return first, later


def episode_steps(ep: dict) -> list[dict]:
    """One row per step of an episode record: its task, method, seed, step t and `step_counts`."""
    return [{"task": ep["task"], "method": ep["method"], "seed": ep["seed"], "t": s.get("t", i), **step_counts(s)}
            for i, s in enumerate(ep.get("steps") or [])]


def by_method(episodes: Iterable[dict]) -> list[dict]:
    """Per (task, method): episodes, steps, and per episode the mean of every count (COUNTS) and
    the mean re-queries (queries - calls)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    eps: dict[tuple, int] = defaultdict(int)
    for ep in episodes:
        key = (ep["task"], ep["method"])
        eps[key] += 1
        groups[key] += episode_steps(ep)
    rows = []
    for key, steps in groups.items():
        total = {k: sum(s[k] for s in steps) for k in COUNTS}
        rows.append({"task": key[0], "method": key[1], "episodes": eps[key], "steps": len(steps),
                     **{k: total[k] / eps[key] for k in COUNTS},
                     "requeries": (total["queries"] - total["calls"]) / eps[key]})
    return rows


def by_step(episodes: Iterable[dict]) -> list[dict]:
    """Per (task, method, t): the episodes that reached step t and the mean of every count there."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for ep in episodes:
        for s in episode_steps(ep):
            groups[(s["task"], s["method"], s["t"])].append(s)
    return [{"task": k[0], "method": k[1], "t": k[2], "episodes": len(v), **{c: sum(s[c] for s in v) / len(v) for c in COUNTS}}
            for k, v in sorted(groups.items())]


def write_csv(rows: list[dict], path: Path) -> None:
    """Rows of `by_method` or `by_step` as a CSV (their keys the columns)."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["task"])
        w.writeheader()
        for r in rows:
            w.writerow({k: f"{v:.4g}" if isinstance(v, float) else v for k, v in r.items()})


def markdown(rows: list[dict]) -> str:
    """`by_method` rows as a table: per episode, NQ, the re-queries by cause, exhausted calls,
    repeats of refused answers and refused answers executed; the refusal rates of first proposals
    and of re-proposals."""
    head = (["task", "method", "episodes", "NQ", "steps", "re-queries"] + [CAUSE_TEXT[c] for c in CAUSES]
            + ["other kinds", "budget ran out", "repeats of a refused answer", "refused answer executed",
               "first proposals refused", "re-proposals refused"])
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for r in rows:
        cells = [r["task"], r["method"], str(r["episodes"]), f"{r['queries']:.2f}", f"{r['steps'] / r['episodes']:.2f}",
                 f"{r['requeries']:.2f}", *(f"{r[f'requery_{c}']:.2f}" for c in CAUSES), f"{r['requery_other']:.2f}",
                 f"{r['exhausted']:.2f}", f"{r['repeats']:.2f}", f"{r['executed_refused']:.2f}",
                 *("-" if x is None else f"{x:.3f}" for x in refusal_rates(r))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

"""Episodes -> per task and method SR / ES / NQ / tokens (mean and standard error over seeds),
as `summary.json`, a paper-style `summary.md` table and the `summary.png` bar figure.

What is counted (`summarize`):
- One record per episode key (task, method, seed, disturb_at, llm), by construction: when a file
  holds several records of one key (a rerun of an incomplete episode, an old duplicated file),
  the last *complete* one counts; a key with no complete record is one incomplete episode.
- SR, ES, NQ, tokens, cache hits and parse errors are means over the complete episodes only;
  `seeds` is their number. Over zero complete episodes a mean is null (not NaN).
- `failed_queries` is the mean over every episode of the row, complete or not (with the default
  `--max-failed-fraction 0` a complete episode has none, so this is where an outage shows);
  `incomplete` counts the episodes whose queries failed for server reasons (`episode.py`), each
  listed in `summary.json`'s "incomplete" (and the first 50 in `summary.md`).
- Everything written is strict JSON (`readjax.jsonio`: NaN and infinities become null).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

from readjax import jsonio

# Means over the complete episodes of a row (`failed_queries`: over all of its episodes).
METRICS = ("success", "es", "nq", "prompt_tokens", "completion_tokens", "cache_hits", "parse_errors",
           "failed_queries")
# What a line of episodes.jsonl must hold to be an episode record (`record_problem`).
_STR = ("task", "method", "llm")
_NUM = ("es", "nq", "prompt_tokens", "completion_tokens", "cache_hits", "failed_queries", "parse_errors")
_BOOL = ("success", "simulated")
MD_INCOMPLETE_LIMIT = 50


# ------------------------------------------------------------------ records
def key(ep: dict) -> tuple:
    return (ep["task"], ep["method"], int(ep["seed"]), ep.get("disturb_at"), ep["llm"])


def is_complete(ep: dict) -> bool:
    """The record's `complete` flag; a record written before the flag existed is complete when
    none of its queries failed."""
    c = ep.get("complete")
    return bool(c) if c is not None else not ep.get("failed_queries")


def record_problem(rec) -> str | None:
    """Why a parsed line is not an episode record (None when it is one)."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not an episode object"
    missing = [k for k in _STR + _NUM + _BOOL + ("seed", "steps") if k not in rec]
    if missing:
        return f"missing {', '.join(missing)}"
    for k in _STR:
        if not isinstance(rec[k], str):
            return f"{k} is not a string"
    for k in _BOOL:
        if not isinstance(rec[k], bool):
            return f"{k} is not true/false"
    for k in _NUM + ("seed",):
        v = rec[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"{k} is not a finite number"
    if int(rec["seed"]) != rec["seed"]:
        return "seed is not an integer"
    d = rec.get("disturb_at")
    if d is not None and (isinstance(d, bool) or not isinstance(d, int)):
        return "disturb_at is not an integer or null"
    if not isinstance(rec["steps"], list):
        return "steps is not a list"
    if rec.get("complete") is not None and not isinstance(rec["complete"], bool):
        return "complete is not true/false"
    return None


def first_error(ep: dict) -> str | None:
    """The first failed query's error text (160 characters at most)."""
    if "first_error" in ep:
        return ep["first_error"]
    for s in ep.get("steps") or ():
        for q in (s.get("queries") or ()) if isinstance(s, dict) else ():
            if isinstance(q, dict) and q.get("error"):
                text = " ".join(str(q["error"]).split())
                return text[:157] + "..." if len(text) > 160 else text
    return None


def latest(episodes) -> list[dict]:
    """One record per key: the last complete one, else the last one (order of first appearance)."""
    best: dict[tuple, dict] = {}
    for ep in episodes:
        k = key(ep)
        if k not in best or is_complete(ep) or not is_complete(best[k]):
            best[k] = ep
    return list(best.values())


# ------------------------------------------------------------------ summary
def _mean_se(xs: list[float]) -> tuple[float | None, float | None]:
    n = len(xs)
    if n == 0:
        return None, None
    m = sum(xs) / n
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n) if n > 1 else 0.0
    return m, se


def summarize(episodes) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for ep in latest(episodes):
        groups[(ep["task"], ep["method"], ep["llm"], ep.get("disturb_at"))].append(ep)
    rows = []
    for (task, method, llm, disturb), eps in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0]))):
        done = [e for e in eps if is_complete(e)]
        bad = [e for e in eps if not is_complete(e)]
        row = {"task": task, "method": method, "llm": llm, "simulated": any(e["simulated"] for e in eps),
               "disturb_at": disturb, "seeds": len(done), "incomplete": len(bad),
               "incomplete_failed_queries": sum(int(e["failed_queries"]) for e in bad)}
        for k in METRICS:
            m, se = _mean_se([float(e[k]) for e in (eps if k == "failed_queries" else done)])
            name = "sr" if k == "success" else k
            row[name], row[name + "_se"] = m, se
        # prompts longer than the model's context window (failed attempts; older records: none)
        row["context_overflows"] = sum(int(e.get("context_overflows", 0)) for e in done)
        row["per_seed"] = per_seed(done)
        rows.append(row)
    return rows


def per_seed(done: list[dict]) -> dict[str, list]:
    """The complete episodes' outcomes by ascending seed, {"seed", "success", "es", "nq"}: what the
    tables' tests (readjax.stats) compare."""
    done = sorted(done, key=lambda e: int(e["seed"]))
    return {"seed": [int(e["seed"]) for e in done], "success": [bool(e["success"]) for e in done],
            "es": [float(e["es"]) for e in done], "nq": [float(e["nq"]) for e in done]}


def incomplete(episodes) -> list[dict]:
    """The incomplete episodes (one per key, none that a complete record replaced), with their counts."""
    return [{"task": e["task"], "method": e["method"], "seed": int(e["seed"]), "disturb_at": e.get("disturb_at"),
             "llm": e["llm"], "nq": int(e["nq"]), "failed_queries": int(e["failed_queries"]),
             "first_error": first_error(e)}
            for e in latest(episodes) if not is_complete(e)]


def _f(x, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def markdown(rows: list[dict], incomplete_eps: list[dict] | None = None, rejected_lines: int = 0,
             notices: list[str] | None = None) -> str:
    lines = []
    sim = any(r["simulated"] for r in rows)
    if sim:
        lines.append("**SIMULATED LLM (noisy-oracle): not a language model's result.**\n")
    lines += [f"**{n}**\n" for n in notices or ()]
    lines += ["| task | method | LLM | seeds | incomplete (failed queries) | SR | ES | NQ | failed queries | "
              "parse errors | tokens (prompt+completion) | cache hits |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        task = r["task"] + _disturbance(r["disturb_at"])
        tokens = None if r["prompt_tokens"] is None else r["prompt_tokens"] + r["completion_tokens"]
        lines.append(f"| {task} | {r['method']} | {r['llm']} | {r['seeds']} | "
                     f"{r['incomplete']} ({r['incomplete_failed_queries']}) | "
                     f"{_f(r['sr'])} ± {_f(r['sr_se'])} | {_f(r['es'])} ± {_f(r['es_se'])} | "
                     f"{_f(r['nq'])} ± {_f(r['nq_se'])} | {_f(r['failed_queries'])} | {_f(r['parse_errors'])} | "
                     f"{_f(tokens, ',.0f')} | {_f(r['cache_hits'], '.1f')} |")
    lines.append("")
    lines.append("SR, ES, NQ, parse errors, tokens and cache hits: means over the complete episodes (`seeds`); "
                 "failed queries: mean over all episodes of the row.")
    overflowed = [r for r in rows if r.get("context_overflows")]
    if overflowed:
        lines += ["", "**Prompts longer than the model's context window** (each a failed attempt, no answer): "
                  + "; ".join(f"{r['task']} {r['method']}: {r['context_overflows']}" for r in overflowed)]
    incomplete_eps = incomplete_eps or []
    if incomplete_eps:
        lines += ["", f"**{len(incomplete_eps)} incomplete episode(s)**: queries failed for server reasons; "
                      "not counted above; rerunning the same command runs them again.", "",
                  "| task | method | seed | failed queries | NQ | first error |", "|---|---|---|---|---|---|"]
        for e in incomplete_eps[:MD_INCOMPLETE_LIMIT]:
            err = (e["first_error"] or "").replace("|", "/")
            lines.append(f"| {e['task']} | {e['method']} | {e['seed']} | {e['failed_queries']} | {e['nq']} | {err} |")
        if len(incomplete_eps) > MD_INCOMPLETE_LIMIT:
            lines.append(f"\n... and {len(incomplete_eps) - MD_INCOMPLETE_LIMIT} more (all in summary.json).")
    if rejected_lines:
        lines += ["", f"**{rejected_lines} malformed line(s) of episodes.jsonl were set aside** in "
                      "episodes.rejected.jsonl (not counted)."]
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], path: str | Path) -> None:
    """SR, ES and NQ bars per method, grouped by task (the paper's figure layout)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["sr"] is not None]
    tasks = sorted({r["task"] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(4 + 1.2 * len(tasks) * len(methods) ** 0.5 * 3, 3.6))
    width = 0.8 / max(len(methods), 1)
    for ax, (key_, label) in zip(axes, [("sr", "SR"), ("es", "ES"), ("nq", "NQ")]):
        for j, m in enumerate(methods):
            xs, ys, es = [], [], []
            for i, task in enumerate(tasks):
                r = next((r for r in rows if r["task"] == task and r["method"] == m and r["disturb_at"] is None), None)
                if r:
                    xs.append(i + j * width), ys.append(r[key_]), es.append(r[key_ + "_se"])
            ax.bar(xs, ys, width, yerr=es, label=m, capsize=2)
        ax.set_xticks([i + width * (len(methods) - 1) / 2 for i in range(len(tasks))])
        ax.set_xticklabels([t.split("/")[-1] for t in tasks], rotation=20)
        ax.set_title(label)
        if key_ == "sr":
            ax.set_ylim(0, 1.05)
    if methods:
        axes[0].legend(fontsize=7)
    if any(r["simulated"] for r in rows):
        fig.suptitle("SIMULATED LLM (noisy-oracle)", color="red")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(out: str | Path, episodes, rejected_lines: int = 0, llm_settings: dict | None = None,
          notices: list[str] | None = None) -> list[dict]:
    """summary.json ({"rows", "incomplete", "rejected_lines", "llm_settings", "notices"}), summary.md
    and summary.png in `out`. `llm_settings`: the sampling values the backend used (temperature,
    max_tokens, top_p; None: the backend's or server's own default, or not used by a simulated LLM).
    `notices`: lines every reader must see (a critic below its quality gate, thresholds calibrated on
    the evaluated seeds), at the top of summary.md."""
    out = Path(out)
    episodes = list(episodes)
    rows = summarize(episodes)
    bad = incomplete(episodes)
    jsonio.save_json(out / "summary.json", {"rows": rows, "incomplete": bad, "incomplete_episodes": len(bad),
                                            "rejected_lines": rejected_lines, "llm_settings": llm_settings,
                                            "notices": list(notices or ())})
    (out / "summary.md").write_text(markdown(rows, bad, rejected_lines, notices))
    figure(rows, out / "summary.png")
    return rows


def _disturbance(n) -> str:
    """The paper's n: the steps executed before the reset; n = 0 resets nothing (its baseline)."""
    if n is None:
        return ""
    return " (n = 0: no reset)" if n == 0 else f" (reset at step {n})"

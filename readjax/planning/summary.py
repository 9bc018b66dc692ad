"""Episodes -> per task and method SR / ES / NQ / tokens (mean and standard error over seeds),
as `summary.json`, a paper-style `summary.md` table and the `summary.png` bar figure."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

METRICS = ("success", "es", "nq", "prompt_tokens", "completion_tokens", "cache_hits", "failed_queries")


def _mean_se(xs: list[float]) -> tuple[float, float]:
    n = len(xs)
    m = sum(xs) / n
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n) if n > 1 else 0.0
    return m, se


def summarize(episodes: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for ep in episodes:
        groups[(ep["task"], ep["method"], ep["llm"], ep.get("disturb_at"))].append(ep)
    rows = []
    for (task, method, llm, disturb), eps in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0]))):
        row = {"task": task, "method": method, "llm": llm, "simulated": any(e["simulated"] for e in eps),
               "disturb_at": disturb, "seeds": len(eps)}
        for k in METRICS:
            m, se = _mean_se([float(e[k]) for e in eps])
            name = "sr" if k == "success" else k
            row[name], row[name + "_se"] = m, se
        rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = []
    sim = any(r["simulated"] for r in rows)
    if sim:
        lines.append("**SIMULATED LLM (noisy-oracle): not a language model's result.**\n")
    lines += ["| task | method | LLM | seeds | SR | ES | NQ | tokens (prompt+completion) | cache hits |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        task = r["task"] + (f" (reset at step {r['disturb_at']})" if r["disturb_at"] is not None else "")
        lines.append(f"| {task} | {r['method']} | {r['llm']} | {r['seeds']} | {r['sr']:.2f} ± {r['sr_se']:.2f} | "
                     f"{r['es']:.2f} ± {r['es_se']:.2f} | {r['nq']:.2f} ± {r['nq_se']:.2f} | "
                     f"{r['prompt_tokens'] + r['completion_tokens']:,.0f} | {r['cache_hits']:.1f} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], path: str | Path) -> None:
    """SR, ES and NQ bars per method, grouped by task (the paper's figure layout)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(4 + 1.2 * len(tasks) * len(methods) ** 0.5 * 3, 3.6))
    width = 0.8 / max(len(methods), 1)
    for ax, (key, label) in zip(axes, [("sr", "SR"), ("es", "ES"), ("nq", "NQ")]):
        for j, m in enumerate(methods):
            xs, ys, es = [], [], []
            for i, task in enumerate(tasks):
                r = next((r for r in rows if r["task"] == task and r["method"] == m and r["disturb_at"] is None), None)
                if r:
                    xs.append(i + j * width), ys.append(r[key]), es.append(r[key + "_se"])
            ax.bar(xs, ys, width, yerr=es, label=m, capsize=2)
        ax.set_xticks([i + width * (len(methods) - 1) / 2 for i in range(len(tasks))])
        ax.set_xticklabels([t.split("/")[-1] for t in tasks], rotation=20)
        ax.set_title(label)
        if key == "sr":
            ax.set_ylim(0, 1.05)
    axes[0].legend(fontsize=7)
    if any(r["simulated"] for r in rows):
        fig.suptitle("SIMULATED LLM (noisy-oracle)", color="red")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(out: str | Path, episodes: list[dict]) -> list[dict]:
    out = Path(out)
    rows = summarize(episodes)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps({"rows": rows}, indent=2))
    tmp.replace(out / "summary.json")
    (out / "summary.md").write_text(markdown(rows))
    figure(rows, out / "summary.png")
    return rows

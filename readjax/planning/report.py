"""The HTML report of an evaluation: one self-contained page (inline CSS and JS, images as data:
URIs) with the summary tables and figures, then every episode step by step.

`ReportConfig` is `python -m experiments.report`'s config (that command's docstring says what the
page shows) and `run(cfg)` writes the page; `build(cfg)` gives its HTML. Per episode a drill-down:
each step's state text (`env.describe` of the re-simulated state, `readjax.planning.replay`), every
LLM answer and the feedback turn sent back, the critic's score and the threshold for each proposal,
the verdicts, the executed action; the first `replays` episodes also get their animation. Every
text from the log is escaped: LLM answers are arbitrary.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import re
import sys
from pathlib import Path
from typing import Annotated, Optional

import tyro

from readjax.config import arg, lazy_import, validate
from readjax.errors import UserError
from readjax.planning import episode_log, replay

# Imported at its first use: it imports jax (readjax.envs), which --help does not need.
replay_animation = lazy_import("readjax.planning.replay_animation")

MAX_DEPTH = 3            # run folders are found this deep below OUT (reproduce: OUT/TABLE/RUN)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    """Write OUT/report.html: summary tables, figures and a drill-down of every episode."""

    run: tyro.conf.Positional[Annotated[str, tyro.conf.arg(metavar="RUN")]] = arg(help="the evaluate --out folder, or a reproduce table folder (the first word)")
    out: Optional[str] = arg(None, help="the page; default RUN/report.html")
    replays: int = arg(3, lo=0, help="embed the replay animation of the first N episodes (0: none)")
    task: tuple[str, ...] = arg((), help="only these tasks (default: all)")
    method: tuple[str, ...] = arg((), help="only these methods (default: all)")
    max_episodes: int = arg(500, lo=1, help="drill-downs at the most (the summary counts all)")
    state_text: bool = arg(True, help="re-simulate each episode for its state texts and the log check")
    atol: float = arg(1e-4, lo=0.0, help="absolute tolerance of the replay's feature check")
    fps: float = arg(1.0, lo=0.05, hi=60.0, help="steps per second of the embedded animations")
    skip_bad_lines: bool = arg(False, help="leave malformed lines of episodes.jsonl out instead of failing")

    def __post_init__(self):
        validate(self)


# ------------------------------------------------------------------ finding the runs
def run_folders(root: Path) -> list[Path]:
    """`root` when it holds episodes.jsonl, and every folder below it (MAX_DEPTH deep) that does."""
    found = [root] if (root / episode_log.EPISODES).is_file() else []
    for depth in range(1, MAX_DEPTH + 1):
        found += sorted(p.parent for p in root.glob("/".join(["*"] * depth) + "/" + episode_log.EPISODES)
                        if "replays" not in p.parts)
    return found


# ------------------------------------------------------------------ small html pieces
def esc(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def data_uri(path_or_bytes, mime: str) -> str:
    raw = path_or_bytes if isinstance(path_or_bytes, bytes) else Path(path_or_bytes).read_bytes()
    return f"data:{mime};base64,{base64.b64encode(raw).decode()}"


def _inline(text: str) -> str:
    """Escaped text with markdown's **bold** and `code`."""
    t = esc(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def markdown_html(md: str) -> str:
    """The markdown the commands write (tables, headings, bold, paragraphs) as HTML."""
    out, table = [], []

    def flush():
        if table:
            rows = [r for r in table if not re.fullmatch(r"\|?(\s*:?-+:?\s*\|)+\s*:?-*:?\s*", r)]
            cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
            head, body = cells[0], cells[1:]
            out.append('<table class="summary"><thead><tr>' + "".join(f"<th>{_inline(c)}</th>" for c in head)
                       + "</tr></thead><tbody>" + "".join(
                           "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
                       + "</tbody></table>")
            table.clear()

    for line in md.splitlines():
        if line.lstrip().startswith("|"):
            table.append(line)
            continue
        flush()
        if not line.strip():
            continue
        m = re.match(r"(#{1,4})\s+(.*)", line)
        if m:
            n = min(len(m.group(1)) + 2, 6)
            out.append(f"<h{n}>{_inline(m.group(2))}</h{n}>")
        else:
            out.append(f"<p>{_inline(line)}</p>")
    flush()
    return "\n".join(out)


def _num(x, spec=".4f") -> str:
    return "" if x is None else format(x, spec)


CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;max-width:1200px;padding:16px 24px;color:#1d1d1f;background:#fbfbf8}
h1{font-size:22px;margin:4px 0 8px} h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #ddd}
h3{font-size:15px;margin:18px 0 6px}
.banner{background:#fde2e1;color:#8a1111;border:1px solid #e9a9a6;padding:6px 10px;border-radius:4px;font-weight:600}
.warn{background:#fff4d6;border:1px solid #e8cf86;padding:6px 10px;border-radius:4px}
table{border-collapse:collapse;margin:8px 0;font-size:13px} th,td{border:1px solid #d6d6d0;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#efefe9} table.summary td{white-space:nowrap}
img.fig{max-width:100%;border:1px solid #ddd;background:#fff} img.anim{max-width:100%;border:1px solid #ccc}
details{margin:4px 0;border:1px solid #e1e1da;border-radius:4px;background:#fff;padding:2px 8px}
details>summary{cursor:pointer;padding:3px 0} details.step{background:#fdfdfb}
pre{white-space:pre-wrap;word-break:break-word;background:#f4f4ef;padding:6px 8px;border-radius:3px;margin:4px 0;font-size:12.5px}
.ok{color:#1f7a34;font-weight:600} .bad{color:#b3261e;font-weight:600} .muted{color:#6b6b66}
.v-accepted{background:#e3f4e6} .v-advantage{background:#fde8e6} .v-physics{background:#fdeedc} .v-parse{background:#f1e6fb}
.v-failed{background:#eee} .tools{margin:8px 0} .tools button{margin-right:6px} .tools input{width:260px}
"""

JS = """
(function(){
  function all(open){document.querySelectorAll('details').forEach(function(d){d.open=open;});}
  var e=document.getElementById('expand'), c=document.getElementById('collapse'), f=document.getElementById('filter');
  if(e){e.addEventListener('click',function(){all(true);});}
  if(c){c.addEventListener('click',function(){all(false);});}
  if(f){f.addEventListener('input',function(){
    var q=f.value.toLowerCase();
    document.querySelectorAll('details.episode').forEach(function(d){
      d.style.display=(d.getAttribute('data-key').indexOf(q)>=0)?'':'none';});
  });}
})();
"""


# ------------------------------------------------------------------ sections
def summary_section(root: Path, folder: Path, records: list[dict]) -> str:
    """The run's summary.md (or one made from its records) and summary.png."""
    from readjax.planning import summary
    parts = []
    md = folder / "summary.md"
    parts.append(markdown_html(md.read_text() if md.is_file() else summary.markdown(summary.summarize(records))))
    png = folder / "summary.png"
    if png.is_file():
        parts.append(f'<img class="fig" alt="summary figure of {esc(folder.name)}" src="{data_uri(png, "image/png")}">')
    return "\n".join(parts)


def proposals_table(props: list[dict]) -> str:
    if not props:
        return '<p class="muted">no LLM query at this step</p>'
    rows = []
    for p in props:
        answer = f'<details><summary>answer ({len(p["response"])} chars)</summary><pre>{esc(p["response"])}</pre></details>'
        fb = (f'<details><summary>feedback sent back</summary><pre>{esc(p["feedback"])}</pre></details>'
              if p["feedback"] else "")
        th = "" if p["threshold"] is None else f'{p["threshold"]:.4g}'
        rows.append(
            f'<tr class="v-{esc(p["verdict"])}"><td>{p["index"] + 1}</td><td>{esc(p["kind"])}</td>'
            f'<td>{esc(p["agent"] or "joint")}</td><td>{esc(p["action"] or "(none parsed)")}</td>'
            f'<td>{_num(p["score"])}</td><td>{th}</td>'
            f'<td><b>{esc(p["verdict"])}</b>{" · executed" if p["executed"] else ""}</td><td>{esc(p["reason"])}</td>'
            f'<td>{p["tokens"]}{" · cached" if p["cached"] else ""}</td><td>{answer}{fb}</td></tr>')
    return ('<table class="props"><thead><tr><th>#</th><th>kind</th><th>asked</th><th>proposal</th><th>score</th>'
            '<th>threshold</th><th>verdict</th><th>why</th><th>tokens</th><th>LLM answer</th></tr></thead><tbody>'
            + "".join(rows) + "</tbody></table>")


def step_html(env, rec: dict, s: dict, alpha, rstep) -> str:
    """One step's drill-down: state text, proposals with verdicts, the executed action."""
    props = rstep.proposals if rstep is not None else replay.verdicts(env, s, rec["method"], alpha)
    joint = replay.joint_text(env, s["joint_action"])
    scores = s.get("executed_scores") or {}
    score = ", ".join(f"{'' if a == 'joint' else a + ' '}{_num(v)}" for a, v in scores.items()) or "unscored"
    flags = []
    if rstep is not None and rstep.reset_before:
        flags.append('<span class="bad">environment reset to its start state before this step</span>')
    if rstep is not None and not rstep.features_match:
        flags.append(f'<span class="bad">replay diverges from the log here (max |feature diff| {rstep.max_diff:.3g})</span>')
    state = (f"<pre>{esc(rstep.state_text)}</pre>" if rstep is not None
             else '<p class="muted">state text not shown (--state-text false or not replayable)</p>')
    head = (f't = {s["t"]} · {esc(joint)} · reward {s.get("reward", 0):g} · score {esc(score)} · '
            + ('<span class="ok">accepted</span>' if s.get("accepted") else '<span class="bad">nothing passed</span>')
            + f' · {len(props)} quer{"y" if len(props) == 1 else "ies"}')
    return (f'<details class="step" data-step="{s["t"]}"><summary>{head}</summary>'
            + ("<p>" + " · ".join(flags) + "</p>" if flags else "")
            + f"<h4>State text (what the planner saw)</h4>{state}"
            + f"<h4>Proposals</h4>{proposals_table(props)}"
            + f"<p><b>Executed:</b> {esc(joint)} (joint action {esc(s['joint_action'])})</p></details>")


def episode_html(env, rec: dict, alpha, rep, gif: bytes | None, note: str | None) -> str:
    key = f"{rec['task']} {rec['method']} seed {rec['seed']}" + (
        f" disturb {rec['disturb_at']}" if rec.get("disturb_at") is not None else "")
    outcome = '<span class="ok">success</span>' if rec["success"] else '<span class="bad">not solved</span>'
    check = ("" if rep is None else
             f' · <span class="{"ok" if rep.matches else "bad"}">{"replay matches" if rep.matches else "replay DIVERGES"}</span>')
    head = (f"{esc(rec['task'])} · {esc(rec['method'])} · seed {rec['seed']}"
            + (f" · disturb at {rec['disturb_at']}" if rec.get("disturb_at") is not None else "")
            + f" · {outcome} · ES {rec['es']} · NQ {rec['nq']}{check}")
    meta = (f"<table><tr><th>LLM</th><td>{esc(rec['llm'])}{' (SIMULATED)' if rec.get('simulated') else ''}</td>"
            f"<th>steps</th><td>{rec.get('steps_executed', len(rec['steps']))}</td>"
            f"<th>tokens</th><td>{rec['prompt_tokens'] + rec['completion_tokens']:,}</td>"
            f"<th>parse errors</th><td>{rec['parse_errors']}</td><th>failed queries</th><td>{rec['failed_queries']}</td>"
            f"<th>threshold α</th><td>{esc(_alphas(alpha, rec['method']))}</td>"
            f"<th>reset at</th><td>{esc(replay.reset_step(rec))}</td></tr></table>")
    parts = [f'<details class="episode" data-key="{esc(key.lower())}"><summary>{head}</summary>', meta]
    if rep is not None:
        parts.append(f'<p class="{"ok" if rep.matches else "bad"}">{esc(rep.verdict())}</p>')
    if note:
        parts.append(f'<p class="muted">{esc(note)}</p>')
    if gif:
        parts.append(f'<img class="anim" alt="replay of {esc(key)}" src="{data_uri(gif, "image/gif")}">')
    rsteps = {st.t: st for st in rep.steps} if rep is not None else {}
    parts += [step_html(env, rec, s, alpha, rsteps.get(int(s["t"]))) for s in rec["steps"]]
    if rep is not None:
        parts.append(f"<h4>Final state</h4><pre>{esc(rep.final_text)}</pre>")
    parts.append("</details>")
    return "\n".join(parts)


def _alphas(alpha: dict, method: str) -> str:
    if not alpha or not method.startswith("read"):
        return "n/a"
    if method.endswith("-single"):
        return "scores do not gate (single-step)"
    text = ", ".join(f"{'joint' if who is None else who} {a:g}" for who, a in alpha.items())
    return text + " at the start of each refinement; relaxes after each low score"


def _gif_bytes(rep, fps: float) -> bytes:
    import tempfile
    fr, weights = replay_animation.frames(rep)
    with tempfile.TemporaryDirectory() as d:
        path = replay_animation.save(fr, weights, Path(d) / "replay.gif", fps)
        return path.read_bytes()


# ------------------------------------------------------------------ the page
def find_runs(root: Path) -> tuple[list[Path], Path]:
    """The run folders of `root` and its table.md (a reproduce table folder's), refusing a `root`
    that holds neither."""
    if not root.is_dir():
        raise UserError(f"{root} is not a folder: pass the --out folder of python -m experiments.evaluate "
                        "(or a reproduce table folder)")
    folders = run_folders(root)
    table_md = root / "table.md"
    if not folders and not table_md.is_file():
        raise UserError(f"{root} holds no episodes.jsonl (nor below it) and no table.md: pass the --out folder "
                        "of python -m experiments.evaluate")
    return folders, table_md


def head_html(root: Path, runs: list, notes: list[str], table_md: Path) -> list[str]:
    """The page's title, the SIMULATED banner, the log's warnings and the summary section."""
    simulated = any(r.get("simulated") for _, recs in runs for r in recs)
    body = [f"<h1>readjax report: {esc(root.resolve().name)}</h1>",
            f'<p class="muted">{esc(root.resolve())}</p>']
    if simulated:
        sims = [f.relative_to(root).as_posix() or "." for f, recs in runs if any(r.get("simulated") for r in recs)]
        which = "these episodes are" if len(sims) == len(runs) else f"the episodes in {esc(', '.join(sims))} are"
        body.append(f'<p class="banner">SIMULATED LLM (noisy-oracle): {which} not a language model\'s result.</p>')
    body += [f'<p class="warn">{esc(n)}</p>' for n in notes]
    body.append("<h2>Summary</h2>")
    if table_md.is_file():
        body.append(markdown_html(table_md.read_text()))
        if (root / "table.png").is_file():
            body.append(f'<img class="fig" alt="table figure" src="{data_uri(root / "table.png", "image/png")}">')
    for f, recs in runs:
        if len(runs) > 1 or table_md.is_file():
            body.append(f"<h3>{esc(f.relative_to(root).as_posix() or '.')}</h3>")
        body.append(summary_section(root, f, recs))
    return body


def drilldown(cfg: ReportConfig, folder: Path, rec: dict, env, animate: bool, counts: dict) -> str:
    """One episode's drill-down, re-simulated for its state texts (and animated) as `cfg` asks;
    `counts` gains its replay and divergence."""
    alpha = replay.run_alpha(folder, rec["task"])
    rep, gif, note = None, None, None
    if cfg.state_text or animate:
        try:
            rep = replay.replay(env, rec, alpha, cfg.atol, render=animate)
        except UserError as e:
            note = str(e)
    if rep is not None:
        counts["diverged"] += not rep.matches
        if animate:
            gif = _gif_bytes(rep, cfg.fps)
            counts["replays"] += 1
            note = rep.render_note
    return episode_html(env, rec, alpha, rep, gif, note)


def episodes_html(cfg: ReportConfig, root: Path, runs: list) -> tuple[list[str], dict]:
    """The episodes section (the latest record of each, filtered by --task / --method, at most
    --max-episodes) and its counts (episodes, replays, divergences)."""
    from readjax.planning import summary
    body = ['<h2>Episodes</h2><div class="tools"><button id="expand" type="button">expand all</button>'
            '<button id="collapse" type="button">collapse all</button>'
            '<input id="filter" type="search" placeholder="filter: task, method, seed ..."></div>']
    envs: dict = {}
    counts = {"episodes": 0, "replays": 0, "diverged": 0}
    for f, recs in runs:
        chosen = [r for r in summary.latest(recs) if (not cfg.task or r["task"] in cfg.task)
                  and (not cfg.method or r["method"] in cfg.method)]
        if len(runs) > 1:
            body.append(f"<h3>{esc(f.relative_to(root).as_posix() or '.')}</h3>")
        for rec in chosen:
            if counts["episodes"] >= cfg.max_episodes:
                body.append(f'<p class="warn">only the first {cfg.max_episodes} episodes are shown (--max-episodes)</p>')
                break
            key = (rec["task"], bool(rec.get("arms", False)))
            env = envs.get(key) or envs.setdefault(key, replay.record_task(rec))
            body.append(drilldown(cfg, f, rec, env, counts["episodes"] < cfg.replays, counts))
            counts["episodes"] += 1
    return body, counts


def build(cfg: ReportConfig, warn=None) -> tuple[str, dict]:
    """The page's HTML and counts (episodes, replays, divergences)."""
    root = Path(cfg.run)
    folders, table_md = find_runs(root)
    notes: list[str] = []
    say = lambda text: (notes.append(text), warn and warn(text))
    runs = [(f, replay.read_log(f, cfg.skip_bad_lines, say)) for f in folders]
    body = head_html(root, runs, notes, table_md)
    episodes, counts = episodes_html(cfg, root, runs)
    body += episodes
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>readjax report: {esc(root.resolve().name)}</title>"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + f"\n<script>{JS}</script>\n</body></html>\n")
    return page, counts


def run(cfg: ReportConfig) -> Path:
    """Write the page of `cfg.run` to --out (default RUN/report.html; atomically) and say so; its path."""
    from readjax import compilation_cache
    compilation_cache.enable()
    page, counts = build(cfg, warn=lambda text: print(f"warning: {text}", file=sys.stderr))
    out = Path(cfg.out) if cfg.out else Path(cfg.run) / "report.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    print(f"wrote {out} ({len(page) / 1e6:.1f} MB: {counts['episodes']} episodes, {counts['replays']} animations"
          + (f", {counts['diverged']} replay(s) DIVERGE from the log" if counts["diverged"] else "") + ")")
    return out

"""Replay a logged episode: re-simulate it from its seed and joint actions, check it against the
log, and give every step's state text, proposals with their verdicts, caption and frames.

Why re-simulate rather than store images: the log stays small, and the replay doubles as a check
that the log is what the simulator does. The episode starts where `episode.run_episode` started it
(`env.reset(key(seed))`), goes back to that state at the logged `reset_at`
(`episode.reset_to_start`, the disturbance test) and executes the logged joint actions with the
task's own single-environment step (`compiled(env).step_one`). Before each step the replayed
features must equal the logged ones within `atol` (absolute; the log rounds them to 6 decimals);
every mismatch is in `Replay.problems`.

The verdict of each proposal of a step (`verdicts`): accepted, or rejected for its advantage
(score <= the threshold alpha then in force), physics (RoCo's verification) or parse, or a failed
query. Random-start episodes (the critic's LLM-policy data, `"start": "random"`) cannot be
replayed: the record does not hold their start state. The animation of a replay:
`readjax.planning.replay_animation`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np

from readjax.config import lazy_import
from readjax.errors import UserError
from readjax.planning import episode_log, summary
from readjax.planning.episode_log import EPISODES

# Imported at its first use: it imports jax (seconds), which a command's --help does not need.
prompts = lazy_import("readjax.planning.prompts")


# ------------------------------------------------------------------ the log
def read_log(folder: str | Path, skip_bad_lines: bool = False, warn=None) -> list[dict]:
    """Every episode record of folder/episodes.jsonl. A malformed line (cut short by a crash, not
    JSON, not an episode record) is a UserError naming it, or with `skip_bad_lines` is left out
    (`warn(text)` is told)."""
    folder = Path(folder)
    path = folder / EPISODES
    if not folder.is_dir():
        raise UserError(f"{folder} is not a folder: pass the --out folder of python -m experiments.evaluate")
    if not path.is_file():
        raise UserError(f"{folder} holds no {EPISODES}: pass the --out folder of python -m experiments.evaluate")
    records = []
    with open(path, "rb") as fh:
        for n, raw in enumerate(fh, 1):
            if not raw.strip():
                continue
            rec, why = episode_log.parse_line(raw)
            if why is None and not raw.endswith(b"\n"):
                why = "cut short (no line end)"
            if why is None:
                records.append(rec)
                continue
            text = f"{path} line {n} is not an episode record: {why}"
            if not skip_bad_lines:
                raise UserError(f"{text} (a crash mid-write? rerunning the evaluate command sets such lines aside); "
                                "pass --skip-bad-lines true to leave it out")
            if warn:
                warn(text)
    return records


def find(records: list[dict], task: str, method: str, seed: int, disturb_at: int | None = None,
         llm: str | None = None) -> dict:
    """The record of one episode (the last complete one of its key, as the summary counts); a
    UserError listing what the log holds when there is none or several keys match."""
    pick = [r for r in records if r["task"] == task and r["method"] == method and int(r["seed"]) == seed
            and (disturb_at is None or r.get("disturb_at") == disturb_at) and (llm is None or r["llm"] == llm)]
    if not pick:
        have = sorted({(r["task"], r["method"]) for r in records})
        seeds = sorted({int(r["seed"]) for r in records if r["task"] == task and r["method"] == method})
        if seeds:
            raise UserError(f"no episode of {task} / {method} with seed {seed}"
                            + (f", disturb_at {disturb_at}" if disturb_at is not None else "")
                            + (f", llm {llm}" if llm else "") + f" in the log; its seeds: {_ranges(seeds)}")
        raise UserError(f"no episode of {task} / {method} in the log; it holds: "
                        + ", ".join(f"{t} / {m}" for t, m in have) if have else "the log holds no episodes")
    keys = {(r.get("disturb_at"), r["llm"]) for r in pick}
    if len(keys) > 1:
        raise UserError(f"{len(keys)} episodes of {task} / {method} seed {seed} in the log: pass --disturb-at "
                        f"and/or --llm (they have " + "; ".join(f"disturb_at {d}, llm {m}" for d, m in sorted(keys, key=str))
                        + ")")
    return summary.latest(pick)[-1]


def _ranges(xs: list[int]) -> str:
    parts, start = [], None
    for i, x in enumerate(xs):
        if start is None:
            start = x
        if i + 1 == len(xs) or xs[i + 1] != x + 1:
            parts.append(str(start) if start == x else f"{start}-{x}")
            start = None
    return ", ".join(parts)


def run_alpha(folder: str | Path, task: str) -> dict:
    """ReAd's starting thresholds for `task` in this run (run.json "alpha"): {None: the joint
    score's, agent name: ReAd-S's local one of that agent where recorded}; {} when not recorded."""
    try:
        entry = json.loads((Path(folder) / "run.json").read_text())["alpha"][task]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    out = {}
    for who, e in [(None, entry), *((entry.get("local") or {}).items() if isinstance(entry, dict) else ())]:
        a = e.get("alpha") if isinstance(e, dict) else None
        if isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a):
            out[who] = float(a)
    return out


def _start_alpha(alpha, agent: str | None) -> float | None:
    """The threshold a refinement of `agent`'s action (None: the joint plan) starts from."""
    if not isinstance(alpha, dict):
        return alpha
    return alpha.get(agent, alpha.get(None))


# ------------------------------------------------------------------ verdicts
def relax(alpha: float) -> float:
    from readjax.planning.planner import relax as _relax
    return _relax(alpha)


def _action_text(env, response: str, agent) -> str | None:
    """What a parsed answer proposes, as text (None when it does not parse)."""
    try:
        a = env.parse(response, agent)
    except Exception:
        return None
    if agent is None:
        return joint_text(env, a)
    return f"{env.agents[agent]} {env.action_names(agent)[int(a)]}"


def joint_text(env, joint) -> str:
    """A joint action as one short line: "Agent0 west, Agent1 interact"."""
    return ", ".join(f"{env.agents[i]} {env.action_names(i)[int(a)]}" for i, a in enumerate(joint))


def _plan_line(env, response: str) -> str:
    """RoCo's physical feedback quotes a dialog's plan as `prompts.plan_line`, not the answer."""
    try:
        return prompts.plan_line(env, env.parse(response))
    except Exception:
        return ""


def _physics_lines(feedback: str, previous: str) -> str:
    """The violation lines of RoCo's physical feedback (between the previous plan and 'Re-plan')."""
    body = feedback[len(prompts.PHYSICS_HEADER):]
    i = body.find(previous) if previous else -1
    if i >= 0:
        body = body[i + len(previous):]
    body = body.split("\nRe-plan:")[0]
    return " ".join(body.replace("Your previous plan:", "").split()) or "failed RoCo's physical check"


def _threshold_in(feedback: str) -> float | None:
    m = re.search(r"advantage score over (-?[0-9.eE+-]+)!", feedback)
    try:
        return float(m.group(1)) if m else None
    except ValueError:
        return None


def verdicts(env, step: dict, method: str, alpha: dict | float | None) -> list[dict]:
    """Every query of a logged step with what became of it: "accepted", "advantage" (score not above
    the threshold then in force), "physics", "parse", "failed" (server), "proposed" (a RoCo dialog
    turn), "reflection"; `executed` marks the one whose action ran (the accepted proposal, or the
    fallback when none passed). Each item: index, kind, agent (name or None), response, action
    (parsed text or None), verdict, reason, score, threshold, feedback (the turn sent back),
    executed, tokens, seconds, cached.

    A query's logged `verdict` and `threshold` (refine.refine writes them) decide where present;
    older records are read as `refine.refine` wrote them: each proposal that did not pass appended one
    feedback turn (in order; an advantage or physics turn quotes the answer, and its threshold),
    and alpha starts from the run's threshold (`run_alpha`: the joint one, or ReAd-S's agent's own)
    at each refinement (per step; per agent for ReAd-S, whose queries name their agent) and relaxes
    after each low score (`planner.relax`)."""
    feedback = list(step.get("feedback") or [])
    gating = method.startswith("read") and not method.endswith("-single")
    out, fb, group, cur = [], 0, object(), None
    for i, q in enumerate(step.get("queries") or []):
        agent = q.get("agent")
        if agent != group:
            group, cur = agent, _start_alpha(alpha, None if agent is None else env.agents[agent])
        item = _query_item(env, i, q, cur if gating and q.get("score") is not None else None)
        nxt = feedback[fb] if fb < len(feedback) else ""
        if item["kind"] == "reflect":
            item.update(verdict="reflection", reason="self-reflection after a failed check")
        elif q.get("error"):
            item.update(verdict="failed", reason=f"the query failed: {' '.join(str(q['error']).split())}")
            fb, item["feedback"] = fb + 1, nxt or None
        elif q.get("parse_error"):
            item.update(verdict="parse", reason=str(q["parse_error"]))
            fb, item["feedback"] = fb + 1, nxt or None
        else:
            used, cur = _judge_parsed(env, item, agent, nxt, gating, cur)
            fb += used
        if q.get("verdict"):        # logged by refine.refine (records since 2026-12-17): the record decides
            if q["verdict"] != item["verdict"]:
                item.update(verdict=q["verdict"], reason=f"{q['verdict']} (as logged)")
            if "threshold" in q:
                item["threshold"] = q["threshold"]
        out.append(item)
    _mark_executed(env, step, out)
    return out


def _query_item(env, i: int, q: dict, threshold) -> dict:
    """A logged query as `verdicts` reports it, before its verdict."""
    agent = q.get("agent")
    return {"index": i, "kind": q.get("kind", "plan"), "agent": None if agent is None else env.agents[agent],
            "response": q.get("response") or "", "action": None, "verdict": None, "reason": "",
            "score": q.get("score"), "threshold": threshold, "feedback": None, "executed": False,
            "tokens": (q.get("prompt_tokens") or 0) + (q.get("completion_tokens") or 0),
            "seconds": q.get("seconds"), "cached": bool(q.get("cached"))}


def _judge_parsed(env, item: dict, agent, nxt: str, gating: bool, cur) -> tuple[int, object]:
    """The verdict of a query whose answer parsed, read from the next feedback turn `nxt` (an
    advantage or physics turn that quotes the answer, or none): `item` updated; returns (feedback
    turns used, the threshold in force after it: relaxed after a low score)."""
    response, kind = item["response"], item["kind"]
    item["action"] = _action_text(env, response, agent if kind != "dialog" else None)
    quoted = [s for s in (response.strip(), _plan_line(env, response) if kind == "dialog" else "") if s]
    mentions = any(s in nxt for s in quoted)
    score, s_text = item["score"], "" if item["score"] is None else f"score {item['score']:.4f}"
    if nxt.startswith(prompts.ADVANTAGE_HEADER) and mentions and "too low" in nxt:
        th = _threshold_in(nxt)
        th = th if th is not None else cur
        item.update(verdict="advantage", threshold=th, feedback=nxt,
                    reason=f"{s_text} is not above the threshold {_g(th)}")
        return 1, (relax(cur) if cur is not None else None)
    if nxt.startswith(prompts.PHYSICS_HEADER) and mentions:
        item.update(verdict="physics", feedback=nxt,
                    reason=_physics_lines(nxt, response.strip() if response.strip() in nxt else _plan_line(env, response)))
        return 1, cur
    if kind == "dialog":
        item.update(verdict="proposed", reason="dialog turn")
    else:
        why = (f"{s_text} > threshold {_g(cur)}" if gating and score is not None and cur is not None
               else f"{s_text} (scores do not gate: single-step)" if score is not None
               else "parsed and passed the physical check")
        item.update(verdict="accepted", reason=why)
    return 0, cur


def _mark_executed(env, step: dict, items: list[dict]) -> None:
    """Flag the proposal(s) whose action was executed: the accepted ones, else the fallback (the
    best-scoring proposal of each refinement, or the last one parsed when unscored)."""
    executed = joint_text(env, step["joint_action"])
    for it in items:
        if it["verdict"] == "accepted":
            it["executed"] = True
    groups: dict = {}
    for it in items:
        if it["action"] is not None:       # a RoCo dialog proposes joint plans, whoever speaks
            groups.setdefault(None if it["kind"] == "dialog" else it["agent"], []).append(it)
    scores = step.get("executed_scores") or {}
    for agent, its in groups.items():
        if any(it["executed"] for it in its):
            continue
        if its[-1]["kind"] == "dialog":
            pick = next((it for it in reversed(its) if it["action"] == executed), None)
            if pick is not None:
                pick["executed"] = True
                if step.get("accepted"):
                    pick.update(verdict="accepted", reason="the dialog's plan passed the physical check")
                else:
                    pick["reason"] += " — executed anyway: the last plan (none passed the physical check)"
            continue
        want = scores.get("joint" if agent is None else agent)
        pick = next((it for it in its if want is not None and it["score"] == want), its[-1])
        pick["executed"] = True
        if pick["verdict"] != "accepted":
            pick["reason"] += " — executed anyway: " + ("the best-scoring proposal (none passed)"
                                                       if want is not None else "the last proposal")


def _g(x) -> str:
    return "unknown" if x is None else f"{x:.4g}"


# ------------------------------------------------------------------ re-simulation
@dataclasses.dataclass
class StepReplay:
    """One logged step as replayed: the state the planner saw, what it proposed and did."""
    t: int
    state_text: str
    joint_text: str
    reward: float              # replayed
    logged_reward: float
    accepted: bool
    reset_before: bool         # the environment went back to the start state before this step
    features_match: bool
    max_diff: float            # max |replayed - logged| over the features (inf: shapes differ)
    worst_feature: int | None
    proposals: list[dict]
    executed_scores: dict
    caption: list[str] = dataclasses.field(default_factory=list)
    frames: list = dataclasses.field(default_factory=list, repr=False)


@dataclasses.dataclass
class Replay:
    record: dict
    alpha: dict | float | None
    atol: float
    steps: list[StepReplay]
    final_text: str
    final_frames: list = dataclasses.field(default_factory=list, repr=False)
    success: bool = False                  # the replay's own outcome
    render_note: str | None = None         # why there are no simulator images
    problems: list[str] = dataclasses.field(default_factory=list)   # every mismatch with the log

    @property
    def matches(self) -> bool:
        return not self.problems

    @property
    def first_divergent_step(self) -> int | None:
        return next((s.t for s in self.steps if not s.features_match), None)

    def verdict(self) -> str:
        """One line: whether the replay matched the log, and where it first did not."""
        n = len(self.steps)
        if self.matches:
            return f"replay matches the log: features equal at all {n} steps (atol {self.atol:g}), rewards and outcome equal"
        return f"replay DIVERGES from the log: {self.problems[0]}" + (
            f" (and {len(self.problems) - 1} more mismatch(es))" if len(self.problems) > 1 else "")


def start_state(env, record: dict):
    """The state `episode.run_episode` started this episode in."""
    import jax
    if record.get("start", "reset") != "reset":
        raise UserError(f"episode {record['task']} / {record['method']} seed {record['seed']} began in a random "
                        "start state (the critic's LLM-policy data) that the log does not hold: it cannot be replayed")
    return env.reset(jax.random.key(int(record["seed"])))


def reset_step(record: dict) -> int | None:
    """The step before which the environment was reset (the record's reset_at; older records: disturb_at >= 1)."""
    if "reset_at" in record:
        return record["reset_at"]
    d = record.get("disturb_at")
    return d if d else None


def record_task(record: dict):
    """The task an episode record was run on: with its robot arms when the record says so
    (`evaluate --arms true`), where a proposal the arms refused would otherwise replay as executed."""
    import readjax.envs
    return readjax.envs.make_task(record["task"], arms=bool(record.get("arms", False)))


def replay(env, record: dict, alpha: dict | float | None = None, atol: float = 1e-4, render: bool = True,
           motion: int = 0, warn=None) -> Replay:
    """Re-simulate `record` in `env` (see the module docstring); frames are rendered when `render`
    (text-only when offscreen GL is missing: `render_note` says why)."""
    from readjax.envs.compiled import compiled
    from readjax.planning import episode
    fns = compiled(env)
    state = initial = start_state(env, record)
    reset_at = reset_step(record)
    method = record["method"]
    out = Replay(record, alpha, atol, [], "")
    drawer = _Drawer(env, render, motion and fns.host)
    if motion and not fns.host and warn:
        warn("--motion needs the host simulator (a tabletop task on a CPU): one frame per step instead")
    success = False
    logged_steps = record["steps"]
    for k, s in enumerate(logged_steps):
        t = int(s["t"])
        reset = reset_at is not None and t == reset_at
        if reset:
            state = episode.reset_to_start(initial, t)
        f = np.asarray(fns.features(state), np.float64).round(6)
        logged = np.asarray([np.nan if v is None else v for v in s["features"]], np.float64)
        if f.shape != logged.shape:
            match, diff, worst = False, math.inf, None
            out.problems.append(f"step {t}: {f.size} features replayed, {logged.size} logged")
        else:
            d = np.abs(f - logged)
            d = np.where(np.isnan(f) & np.isnan(logged), 0.0, np.where(np.isnan(d), np.inf, d))
            worst = int(np.argmax(d)) if d.size else None
            diff = float(d.max()) if d.size else 0.0
            match = bool(np.all(d <= atol))
            if not match:
                bad = np.flatnonzero(d > atol)
                out.problems.append(f"step {t}: {bad.size} feature(s) differ, first index {int(bad[0])} "
                                    f"(replayed {f[bad[0]]:g}, logged {logged[bad[0]]:g}); max |diff| {diff:.3g} "
                                    f"at index {worst}, atol {atol:g}")
        joint = np.asarray(s["joint_action"], np.int32)
        sr = StepReplay(t, env.describe(state), joint_text(env, joint), 0.0, float(s.get("reward") or 0.0),
                        bool(s.get("accepted")), reset, match, diff, worst,
                        verdicts(env, s, method, alpha), dict(s.get("executed_scores") or {}))
        frames_before = drawer.frame(state)
        state, reward, done, info, motion_frames = drawer.step(fns, state, joint)
        sr.reward = float(reward)
        if not math.isclose(sr.reward, sr.logged_reward, abs_tol=max(atol, 1e-6)):
            out.problems.append(f"step {t}: reward {sr.reward:g} replayed, {sr.logged_reward:g} logged")
        sr.frames = frames_before + motion_frames
        out.steps.append(sr)
        ended = bool(info["success"]) or bool(done)
        success = success or bool(info["success"])
        if ended and k + 1 < len(logged_steps):
            out.problems.append(f"step {t}: the replayed episode ended here ({'success' if info['success'] else 'done'}), "
                                f"the log goes on for {len(logged_steps) - k - 1} more step(s)")
            break
    out.success = success
    if success != bool(record["success"]):
        out.problems.append(f"outcome: the replay {'succeeds' if success else 'fails'}, the log says "
                            f"{'success' if record['success'] else 'failure'}")
    out.final_text = env.describe(state)
    out.final_frames = drawer.frame(state)
    out.render_note = drawer.note
    for st in out.steps:
        st.caption = caption_lines(record, st, len(out.steps), alpha)
    return out


class _Drawer:
    """The simulator's images (or none: `note` says why) and the step that records motion frames."""

    def __init__(self, env, render: bool, motion: int):
        self.env, self.render, self.motion = env, render, motion
        self.note = None if render else "text-only frames (--render false)"

    def frame(self, state) -> list:
        if not self.render:
            return [None]
        try:
            return [np.asarray(self.env.render(state), np.uint8)]
        except Exception as e:           # RenderUnavailable, or a task without images
            self.render, self.note = False, f"no simulator images: {' '.join(str(e).split())}"
            return [None]

    def step(self, fns, state, joint):
        if self.render and self.motion:
            frames: list = []
            try:
                with fns.host_lock:
                    new = self.env.step_host(state, joint, frames=frames, frame_every=self.motion)
                return (*new, frames)
            except Exception as e:
                self.render, self.note = False, f"no simulator images: {' '.join(str(e).split())}"
        return (*fns.step_one(state, joint), [])


# ------------------------------------------------------------------ captions and frames
VERDICT_MARK = {"accepted": "✓", "advantage": "✗", "physics": "✗", "parse": "✗", "failed": "✗",
                "proposed": "·", "reflection": "·"}


def caption_lines(record: dict, s: StepReplay, n_steps: int, alpha) -> list[str]:
    head = (f"{record['task']} · {record['method']} · seed {record['seed']} · t = {s.t} "
            f"(step {s.t + 1} of {n_steps})"
            + (" · SIMULATED LLM" if record.get("simulated") else f" · {record['llm']}"))
    scores = s.executed_scores
    score = ("" if not scores else " · score " + ", ".join(
        f"{'' if k == 'joint' else k + ' '}{'none' if v is None else f'{v:.3f}'}" for k, v in scores.items()))
    lines = [head, f"executed: {s.joint_text} · reward {s.reward:g}{score} · "
                   + ("accepted" if s.accepted else "no proposal passed (fallback)")]
    if s.reset_before:
        lines.append("! the environment was reset to the start state before this step (disturbance)")
    if not s.features_match:
        lines.append(f"! REPLAY DIVERGES FROM THE LOG HERE (max |feature diff| {s.max_diff:.3g} at {s.worst_feature})")
    for p in s.proposals:
        who = f"{p['agent']}: " if p["agent"] and not p["action"] else ""
        what = p["action"] or "(no action parsed)"
        lines.append(f"{VERDICT_MARK.get(p['verdict'], '?')} {p['index'] + 1}. {who}{what} — {p['verdict']}: {p['reason']}")
    return lines


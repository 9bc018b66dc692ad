"""ReAd's threshold alpha for a trained critic, measured on held-out seeds, and stored in critic.json.

The library behind `python -m experiments.calibrate`. Along the expert's episodes from seeds first_seed .. first_seed + seeds - 1 (`env.reset(key(seed))`,
the expert's joint action executed until the episode ends or reaches the horizon), every state's
expert joint action and the other legal joint actions are scored with the critic's ReAd-J score
(`Critic.joint_advantages`, one batched call per state). Legal: `verify` finds no violation and
not every agent WAITs; the other actions exclude the expert's own. All legal joint actions are
scored when there are at most --max-candidates, else --max-candidates of them drawn uniformly
without replacement at each state. Which are legal is checked on every joint action when the
product of the agents' action counts is at most 65,536 (or --max-candidates), else on a uniform
sample of 16 x --max-candidates of them.

The rule: alpha is the highest number of two significant digits that lies strictly below the
expert score of ascending rank floor((1 - expert_pass) * n) (0-based, n expert scores). Since a
proposal passes when its score > alpha, at least a fraction `expert_pass` of the expert's actions
then pass (with the default 0.9 this is the expert's 10th percentile, rounded down). Why the
expert: a threshold's job is to let good plans through at once and send bad ones back; the
expert's action is the good plan the critic knows best, so the rule fixes how often a good plan is
wrongly refused (at most 1 - expert_pass) and the report shows what that costs (the fraction of
other legal actions that pass too). Rounding down keeps the number short and never refuses more.

ReAd-S scores each agent's action with a local advantage (`Critic.local_advantages`), a
quantity on another scale than the joint score, so the same rule is applied per agent as well:
along the same states, agent order[i]'s expert action given the expert's actions of the agents
before it in the critic's planning order, against every other action of that agent that RoCo's
check passes for that agent (the later agents WAIT, as in ReAd-S), gives that agent's alpha
("local" in the calibration record). Departure: the paper uses one alpha for both scores; on
sweep/Y3_G3 (docs/planning.md) the joint alpha (0.098) would refuse 58% and 44% of the expert's
own local actions (Alice, Bob) where the rule refuses 10%, and ReAd-S spent NQ 195 against
ReAd-J's 56, so ReAd-S starts each agent from its own alpha.

Held-out seeds: the default seeds start at HELD_OUT_FIRST_SEED (1000), away from evaluate's
(0, 1, ...): a threshold measured on the evaluated start states would be tuned to let the expert's
(and a simulated LLM's correct) answers through on exactly those states. The record keeps its seeds
and the kind of states (`STATE_KIND`); `overlap` finds the evaluated seeds among them, and evaluate
and reproduce refuse a critic whose calibration overlaps what they evaluate (ReAd-S's per-agent
alphas come from the same record, so the rule covers them too).

The result goes into critic.json under "calibration" (the file's other keys are kept; written
atomically, strict JSON); `python -m experiments.evaluate` then starts ReAd from this alpha unless
--threshold is given (run.json records each task's alpha and its source). Changing critic.json
changes the critic's fingerprint, so an evaluation with the calibrated critic is a new run.
"""

from __future__ import annotations

import dataclasses
import json
import math
from decimal import ROUND_FLOOR, Decimal
from pathlib import Path

import numpy as np

from readjax import jsonio
from readjax.config import arg, lazy_import, validate
from readjax.progress import bar as progress_bar

# jax and what imports it at their first use: a command's --help reads CalibrateConfig without them.
jax, jnp = lazy_import("jax"), lazy_import("jax.numpy")
score, compiled_fns = lazy_import("readjax.critic.score"), lazy_import("readjax.envs.compiled")
episode = lazy_import("readjax.planning.episode")
compilation_cache = lazy_import("readjax.compilation_cache")

PERCENTILES = (10, 25, 50, 75, 90)
HELD_OUT_FIRST_SEED = 1000     # calibration's first seed: evaluations use seeds 0, 1, ... (evaluate's default)
STATE_KIND = "expert episodes: env.reset(seed), the expert's joint action executed"
VERIFY_ALL = 65_536      # joint actions: verify every one when there are at most this many
POOL_FACTOR = 16         # else verify a uniform sample of POOL_FACTOR x --max-candidates


@dataclasses.dataclass(frozen=True)
class CalibrateConfig:
    """Measure ReAd's threshold alpha for a critic along expert episodes of held-out seeds and store it in critic.json."""

    critic: str                          # a critic directory (experiments.train_critic --out)
    seeds: int = arg(10, lo=1, hi=100_000, help="expert episodes, from seeds first_seed ...")
    first_seed: int = arg(HELD_OUT_FIRST_SEED, lo=0, help="the first expert episode's seed; the default keeps "
                          "clear of evaluate's seeds (evaluate refuses a critic calibrated on the seeds it evaluates)")
    max_candidates: int = arg(512, lo=1, hi=1_000_000, help="joint actions scored per state: all when fewer, else sampled")
    expert_pass: float = arg(0.9, lo=0.0, hi=1.0, lo_open=True, help="the fraction of expert actions that must pass")
    sample_seed: int = arg(0, lo=0, help="the seed of the candidates' sampling (when there are too many)")
    write: bool = True                   # store the result in critic.json
    progress: bool = True                # a progress bar per pass (on a terminal)

    def __post_init__(self):
        validate(self)


def round_down(x: float, digits: int = 2) -> float:
    """The largest number of `digits` significant digits strictly below `x` (0 gives -0.001)."""
    if x == 0:
        return -0.001
    d = Decimal(repr(float(x)))
    unit = Decimal(1).scaleb(d.adjusted() - digits + 1)
    a = (d / unit).to_integral_value(rounding=ROUND_FLOOR) * unit
    if a >= d:
        a -= unit
    return float(a)


def cutoff_rank(n: int, expert_pass: float) -> int:
    """The 0-based ascending rank of the expert score alpha must stay below."""
    return min(n - 1, int(math.floor((1 - expert_pass) * n + 1e-9)))


def choose_alpha(expert_scores, expert_pass: float) -> tuple[float, float]:
    """(alpha, the expert score it lies below) by the rule of the module docstring."""
    s = np.sort(np.asarray(expert_scores, np.float64))
    cut = float(s[cutoff_rank(len(s), expert_pass)])
    return round_down(cut), cut


def percentiles(x) -> dict:
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {f"p{p}": None for p in PERCENTILES} | {"min": None, "max": None, "n": 0}
    return ({f"p{p}": float(np.percentile(x, p)) for p in PERCENTILES}
            | {"min": float(x.min()), "max": float(x.max()), "n": int(x.size)})


def decode(index: np.ndarray, counts: list[int]) -> np.ndarray:
    """Mixed-radix joint actions (K, n_agents) of flat indices (agent 0 most significant)."""
    out = np.zeros((index.shape[0], len(counts)), np.int32)
    rest = index.astype(np.int64)
    for i in reversed(range(len(counts))):
        out[:, i] = rest % counts[i]
        rest //= counts[i]
    return out


def measure(critic: score.Critic, seeds, max_candidates: int = 512, sample_seed: int = 0,
            progress: bool = True) -> dict:
    """The expert's and the other legal joint actions' scores along the expert episodes of `seeds`
    (a progress bar step per seed): {"expert": (n,) array, "other": (m,) array, "states": n}."""
    env = critic.env
    fns = compiled_fns.compiled(env)
    counts = [len(env.action_names(i)) for i in range(env.n_agents)]
    total = int(np.prod(counts))
    k = min(total, max_candidates)
    verify_many = jax.jit(jax.vmap(env.verify, in_axes=(None, 0)))
    wait = np.full(env.n_agents, env.wait_action, np.int32)
    # Legal joint actions can be rare (sort/sort4: 22^3 of them, few legal), so the legal ones are
    # drawn from a verified pool: every joint action up to VERIFY_ALL, else a uniform sample.
    everything = decode(np.arange(total), counts) if total <= max(max_candidates, VERIFY_ALL) else None
    pool = total if everything is not None else min(total, POOL_FACTOR * max_candidates)
    rng = np.random.default_rng(sample_seed)
    expert, other, states = [], [], 0
    for seed in progress_bar("calibrating ReAd-J", len(seeds), unit="seed", enabled=progress, iterable=seeds):
        state = env.reset(jax.random.key(int(seed)))
        for _ in range(episode.step_limit(env)):
            joint = np.asarray(fns.expert(state), np.int32)
            cands = everything if everything is not None else decode(rng.choice(total, pool, replace=False), counts)
            ok = ~np.asarray(verify_many(state, jnp.asarray(cands))).any(axis=1)
            ok &= ~(cands == wait).all(axis=1) & ~(cands == joint).all(axis=1)
            legal = cands[ok]
            if len(legal) > k:               # uniformly, without replacement
                legal = legal[np.sort(rng.choice(len(legal), k, replace=False))]
            # One batched call of a fixed size (k + 1: no recompiling per state), padded with WAIT.
            batch = np.tile(wait, (k + 1, 1))
            batch[0], batch[1:1 + len(legal)] = joint, legal
            s = np.asarray(critic.joint_advantages(state, batch))
            expert.append(float(s[0]))
            other.extend(s[1:1 + len(legal)].tolist())
            states += 1
            state, _, done, _ = fns.step_one(state, joint)
            if bool(done):
                break
    return {"expert": np.asarray(expert), "other": np.asarray(other), "states": states}


def measure_local(critic: score.Critic, seeds, progress: bool = True) -> dict:
    """Per agent (in the critic's planning order): the ReAd-S scores of the expert's action given the
    expert's earlier actions, and of the agent's other actions that pass its physical check, along
    the expert episodes of `seeds` (a progress bar step per seed): {agent: {"expert": (n,), "other": (m,)}}."""
    env, order = critic.env, tuple(critic.order)
    fns = compiled_fns.compiled(env)
    width = max(len(env.action_names(i)) for i in range(env.n_agents))
    verify_many = jax.jit(jax.vmap(env.verify, in_axes=(None, 0)))
    found = {a: {"expert": [], "other": []} for a in order}
    for seed in progress_bar("calibrating ReAd-S", len(seeds), unit="seed", enabled=progress, iterable=seeds):
        state = env.reset(jax.random.key(int(seed)))
        for _ in range(episode.step_limit(env)):
            joint = np.asarray(fns.expert(state), np.int32)
            for i, agent in enumerate(order):
                n = len(env.action_names(agent))
                trials = np.full((width, env.n_agents), env.wait_action, np.int32)
                trials[:, list(order[:i])] = joint[list(order[:i])]
                trials[:n, agent] = np.arange(n)
                ok = ~np.asarray(verify_many(state, jnp.asarray(trials)))[:, agent].astype(bool)
                ok[n:] = False
                ok[joint[agent]] = False
                actions = np.where(np.arange(width) < n, np.arange(width), env.wait_action)   # one shape per agent
                s = np.asarray(critic.local_advantages(state, joint[list(order[:i])], actions, order=order))
                found[agent]["expert"].append(float(s[joint[agent]]))
                found[agent]["other"].extend(s[ok].tolist())
            state, _, done, _ = fns.step_one(state, joint)
            if bool(done):
                break
    return {a: {k: np.asarray(v) for k, v in f.items()} for a, f in found.items()}


def pass_rates(expert: np.ndarray, other: np.ndarray, alpha: float) -> dict:
    return {"pass_rate_expert": float(np.mean(expert > alpha)),
            "pass_rate_other": float(np.mean(other > alpha)) if other.size else None}


def calibrate(critic: score.Critic, cfg: CalibrateConfig) -> dict:
    """The "calibration" record of the critic (see the module docstring)."""
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    m = measure(critic, seeds, cfg.max_candidates, cfg.sample_seed, cfg.progress)
    alpha, cut = choose_alpha(m["expert"], cfg.expert_pass)
    local = {}
    for agent, f in measure_local(critic, seeds, cfg.progress).items():
        a, c = choose_alpha(f["expert"], cfg.expert_pass)
        local[critic.env.agents[agent]] = {"alpha": a, "expert_cutoff": c, **pass_rates(f["expert"], f["other"], a),
                                           # what one alpha for both scores (the paper's) would let through
                                           "pass_rate_expert_at_joint_alpha": float(np.mean(f["expert"] > alpha)),
                                           "percentiles": {"expert": percentiles(f["expert"]),
                                                           "other": percentiles(f["other"])}}
    return {
        "alpha": alpha,
        "rule": (f"the largest 2-significant-digit number strictly below the expert score of ascending rank "
                 f"floor((1 - {cfg.expert_pass:g}) * n) (a score passes when > alpha), so that at least "
                 f"{cfg.expert_pass:g} of the expert's joint actions pass"),
        "expert_pass": cfg.expert_pass,
        "expert_cutoff": cut,
        "percentiles": {"expert": percentiles(m["expert"]), "other": percentiles(m["other"])},
        "seeds": seeds,
        "state_kind": STATE_KIND,
        "states": m["states"],
        "max_candidates": cfg.max_candidates,
        "sample_seed": cfg.sample_seed,
        **pass_rates(m["expert"], m["other"], alpha),
        "task": critic.env.name,
        # ReAd-S: each agent's alpha for its local advantage, by the same rule, in planning order
        "local": {"order": [critic.env.agents[a] for a in critic.order], "agents": local},
    }


def _row(name: str, p: dict) -> str:
    cells = "  ".join(f"p{q} {p[f'p{q}']:+.4f}" if p[f"p{q}"] is not None else f"p{q} -" for q in PERCENTILES)
    return f"  {name:<6} (n={p['n']}): {cells}"


def run(cfg: CalibrateConfig) -> dict:
    """`python -m experiments.calibrate`: load the critic of `cfg.critic`, measure its calibration
    (`calibrate`), print the percentile table, alpha and pass rates (joint and per agent), store it
    in critic.json unless `cfg.write` is false, and return the record."""
    compilation_cache.enable()
    critic = score.load(cfg.critic)
    cal = calibrate(critic, cfg)
    print(f"{critic.env.name}: {cal['states']} states of the expert episodes from seeds "
          f"{cal['seeds'][0]}-{cal['seeds'][-1]}; ReAd-J scores (critic units)")
    print(_row("expert", cal["percentiles"]["expert"]))
    print(_row("other", cal["percentiles"]["other"]))
    other = cal["pass_rate_other"]
    print(f"alpha = {cal['alpha']:g} (below the expert score {cal['expert_cutoff']:+.4f}; rule: {cal['rule']})")
    print(f"pass rate at alpha: expert {cal['pass_rate_expert']:.1%}, other legal "
          f"{'-' if other is None else f'{other:.1%}'} (the task profile's alpha is {critic.env.profile.threshold:g})")
    print("ReAd-S local scores, per agent in planning order:")
    for who, c in cal["local"]["agents"].items():
        other = c["pass_rate_other"]
        print(_row("expert", c["percentiles"]["expert"]).replace("expert", f"{who} expert", 1))
        print(_row("other", c["percentiles"]["other"]).replace("other", f"{who} other", 1))
        print(f"  {who}: alpha = {c['alpha']:g}; pass rate expert {c['pass_rate_expert']:.1%}, other "
              f"{'-' if other is None else f'{other:.1%}'}; at the joint alpha {cal['alpha']:g} the expert's "
              f"{c['pass_rate_expert_at_joint_alpha']:.1%} would pass")
    note = positive_note(critic.env.name, record_alphas(cal))
    if note:
        print(note)
    if cfg.write:
        path = store(cfg.critic, cal)
        print(f"wrote calibration into {path} (experiments.evaluate uses it unless --threshold is given)")
    return cal


def store(directory, calibration: dict) -> Path:
    """critic.json with "calibration" set (every other key kept), replaced atomically."""
    score.read_meta(directory)                 # a damaged critic.json fails here, naming the file
    path = Path(directory).absolute() / "critic.json"
    meta = json.loads(path.read_text())
    meta["calibration"] = calibration
    jsonio.save_json(path, meta)
    return path




# ------------------------------------------------------------------ held-out seeds
def calibration_seeds(meta: dict | None) -> list[int] | None:
    """The seeds a critic's calibration (critic.json "calibration") was measured on; None when it has
    no calibration or one without a readable seed list."""
    cal = (meta or {}).get("calibration")
    seeds = cal.get("seeds") if isinstance(cal, dict) else None
    if not isinstance(seeds, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in seeds):
        return None
    return seeds


def overlap(meta: dict | None, evaluated) -> list[int]:
    """The evaluated seeds the critic's calibration was measured on (sorted). A calibration that
    does not record its seeds overlaps every evaluated seed: nothing shows it was held out."""
    evaluated = sorted(set(int(s) for s in evaluated))
    cal = (meta or {}).get("calibration")
    if not isinstance(cal, dict):
        return []
    seeds = calibration_seeds(meta)
    if seeds is None:
        return evaluated
    used = set(seeds)
    return [s for s in evaluated if s in used]


def seed_text(seeds) -> str:
    """Seeds as ranges: [0, 1, 2, 5] -> "0-2, 5"."""
    seeds, parts = sorted(set(seeds)), []
    for s in seeds:
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts)


def uses_calibration(alpha: dict) -> bool:
    """Whether a task's starting alphas (evaluate's `task_alphas` entry) come from the calibration."""
    sources = [alpha.get("source")] + [a.get("source") for a in (alpha.get("local") or {}).values()]
    return any(s in ("critic", "critic-local") for s in sources)


def overlaps(metas: dict, alphas: dict, evaluated) -> dict[str, list[int]]:
    """{task: evaluated seeds its critic was calibrated on} for the tasks whose ReAd alphas come from
    the critic's calibration (`metas`: each task's critic.json content; `alphas`: evaluate's
    `task_alphas`); tasks without overlap are left out."""
    found = {}
    for task, alpha in alphas.items():
        if uses_calibration(alpha):
            common = overlap(metas.get(task), evaluated)
            if common:
                found[task] = common
    return found


def positive_note(task: str, alphas: dict[str, float]) -> str | None:
    """One NOTE line naming the thresholds of `alphas` ({"ReAd-J": a, "ReAd-S Alice": b, ...}) that are
    positive, else None. The rule allows them (the expert's 10th percentile can lie above 0), and the
    paper's relaxation halves a positive threshold toward 0 without reaching it, so within a step no
    proposal scoring <= 0 passes (all-WAIT included): the step runs to its re-plan budget instead."""
    positive = {k: a for k, a in alphas.items() if a is not None and a > 0}
    if not positive:
        return None
    names = ", ".join(f"{k} {a:g}" for k, a in positive.items())
    return (f"NOTE: ReAd's starting threshold on {task} is positive ({names}): relaxing halves it toward 0 "
            f"without reaching it, so within a step no proposal scoring <= 0 (all-WAIT included) passes, and "
            f"such a step runs to its re-plan budget")


def record_alphas(cal: dict | None) -> dict[str, float]:
    """{"ReAd-J": the joint alpha, "ReAd-S AGENT": each local one} of a calibration record (empty
    without one)."""
    if not isinstance(cal, dict):
        return {}
    local = (cal.get("local") or {}).get("agents") or {}
    return {"ReAd-J": cal.get("alpha"), **{f"ReAd-S {who}": c.get("alpha") for who, c in local.items()}}


def overlap_message(task: str, where: str, meta: dict | None, common: list[int]) -> str:
    """One line naming a critic calibrated on evaluated seeds."""
    seeds = calibration_seeds(meta)
    was = f"seeds {seed_text(seeds)}" if seeds is not None else "seeds it does not record"
    return (f"the critic of {task} ({where}) was calibrated on {was}, {len(common)} of the evaluated seeds "
            f"({seed_text(common)}): its thresholds were fit on the evaluated episodes")

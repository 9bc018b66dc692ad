"""ReAd's threshold alpha for a trained critic, measured on held-out states, and stored in critic.json.

The library behind `python -m experiments.calibrate`. Along the expert's episodes from seeds
first_seed .. first_seed + seeds - 1 (`expert_states`: from `env.reset_random(key(seed))` by
default, --starts reset for `env.reset(key(seed))`; the expert's joint action executed until the
episode ends or reaches the horizon), every scored state's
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

Held-out states: a threshold measured on the evaluated start states would be tuned to let the
expert's (and a simulated LLM's correct) answers through on exactly those states. Held-out seeds
(HELD_OUT_FIRST_SEED, 1000, away from evaluate's 0, 1, ...) are not enough: Overcooked's `reset`
ignores its key (every seed starts from the one start state, and the expert's episode from it is
the same), Sort's levels hold 4 to 16 start configurations (a seed picks one and jitters the cubes
by about 1.5 cm) and Make Sandwich's starts are spot layouts without jitter, so `reset` on other
seeds revisits the evaluated starts. So by default the episodes start from `env.reset_random`
(each env's "legal state the expert never starts from"; on Sort it can draw a level's start
configuration with the robots elsewhere, and on Make Sandwich a layout with nothing built or held
is a reset layout), and a state whose identity is that of `env.reset(key(s))` for a seed s below
--avoid-starts (1000) is stepped through without being scored.

A state's identity (`state_id`) is a short hash of its configuration where the env says which
start configuration a state is in (`env.configuration`: Sort's cube-to-panel assignment and
holders, Make Sandwich's food-to-spot layout, holders and stack; the robots and the jitter left
out), else of its exact features (`env.features`, rounded to ID_DECIMALS: Overcooked, whose single
start state is one identity, and Sweep Floor, whose jittered starts are practically never equal).
The record keeps its seeds, its starts, the kind of states (`STATE_KINDS`) and the identity of
every scored state ("state_ids"). `overlap` finds the evaluated seeds among a --starts reset
calibration's seeds, `start_overlap` the evaluated seeds whose start state is among the scored
states, and evaluate and reproduce refuse a critic whose calibration overlaps what they evaluate
either way (ReAd-S's per-agent alphas come from the same states, so the rule covers them too).
A record without identities (written before they existed) overlaps every evaluated seed.

The result goes into critic.json under "calibration" (the file's other keys are kept; written
atomically, strict JSON); `python -m experiments.evaluate` then starts ReAd from this alpha unless
--threshold is given (run.json records each task's alpha and its source). Changing critic.json
changes the critic's fingerprint, so an evaluation with the calibrated critic is a new run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from decimal import ROUND_FLOOR, Decimal
from pathlib import Path
from typing import Literal

import numpy as np

from readjax import jsonio
from readjax.config import arg, lazy_import, validate
from readjax.errors import UserError
from readjax.progress import bar as progress_bar

# jax and what imports it at their first use: a command's --help reads CalibrateConfig without them.
jax, jnp = lazy_import("jax"), lazy_import("jax.numpy")
score, compiled_fns = lazy_import("readjax.critic.score"), lazy_import("readjax.envs.compiled")
episode = lazy_import("readjax.planning.episode")
compilation_cache = lazy_import("readjax.compilation_cache")

PERCENTILES = (10, 25, 50, 75, 90)
HELD_OUT_FIRST_SEED = 1000     # calibration's first seed: evaluations use seeds 0, 1, ... (evaluate's default)
STATE_KINDS = {   # the record's "state_kind" of each value of --starts
    "reset_random": "expert episodes: env.reset_random(seed), the expert's joint action executed; states whose "
                    "identity is that of env.reset(s) for s < avoid_starts are stepped through, not scored",
    "reset": "expert episodes: env.reset(seed), the expert's joint action executed",
}
STATE_KIND = STATE_KINDS["reset"]        # the kind of every record written before --starts existed
ID_DECIMALS = 4          # a state's identity: its configuration (or features) rounded to this many decimals
ID_CHARS = 12            # ... hashed (sha1), the first ID_CHARS hex digits
VERIFY_ALL = 65_536      # joint actions: verify every one when there are at most this many
POOL_FACTOR = 16         # else verify a uniform sample of POOL_FACTOR x --max-candidates


@dataclasses.dataclass(frozen=True)
class CalibrateConfig:
    """Measure ReAd's threshold alpha for a critic along expert episodes of held-out seeds and store it in critic.json."""

    critic: str                          # a critic directory (experiments.train_critic --out)
    starts: Literal["reset_random", "reset"] = arg("reset_random", help="where the expert episodes start: "
                                                   "env.reset_random(seed), states evaluation never starts from, "
                                                   "or env.reset(seed), the evaluated start states' distribution")
    avoid_starts: int = arg(HELD_OUT_FIRST_SEED, lo=0, hi=1_000_000, help="with --starts reset_random: no state "
                            "is scored whose identity is that of env.reset(s) for a seed s below this (evaluate "
                            "refuses a critic calibrated on a state it starts from)")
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


# ------------------------------------------------------------------ the states
def identity_source(env) -> str:
    """What a state's identity is made of: "configuration" where the env says which start
    configuration a state is in (`env.configuration(state)`: Sort, Make Sandwich), else "features"
    (`env.features(state)`, exact up to ID_DECIMALS: Overcooked, Sweep Floor)."""
    return "configuration" if callable(getattr(env, "configuration", None)) else "features"


def identity_fn(env):
    """The jitted function whose array a state's identity is the digest of (`identity_source`): the
    task's own jitted `configuration` or `features` (readjax.envs.compiled)."""
    fns = compiled_fns.compiled(env)
    return fns.configuration if identity_source(env) == "configuration" else fns.features


def digest(array) -> str:
    """A state's identity: the first ID_CHARS hex digits of the sha1 of its array rounded to ID_DECIMALS."""
    a = np.round(np.asarray(array, np.float64), ID_DECIMALS) + 0.0          # + 0.0: -0.0 is 0.0
    return hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()[:ID_CHARS]


def state_id(env, state) -> str:
    return digest(identity_fn(env)(state))


def start_ids(env, seeds) -> list[str]:
    """The identity of env.reset(key(seed)) for each seed (one batched call)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        return []
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
    ident, reset = identity_fn(env), compiled_fns.compiled(env).reset
    arrays = np.asarray(jax.vmap(lambda k: ident(reset(k)))(keys))
    return [digest(a) for a in arrays]


def start_state(env, seed: int, starts: str = "reset"):
    """Where a calibration episode starts: env.reset_random(key(seed)) or env.reset(key(seed))."""
    key = jax.random.key(int(seed))
    return env.reset_random(key) if starts == "reset_random" else env.reset(key)


def expert_states(env, seed: int, starts: str = "reset", avoid=frozenset(), found: dict | None = None):
    """(state, expert joint action) along the expert's episode from `start_state(seed)` until it ends
    or reaches the horizon; a state whose identity is in `avoid` is stepped through, not yielded.
    `found` (a dict) collects "ids" (the yielded states' identities) and "skipped" (a count)."""
    fns, ident = compiled_fns.compiled(env), identity_fn(env)
    found = {"ids": [], "skipped": 0} if found is None else found
    state = start_state(env, seed, starts)
    for _ in range(episode.step_limit(env)):
        joint = np.asarray(fns.expert(state), np.int32)
        key = digest(ident(state))
        if key in avoid:
            found["skipped"] += 1
        else:
            found["ids"].append(key)
            yield state, joint
        state, _, done, _ = fns.step_one(state, joint)
        if bool(done):
            break


def measure(critic: score.Critic, seeds, max_candidates: int = 512, sample_seed: int = 0,
            progress: bool = True, starts: str = "reset", avoid=frozenset()) -> dict:
    """The expert's and the other legal joint actions' scores along the expert episodes of `seeds`
    (`expert_states`; a progress bar step per seed): {"expert": (n,) array, "other": (m,) array,
    "states": n, "ids": the n states' identities, "skipped": states stepped through unscored}."""
    env = critic.env
    counts = [len(env.action_names(i)) for i in range(env.n_agents)]
    total = int(np.prod(counts))
    k = min(total, max_candidates)
    verify_many = jax.vmap(compiled_fns.compiled(env).verify, in_axes=(None, 0))   # the task's jitted verify, batched
    wait = np.full(env.n_agents, env.wait_action, np.int32)
    # Legal joint actions can be rare (sort/sort4: 22^3 of them, few legal), so the legal ones are
    # drawn from a verified pool: every joint action up to VERIFY_ALL, else a uniform sample.
    everything = decode(np.arange(total), counts) if total <= max(max_candidates, VERIFY_ALL) else None
    pool = total if everything is not None else min(total, POOL_FACTOR * max_candidates)
    rng = np.random.default_rng(sample_seed)
    expert, other, states, found = [], [], 0, {"ids": [], "skipped": 0}
    for seed in progress_bar("calibrating ReAd-J", len(seeds), unit="seed", enabled=progress, iterable=seeds):
        for state, joint in expert_states(env, seed, starts, avoid, found):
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
    return {"expert": np.asarray(expert), "other": np.asarray(other), "states": states, **found}


def measure_local(critic: score.Critic, seeds, progress: bool = True, starts: str = "reset", avoid=frozenset()) -> dict:
    """Per agent (in the critic's planning order): the ReAd-S scores of the expert's action given the
    expert's earlier actions, and of the agent's other actions that pass its physical check, along
    the expert episodes of `seeds` (`expert_states`, the states `measure` scores; a progress bar step
    per seed): {agent: {"expert": (n,), "other": (m,)}}."""
    env, order = critic.env, tuple(critic.order)
    width = max(len(env.action_names(i)) for i in range(env.n_agents))
    verify_many = jax.vmap(compiled_fns.compiled(env).verify, in_axes=(None, 0))   # the task's jitted verify, batched
    found = {a: {"expert": [], "other": []} for a in order}
    for seed in progress_bar("calibrating ReAd-S", len(seeds), unit="seed", enabled=progress, iterable=seeds):
        for state, joint in expert_states(env, seed, starts, avoid):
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
    return {a: {k: np.asarray(v) for k, v in f.items()} for a, f in found.items()}


def pass_rates(expert: np.ndarray, other: np.ndarray, alpha: float) -> dict:
    return {"pass_rate_expert": float(np.mean(expert > alpha)),
            "pass_rate_other": float(np.mean(other > alpha)) if other.size else None}


def calibrate(critic: score.Critic, cfg: CalibrateConfig) -> dict:
    """The "calibration" record of the critic (see the module docstring)."""
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    avoid = avoided(critic.env, cfg)
    m = measure(critic, seeds, cfg.max_candidates, cfg.sample_seed, cfg.progress, cfg.starts, avoid)
    if not m["states"]:
        raise UserError(f"{critic.env.name}: the expert episodes of seeds {seed_text(seeds)} (--starts {cfg.starts}) "
                        f"have no state outside the evaluated starts of seeds below {cfg.avoid_starts}: "
                        f"calibrate on more seeds")
    alpha, cut = choose_alpha(m["expert"], cfg.expert_pass)
    local = {}
    for agent, f in measure_local(critic, seeds, cfg.progress, cfg.starts, avoid).items():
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
        "starts": cfg.starts,
        "state_kind": STATE_KINDS[cfg.starts],
        "states": m["states"],
        # what evaluate checks its start states against (`start_overlap`)
        "avoid_starts": cfg.avoid_starts if cfg.starts == "reset_random" else 0,
        "skipped_states": m["skipped"],
        "state_identity": identity_record(critic.env),
        "state_ids": sorted(set(m["ids"])),
        "max_candidates": cfg.max_candidates,
        "sample_seed": cfg.sample_seed,
        **pass_rates(m["expert"], m["other"], alpha),
        "task": critic.env.name,
        # ReAd-S: each agent's alpha for its local advantage, by the same rule, in planning order
        "local": {"order": [critic.env.agents[a] for a in critic.order], "agents": local},
    }


def avoided(env, cfg: CalibrateConfig) -> frozenset:
    """The identities a calibration does not score: with --starts reset_random, those of the
    start states of the seeds below --avoid-starts; none with --starts reset."""
    return frozenset(start_ids(env, range(cfg.avoid_starts))) if cfg.starts == "reset_random" else frozenset()


def identity_record(env) -> dict:
    """How the record's "state_ids" were made (`identity_source`, `digest`)."""
    return {"of": identity_source(env), "decimals": ID_DECIMALS, "chars": ID_CHARS, "hash": "sha1"}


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
    skipped = f" ({cal['skipped_states']} evaluated start states stepped through)" if cal["skipped_states"] else ""
    print(f"{critic.env.name}: {cal['states']} states of the expert episodes from env.{cfg.starts}(seed), seeds "
          f"{cal['seeds'][0]}-{cal['seeds'][-1]}{skipped}; ReAd-J scores (critic units)")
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
    """The evaluated seeds the critic's calibration was measured on (sorted), for a calibration
    from env.reset (its "starts", or no "starts": a record written before there was a choice);
    a calibration from env.reset_random shares no seed's episode with evaluate. A calibration that
    does not record its seeds overlaps every evaluated seed: nothing shows it was held out."""
    evaluated = sorted(set(int(s) for s in evaluated))
    cal = (meta or {}).get("calibration")
    if not isinstance(cal, dict) or cal.get("starts") == "reset_random":
        return []
    seeds = calibration_seeds(meta)
    if seeds is None:
        return evaluated
    used = set(seeds)
    return [s for s in evaluated if s in used]


def calibration_ids(meta: dict | None, env) -> set[str] | None:
    """The identities of the states a critic's calibration scored ("state_ids"); None when it has a
    calibration without a readable list made as `identity_record(env)` says (an older record)."""
    cal = (meta or {}).get("calibration")
    ids = cal.get("state_ids") if isinstance(cal, dict) else None
    if not isinstance(ids, list) or not all(isinstance(x, str) for x in ids):
        return None                                   # (no env needed to say so)
    return set(ids) if cal.get("state_identity") == identity_record(env) else None


def start_overlap(meta: dict | None, env, evaluated) -> list[int]:
    """The evaluated seeds (sorted) whose start state, env.reset(key(seed)), is among the states the
    critic's calibration scored (by identity: `digest` of the state's configuration where the env
    names it, else of its features). A calibration that does not record its states' identities
    overlaps every evaluated seed: nothing shows its states were held out (`env` may then be None)."""
    evaluated = sorted(set(int(s) for s in evaluated))
    if not isinstance((meta or {}).get("calibration"), dict):
        return []
    used = calibration_ids(meta, env)
    if used is None:
        return evaluated
    return [s for s, i in zip(evaluated, start_ids(env, evaluated)) if i in used]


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


def start_overlaps(metas: dict, envs: dict, alphas: dict, evaluated) -> dict[str, list[int]]:
    """{task: evaluated seeds whose start state its critic's calibration scored} (`start_overlap`),
    as `overlaps` (`envs`: each task's env)."""
    found = {}
    for task, alpha in alphas.items():
        if uses_calibration(alpha):
            common = start_overlap(metas.get(task), envs[task], evaluated)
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


def start_overlap_message(task: str, where: str, meta: dict | None, common: list[int]) -> str:
    """One line naming a critic calibrated on evaluated start states."""
    cal = (meta or {}).get("calibration") or {}
    how = f"from env.{cal['starts']}" if cal.get("starts") in STATE_KINDS else "from env.reset (an older record)"
    if not isinstance(cal.get("state_ids"), list):
        return (f"the critic of {task} ({where}) was calibrated on states it does not identify ({how}), so "
                f"nothing shows the evaluated start states of seeds {seed_text(common)} were held out")
    return (f"the critic of {task} ({where}) was calibrated on states {how} that include the start state of "
            f"{len(common)} of the evaluated seeds ({seed_text(common)}): its thresholds were fit on states "
            f"the evaluated episodes start from")

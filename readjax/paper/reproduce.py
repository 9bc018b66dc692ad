"""Reproduce one of the paper's tables: critics, thresholds, evaluations, the table.

`ReproduceConfig` is `python -m experiments.reproduce`'s config (that command's docstring tells
the steps and the folders) and `run(cfg)` what it does: per table, each task's K critics trained
together (or resumed, or reused: `readjax.critic.pipeline`) and each calibrated on held-out seeds,
each run evaluated (`readjax.planning.evaluation`; with K critics its ReAd methods once per critic,
`run_views`), then table.md / table.csv / table.png (`readjax.paper.tables`, pooled over the
critics by `tables.pool`).
What each table runs is `readjax.paper.runs`; the paper's values are `readjax.paper.values`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

import tyro

from readjax.config import arg, flag, lazy_import, validate
from readjax.critic import pipeline, run_dir
from readjax.critic.config import TrainCriticConfig
from readjax.errors import UserError
from readjax.paper import proposer, tables, values
from readjax.paper.runs import OVERCOOKED, ROCO_LEVELS, TABLE_NAMES, Run, Table, runs_of, slug
from readjax.planning import calibration, episode_log, evaluation, run_store
from readjax.planning.llm import SPEC_HELP

# Imported at its first use (readjax.envs in the function that uses it): it imports jax (seconds),
# which --help does not need.
compilation_cache, score = lazy_import("readjax.compilation_cache"), lazy_import("readjax.critic.score")
quality, seeds_lib = lazy_import("readjax.critic.quality"), lazy_import("readjax.critic.seeds")


# What --quick changes in a critic (TrainCriticConfig fields), and its calibration's expert seeds.
QUICK_CRITIC = {"episodes": 24, "steps": 300, "batch": 64, "agreement_states": 8, "agreement_rollouts": 2,
                "ranking_states": 8, "ranking_rollouts": 2}
QUICK_LLM_EPISODES = 4
QUICK_CALIBRATION_SEEDS = 2
VARIANCE_CRITICS = 3          # critics per task of the roco and overcooked tables (--critic-seeds' default)
DEPARTURES = {"critic_steps": "9e5 training steps", "critic_batch": "batch 32",
              "critic_llm_episodes": "60-1,400 LLM-policy trajectories per level",
              "critic_ranking_states": "no ranking check; train_critic's gate: 128 states per split",
              "critic_ranking_rollouts": "no ranking check; train_critic's gate: 16 rollouts per candidate"}


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Reproduce one of the paper's tables: critics, thresholds, evaluations, table.md/csv/png."""

    table: tyro.conf.Suppress[Table]    # the first word (a subcommand)
    llm: str = arg("noisy-oracle:eps=0.3", help=f"the LLM backend: {SPEC_HELP}")
    base_url: Optional[str] = None      # an OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1
    api_key_env: str = "OPENAI_API_KEY"  # the variable holding the key (never logged)
    temperature: Optional[float] = arg(None, lo=0.0, hi=2.0, help="sampling temperature; open-llm: 0 unless given, else the backend's")
    top_p: Optional[float] = arg(None, lo=0.0, hi=1.0, lo_open=True, help="nucleus sampling; open-llm: 0.1 unless given, else the backend's")
    max_tokens: Optional[int] = arg(None, lo=1, hi=32768, help="tokens per answer; default: the backend's")
    data_llm: Optional[str] = None      # the LLM that collects the critics' LLM-policy data; default --llm
    seeds: Optional[int] = arg(None, lo=1, hi=100_000, help="seeds per cell; default 10 (the paper's), 1 with --quick")
    critic_seeds: Optional[int] = arg(None, lo=1, hi=64, help="critics per task (train_critic --seeds K), each calibrated and evaluated on the same episode seeds; default 3 for roco and overcooked, else 1; 1 with --quick")
    out: str = "outputs/reproduce"      # the folder of the tables (OUT/TABLE/) and, unless --critics, the critics
    critics: Optional[str] = None       # the folder of the critics (default --out): share them between LLMs' runs
    concurrency: int = arg(1, lo=1, hi=256, help="episodes in flight (server backends)")
    quick: bool = False                 # small critics and 1 seed: the pipeline in minutes (a check, not results)
    critic_steps: Optional[int] = arg(None, lo=1, help="a departure from the paper (named in the table's header): train_critic --steps; default its 9e5")
    critic_batch: Optional[int] = arg(None, lo=1, hi=1_000_000, help="a departure: train_critic --batch; default its 32")
    critic_llm_episodes: Optional[int] = arg(None, lo=2, help="a departure: LLM-policy episodes per critic; default the paper's trajectory counts (60-1,400 per level)")
    critic_ranking_states: Optional[int] = arg(None, lo=1, help="train_critic --ranking-states (the critics' ranking check, their selection and gate: states per split); default its 128; smaller on a CPU, named in the header")
    critic_ranking_rollouts: Optional[int] = arg(None, lo=2, help="train_critic --ranking-rollouts (that check's rollouts per candidate); default its 16")
    agreement_states: Optional[int] = arg(None, lo=1, help="train_critic's advantage-sign check (a diagnostic, not the method): states; default its 512")
    agreement_rollouts: Optional[int] = arg(None, lo=1, help="that check's rollouts per state and action; default its 32")
    table_only: bool = False            # write the tables from the episodes finished so far and run nothing
    critics_only: bool = False          # train and calibrate the critics the table needs and stop (a later run evaluates with them)
    progress: bool = True               # progress bars (false: quiet, e.g. in CI logs)
    arms: bool = False                  # evaluate with the robot arms (evaluate --arms true; the tabletop tasks) into OUT/TABLE-arms/; the critics stay the tasks' own

    def __post_init__(self):
        validate(self)
        if self.table_only and self.critics_only:
            raise UserError("--table-only and --critics-only exclude each other (one runs nothing, the other "
                            "only the critics)")

    @property
    def n_seeds(self) -> int:
        return self.seeds if self.seeds is not None else (1 if self.quick else 10)

    def critics_per_task(self, table: str) -> int:
        """K, the critics of each task a TABLE's ReAd cells are evaluated with: --critic-seeds, else
        VARIANCE_CRITICS for the roco and overcooked tables (1 for the others and with --quick)."""
        if self.critic_seeds is not None:
            return self.critic_seeds
        return VARIANCE_CRITICS if table in ("roco", "overcooked") and not self.quick else 1

    def table_dir(self, table: str) -> Path:
        """OUT/TABLE, or OUT/TABLE-arms with --arms true (runs with and without arms apart)."""
        return Path(self.out) / (f"{table}-arms" if self.arms else table)


def uses_llm_data(task: str) -> bool:
    """The paper trained DV-RoCoBench critics on LLM-policy data and Overcooked ones on expert data."""
    return not task.startswith("overcooked/")


def critic_dir(cfg: ReproduceConfig, task: str, mix: Optional[int] = None, critics: int = 1) -> Path:
    """DIR/critics[-quick][-steps6000-batch256...][-seedsK]/TASK[@DATA-LLM][-llmX]: critics of other
    settings apart (-seedsK: K critics trained together, in its seed_0 .. seed_K-1); critics of
    expert data only (Overcooked, the 0% mix) have no LLM in the name."""
    name = "critics" + ("-quick" if cfg.quick else "") + "".join(
        f"-{k.removeprefix('critic_').replace('_', '')}{getattr(cfg, k)}" for k in DEPARTURES if getattr(cfg, k) is not None) \
        + (f"-seeds{critics}" if critics > 1 else "")
    default_share = 100 if uses_llm_data(task) else 0
    llm_share = mix if mix is not None else default_share
    if llm_share == default_share:
        mix = None                      # the task's default critic (data-mix's 100% on DV-RoCoBench)
    parts = ([slug(cfg.data_llm or cfg.llm)] if llm_share else []) + ([f"llm{mix}"] if mix is not None else [])
    return Path(cfg.critics or cfg.out) / name / (task + ("@" + "-".join(parts) if parts else ""))


def critic_config(cfg: ReproduceConfig, task: str, mix: Optional[int], out: Path, critics: int = 1) -> TrainCriticConfig:
    """The training config of a table's critic (`critics` > 1: that many, train_critic --seeds)."""
    from readjax.envs import profile
    fields = {"task": task, "out": str(out), "progress": cfg.progress, "wandb_mode": "disabled"}
    if critics > 1:
        fields["seeds"] = critics
    llm_share = mix if mix is not None else (100 if uses_llm_data(task) else None)
    if llm_share is not None:
        fields["mix"] = f"llm:{llm_share},expert:{100 - llm_share}"
        if llm_share:
            fields["llm"] = cfg.data_llm or cfg.llm
            if cfg.base_url:
                fields["base_url"] = cfg.base_url
            fields["llm_episodes"] = cfg.critic_llm_episodes or (QUICK_LLM_EPISODES if cfg.quick else
                                                                 profile(task).paper_episodes[task])
    departures = {"steps": cfg.critic_steps, "batch": cfg.critic_batch, "agreement_states": cfg.agreement_states,
                  "agreement_rollouts": cfg.agreement_rollouts, "ranking_states": cfg.critic_ranking_states,
                  "ranking_rollouts": cfg.critic_ranking_rollouts}
    fields.update({k: v for k, v in departures.items() if v is not None})
    return TrainCriticConfig(**({**QUICK_CRITIC, **fields} if cfg.quick else fields))


def find_critic(cfg: ReproduceConfig, task: str, mix: Optional[int] = None, critics: int = 1) -> Path:
    """Where a table's critic is: critic_dir when reproduce has started it there, else a finished
    train_critic run of the same configuration anywhere under the critics root (e.g. the folders of
    `train_critic --task 'sweep/*' ... --out ROOT/critics`, named TASK, not TASK@LLM, and spelled
    --behavior llm or without --llm-episodes: run_dir.identity), else critic_dir (to train)."""
    own = critic_dir(cfg, task, mix, critics)
    if (own / "config.json").exists():
        return own
    return run_dir.find_run(Path(cfg.critics or cfg.out), critic_config(cfg, task, mix, own, critics)) or own


def member_dirs(folder: Path, critics: int) -> list[Path]:
    """The folders of the `critics` critics a critic run holds: itself, or its seed_0 .. seed_K-1."""
    return [folder] if critics == 1 else [seeds_lib.seed_dir(folder, i) for i in range(critics)]


def ensure_critic(cfg: ReproduceConfig, task: str, mix: Optional[int] = None, critics: int = 1) -> list[Path]:
    """Train (or resume, or reuse) a task's `critics` critics (one run), each calibrated on its own
    (`calibrate_critic`); their folders."""
    out = find_critic(cfg, task, mix, critics)
    pipeline.run(critic_config(cfg, task, mix, out, critics))
    members = member_dirs(out, critics)
    for d in members:
        calibrate_critic(cfg, task, d)
    return members


def calibrate_critic(cfg: ReproduceConfig, task: str, out: Path) -> None:
    """Calibrate a critic when critic.json has no calibration, one without ReAd-S's alphas, or one
    measured on seeds the tables evaluate (0 .. --seeds - 1) or on states their episodes start
    from: thresholds are always fit on held-out states (calibrate's default, from env.reset_random,
    on `calibration_seeds`)."""
    meta = json.loads((out / "critic.json").read_text())
    cal = meta.get("calibration")
    if not isinstance(cal, dict) or "local" not in cal or calibration.overlap(meta, range(cfg.n_seeds)) \
            or calibration.start_overlap(meta, critic_env(meta), range(cfg.n_seeds)):
        ccfg = calibration.CalibrateConfig(critic=str(out), progress=cfg.progress, **calibration_seeds(cfg))
        record = calibration.calibrate(score.load(out), ccfg)
        calibration.store(out, record)
        print(f"{task} ({out}): calibrated from env.{record['starts']} on seeds {calibration.seed_text(record['seeds'])}: "
              f"alpha {record['alpha']:g}, "
              f"ReAd-S " + ", ".join(f"{w} {a['alpha']:g}" for w, a in record["local"]["agents"].items()))


def critic_env(meta: dict):
    """The task a critic.json's critic was trained on (as readjax.critic.score.load makes it)."""
    import readjax.envs
    return readjax.envs.make(meta["task"], **meta.get("env_params", {}))


def calibration_seeds(cfg: ReproduceConfig) -> dict:
    """The calibration's seeds: from HELD_OUT_FIRST_SEED (or past the evaluated seeds when there
    are more of them), 2 with --quick, else calibrate's default count; the start states of the
    seeds below the first are not scored (--avoid-starts)."""
    first = max(calibration.HELD_OUT_FIRST_SEED, cfg.n_seeds)
    return {"first_seed": first, "seeds": QUICK_CALIBRATION_SEEDS if cfg.quick else calibration.CalibrateConfig.seeds,
            "avoid_starts": first}


def eval_config(cfg: ReproduceConfig, table: str, run: Run, critics: tuple[str, ...]) -> evaluation.EvaluateConfig:
    """The evaluate config of one Run. --new-run: a run of other critics (retrained, recalibrated)
    or settings goes to OUT/TABLE/RUN/run-N beside the earlier one, whose episodes stay."""
    return evaluation.EvaluateConfig(
        task=run.tasks, method=run.methods, llm=run.llm or cfg.llm, base_url=cfg.base_url, api_key_env=cfg.api_key_env,
        temperature=cfg.temperature if cfg.temperature is not None else run.temperature,
        top_p=cfg.top_p if cfg.top_p is not None else run.top_p, max_tokens=cfg.max_tokens,
        critic=critics, seeds=cfg.n_seeds, out=str(cfg.table_dir(table) / run.name), disturb_at=run.disturb_at,
        threshold=run.threshold, concurrency=cfg.concurrency, progress=cfg.progress, arms=cfg.arms, new_run=True)


def evaluate_run(cfg: ReproduceConfig, table: str, run: Run, critics: tuple[str, ...]) -> Path:
    """The evaluation of one Run with these critics (one per task of its ReAd methods); its folder."""
    ecfg = eval_config(cfg, table, run, critics)
    out = run_folder(ecfg)
    rows = evaluation.run(ecfg)
    left = sum(r["incomplete"] for r in rows)
    if left:
        raise IncompleteRun(f"{out}: {left} episode(s) incomplete (queries failed for server reasons); "
                            f"run the same command again to retry them")
    return out


def run_critics(cfg: ReproduceConfig, run: Run, critics: int = 1) -> list[tuple[str, ...]]:
    """Per critic i < `critics`: the folders of critic i of each task whose critics the Run's ReAd
    methods score with, each trained and calibrated when missing (--table-only: those found, none
    trained)."""
    if cfg.table_only:
        found = [member_dirs(find_critic(cfg, t, run.mix, critics), critics) for t in critic_tasks(run)]
        return [tuple(str(ds[i]) for ds in found if (ds[i] / "critic.json").exists()) for i in range(critics)]
    trained = [ensure_critic(cfg, t, run.mix, critics) for t in critic_tasks(run)]
    return [tuple(str(ds[i]) for ds in trained) for i in range(critics)]


def critic_tasks(run: Run) -> tuple[str, ...]:
    """The tasks whose critics a Run needs (none when it has no ReAd method)."""
    from readjax.planning import methods
    return run.tasks if any(m in methods.NEEDS_CRITIC for m in run.methods) else ()


class IncompleteRun(UserError):
    """Some episodes' queries failed for server reasons: the table would count fewer seeds."""


def rows_of(folder: Path) -> list[dict]:
    """summary.json's rows, each with the backend's token counter when it names one (llm_settings)."""
    found = json.loads((folder / "summary.json").read_text())
    counter = (found.get("llm_settings") or {}).get("token_counter")
    return [dict(r, token_counter=counter) if counter else r for r in found["rows"]]


def run_folder(ecfg: evaluation.EvaluateConfig) -> Path:
    """The folder evaluate runs `ecfg` in: --out, or its run-N of this identity and these critics."""
    prints = {score.read_meta(d)["task"]: run_store.critic_record(d) for d in ecfg.critic}
    out = Path(ecfg.out)
    return run_store.choose_run(out, run_store.run_identity(ecfg), prints, True) if out.is_dir() else out


def finished_rows(cfg: ReproduceConfig, table: str, run: Run, critics: tuple[str, ...]) -> list[dict]:
    """--table-only: the summary rows of the episodes a Run has finished so far (its seeds
    first_seed .. --seeds - 1) in the folder of these critics and its settings, running
    nothing; a run not started gives no rows."""
    from readjax.planning import summary
    path = run_folder(eval_config(cfg, table, run, critics)) / episode_log.EPISODES
    seeds = range(cfg.n_seeds)
    eps = [e for e in episode_log.load_episodes(path)
           if e["task"] in run.tasks and e["method"] in run.methods and int(e["seed"]) in seeds
           and e.get("disturb_at") == run.disturb_at]
    return summary.summarize(eps)


def run_rows(cfg: ReproduceConfig, table: str, run: Run, critics: tuple[str, ...]) -> list[dict]:
    if cfg.table_only:
        return finished_rows(cfg, table, run, critics)
    return rows_of(evaluate_run(cfg, table, run, critics))


def run_views(cfg: ReproduceConfig, table: str, run: Run) -> list[list[dict]]:
    """A Run's summary rows once per critic of its tasks (K = `critics_per_task`): with one critic,
    its evaluation in OUT/TABLE/RUN; with K, its methods without a critic evaluated once there (the
    same rows in every view) and its ReAd methods once per critic i in OUT/TABLE/RUN/critic_i."""
    from readjax.planning import methods
    k = cfg.critics_per_task(table)
    members = run_critics(cfg, run, k)
    if k == 1:
        return [run_rows(cfg, table, run, members[0])]
    plain = tuple(m for m in run.methods if m not in methods.NEEDS_CRITIC)
    shared = run_rows(cfg, table, dataclasses.replace(run, methods=plain), ()) if plain else []
    read = tuple(m for m in run.methods if m in methods.NEEDS_CRITIC)
    if not read:
        return [shared] * k
    return [shared + run_rows(cfg, table, dataclasses.replace(run, name=f"{run.name}/critic_{i}", methods=read), members[i])
            for i in range(k)]


def table_views(cfg: ReproduceConfig, table: str) -> list[dict[str, list[dict]]]:
    """A TABLE's summary rows by run name, once per critic (`run_views`)."""
    per_run = {r.name: run_views(cfg, table, r) for r in runs_of(table)}
    return [{name: views[i] for name, views in per_run.items()} for i in range(cfg.critics_per_task(table))]


# ------------------------------------------------------------------ one table
def build_table(table: str, results: dict[str, list[dict]]) -> tables.Table:
    """One critic's view of `table` from its runs' summary rows (the proposer sweep's own layout)."""
    return proposer.build(results, runs_of(table)) if table == "proposer" else tables.build(table, results)


def reproduce_table(cfg: ReproduceConfig, table: str) -> Path:
    """Run one TABLE and write DIR/TABLE/table.{md,csv,png}; returns DIR/TABLE."""
    folder = cfg.table_dir(table)
    if cfg.critics_only:
        return critics_of(cfg, table, folder)
    if table == "tokens":
        sources = {t: token_views(cfg, t) for t in ("roco", "overcooked")}
        data_tokens = {t: critic_data_tokens(cfg, tasks, cfg.critics_per_task(t))
                       for t, tasks in (("roco", ROCO_LEVELS), ("overcooked", OVERCOOKED))}
        table_ = tables.tokens_table(sources, data_tokens, values.TOKENS)
    else:
        from readjax.planning import methods
        views = [tables.mark_gate(build_table(table, results), gate_failures(cfg, table, i), methods.NEEDS_CRITIC)
                 for i, results in enumerate(table_views(cfg, table))]
        table_ = tables.pool(views, methods.NEEDS_CRITIC)
    folder.mkdir(parents=True, exist_ok=True)
    present = [d for d in table_critics(cfg, table) if (d / "critic.json").exists()]
    notices = critic_notices(cfg, present) + (mix_sizes(cfg) if table == "data-mix" else [])
    table_.write(folder, header=header(cfg, table, table_, notices))
    used = [] if cfg.table_only else present     # trained above: only their folders
    if used:
        (folder / "critics.md").write_text(f"# Critics of {table}\n\n" + tables.critics_markdown(used))
    print(f"wrote {folder / 'table.md'}, table.csv, table.png" + (", critics.md" if used else ""))
    return folder


def token_views(cfg: ReproduceConfig, table: str) -> list[list[dict]]:
    """The summary rows Tables 8-9 count of the roco or overcooked TABLE, per critic: its runs at
    the calibrated thresholds (not the alpha = 0 ablation's)."""
    plain = {r.name for r in runs_of(table) if r.threshold is None}
    return [[row for name, rows in view.items() if name in plain for row in rows] for view in table_views(cfg, table)]


def table_critics(cfg: ReproduceConfig, table: str) -> list[Path]:
    """The folders of the critics a TABLE's runs score with (tokens: the roco and overcooked runs'),
    every one of a task's K (`critics_per_task`)."""
    return list(dict.fromkeys(d for t in (("roco", "overcooked") if table == "tokens" else (table,))
                              for r in runs_of(t) for task in critic_tasks(r)
                              for d in member_dirs(find_critic(cfg, task, r.mix, cfg.critics_per_task(t)),
                                                   cfg.critics_per_task(t))))


def critics_of(cfg: ReproduceConfig, table: str, folder: Path) -> Path:
    """--critics-only: every critic of the TABLE trained (or reused) and calibrated, DIR/TABLE/critics.md."""
    for t in (("roco", "overcooked") if table == "tokens" else (table,)):
        for r in runs_of(t):
            run_critics(cfg, r, cfg.critics_per_task(t))
    used = table_critics(cfg, table)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "critics.md").write_text(f"# Critics of {table}\n\n" + tables.critics_markdown(used))
    print(f"{len(used)} critic(s) of {table} ready; wrote {folder / 'critics.md'} (no evaluation: --critics-only)")
    return folder


def critic_data_tokens(cfg: ReproduceConfig, tasks, critics: int = 1) -> Optional[int]:
    """The LLM tokens that collecting the critics' data cost (train_critic's metrics `data_tokens`;
    a task's K critics share one data set: the first one's); None when no critic of these tasks
    used LLM data."""
    total, any_llm = 0, False
    for t in tasks:
        p = member_dirs(find_critic(cfg, t, None, critics), critics)[0] / "metrics.json"
        if p.exists():
            n = json.loads(p.read_text()).get("data_tokens")
            if n is not None:
                total, any_llm = total + int(n), True
    return total if any_llm else None


def gate_failures(cfg: ReproduceConfig, table: str, member: int = 0) -> dict[tuple[str, Optional[int]], str]:
    """Why each critic of a TABLE (critic `member` of its tasks' K) that fails its quality gate fails
    it, by (task, mix): what the table's † marks say; a critic not found (--table-only elsewhere) is
    one whose gate is unknown."""
    failing, k = {}, cfg.critics_per_task(table)
    for r in runs_of(table):
        for task in critic_tasks(r):
            path = member_dirs(find_critic(cfg, task, r.mix, k), k)[member] / "critic.json"
            why = (quality.failure(json.loads(path.read_text()).get("quality")) if path.exists()
                   else f"no critic at {path.parent} (its gate is unknown)")
            if why:
                failing[(task, r.mix)] = why
    return failing


def critic_notices(cfg: ReproduceConfig, dirs: list[Path]) -> list[str]:
    """The header's lines about a table's critics: each that fails its quality gate, each with a
    positive threshold, and each whose thresholds were calibrated on the evaluated seeds (an old
    calibration --table-only reads)."""
    lines = []
    for d in dirs:
        meta = json.loads((d / "critic.json").read_text())
        line = quality.warning(meta["task"], str(d), meta.get("quality"))
        if line:
            lines.append(line + ".")
        note = calibration.positive_note(meta["task"], calibration.record_alphas(meta.get("calibration")))
        if note:
            lines.append(note + ".")
        common = calibration.overlap(meta, range(cfg.n_seeds))
        if common:
            lines.append(f"CALIBRATION OVERLAP: {calibration.overlap_message(meta['task'], str(d), meta, common)}.")
        cal = meta.get("calibration")
        identified = isinstance(cal, dict) and isinstance(cal.get("state_ids"), list)   # else no env is needed
        common = calibration.start_overlap(meta, critic_env(meta) if identified else None, range(cfg.n_seeds))
        if common:
            lines.append(f"CALIBRATION OVERLAP: "
                         f"{calibration.start_overlap_message(meta['task'], str(d), meta, common)}.")
    return lines


def mix_sizes(cfg: ReproduceConfig) -> list[str]:
    """Table 7's line of each mix's critic data: samples (transitions) and episodes (not held equal:
    each mix is the paper's LLM-policy trajectory count plus expert episodes in its share)."""
    from readjax.paper.runs import MIXES
    parts = []
    k = cfg.critics_per_task("data-mix")
    for x in MIXES:
        p = member_dirs(find_critic(cfg, "sweep/Y3_G3", x, k), k)[0] / "metrics.json"
        if p.exists():
            m = json.loads(p.read_text())
            parts.append(f"{x}%: {m.get('dataset_steps')} samples / {m.get('dataset_episodes')} episodes")
    return [f"Critic data per mix (LLM-policy %): {'; '.join(parts)}."] if parts else []


def header(cfg: ReproduceConfig, table: str, table_: tables.Table, notices: list[str] = ()) -> str:
    simulated = table_.simulated
    llm = f"{cfg.llm}" + (f" at {cfg.base_url}" if cfg.base_url else "")
    lines = [f"# {tables.TITLES[table]}", "",
             f"LLM: {llm}" + (" — SIMULATED (noisy oracle: the expert's action with noise, not a language model)"
                              if simulated else ""),
             f"Seeds: {cfg.n_seeds} per cell (evaluated seeds 0-{cfg.n_seeds - 1}; thresholds calibrated on seeds "
             f"{calibration_seeds(cfg)['first_seed']}- along expert episodes from env.reset_random, none of their "
             f"scored states an evaluated start state). Ours: mean ± standard error over seeds; "
             f"paper: as printed, {tables.PAPER_LLM.get(table, 'GPT-4-Turbo')}, 10 seeds.",
             f"Command: python -m experiments.reproduce {table} --llm {cfg.llm}"
             + (f" --base-url {cfg.base_url}" if cfg.base_url else "")
             + (f" --seeds {cfg.seeds}" if cfg.seeds is not None else "")
             + (f" --critic-seeds {cfg.critic_seeds}" if cfg.critic_seeds is not None else "")
             + (" --quick true" if cfg.quick else "") + (" --arms true" if cfg.arms else "")
             + "".join(f" {flag(k)} {getattr(cfg, k)}" for k in DEPARTURES if getattr(cfg, k) is not None)
             + (f" --data-llm {cfg.data_llm}" if cfg.data_llm else "")]
    lines += critics_lines(cfg, table)
    family = tables.family_text(table_)
    if family:
        lines.append(f"Tests: {family}; {tables.star_rule(table_)}.")
    if simulated:
        lines.append("The noisy oracle reads the simulator state, not the prompt: history, notices and feedback text "
                     "do not change its answers (each query draws afresh), so methods that differ only in their prompts "
                     "(RoCo, RoCo-L, RoCo-P; the history of any method) give the same episodes. What it measures is "
                     "what the checks and the critic's filtering do with a noisy proposer.")
    if table == "tokens":
        lines.append(table_.notes[0])           # who counted the tokens
    if simulated and table == "open-llm":
        lines.append(OPEN_LLM_SIMULATED)
    if cfg.table_only:
        seeds = sorted({c.seeds for c in table_.cells if c.ours})
        if seeds == [cfg.n_seeds] and all(c.ours for c in table_.cells):
            lines.append(f"Written from the finished episodes (--table-only): every cell has all its seeds ({cfg.n_seeds} per cell).")
        else:
            lines.append(f"PARTIAL: written from the episodes finished so far (--table-only): {seeds} seeds per cell "
                         f"('-' cells were not run).")
    if cfg.arms:
        lines.append("ARMS: the robot arms' motion planning verifies every rule-legal joint action (reach, IK, "
                     "collisions; docs/arms.md); the critics are the tasks' own, trained without arms.")
    if cfg.quick:
        lines.append("QUICK: small critics and few seeds (a pipeline check): these numbers are not results.")
    lines += list(notices)
    for k, paper in DEPARTURES.items():
        if getattr(cfg, k) is not None:
            lines.append(f"Departure: {flag(k)} {getattr(cfg, k)} (the paper: {paper}).")
    return "\n".join(lines) + "\n"


OPEN_LLM_SIMULATED = (
    "NOT AN OPEN MODEL: the same SIMULATED run as the roco table's sweep/Y2_G3 cells under Llama-3.1-70B's settings. "
    "The noisy oracle samples no text, so temperature 0 and top_p 0.1 change none of its answers: these cells are "
    "what the roco table's sweep/Y2_G3 cells would be with this table's critics, not what Llama-3.1-70B does; "
    "the paper's values beside them are the real model's.")


def critics_lines(cfg: ReproduceConfig, table: str) -> list[str]:
    """The header's line on a TABLE's critics per task (none for a table without ReAd methods or with one critic each)."""
    k = cfg.critics_per_task(table)
    names = ("roco", "overcooked") if table == "tokens" else (table,)
    if k == 1 or table == "tokens" or not any(critic_tasks(r) for t in names for r in runs_of(t)):
        return []
    return [f"Critics: {k} per task (train_critic --seeds {k}: the same data, another initialisation, batch order and "
            f"held-out split each), each calibrated on its own and evaluated on the same episode seeds; the methods "
            f"without a critic ran once, their episodes shared by every critic's family."]


def run(cfg: ReproduceConfig) -> list[Path]:
    """Reproduce cfg's TABLE (every table for "all"); the table folders."""
    compilation_cache.enable()
    todo = TABLE_NAMES if cfg.table == "all" else (cfg.table,)
    if cfg.arms:          # every task must have arms, before any critic trains
        import readjax.envs
        for task in dict.fromkeys(t for name in todo for s in (("roco", "overcooked") if name == "tokens" else (name,))
                                  for r in runs_of(s) for t in r.tasks):
            readjax.envs.check_arms(task)
    return [reproduce_table(cfg, t) for t in todo]

"""Reproduce one of the paper's tables: critics, thresholds, evaluations, the table.

`ReproduceConfig` is `python -m experiments.reproduce`'s config (that command's docstring tells
the steps and the folders) and `run(cfg)` what it does: per table, each critic trained (or resumed,
or reused: `readjax.critic.pipeline`) and calibrated on held-out seeds, each run evaluated
(`readjax.planning.evaluation`), then table.md / table.csv / table.png (`readjax.paper.tables`).
What each table runs is `readjax.paper.runs`; the paper's values are `readjax.paper.values`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

import tyro

from readjax import stats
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
quality = lazy_import("readjax.critic.quality")


# What --quick changes in a critic (TrainCriticConfig fields), and its calibration's expert seeds.
QUICK_CRITIC = {"episodes": 24, "steps": 300, "batch": 64, "agreement_states": 8, "agreement_rollouts": 2,
                "ranking_states": 8, "ranking_rollouts": 2}
QUICK_LLM_EPISODES = 4
QUICK_CALIBRATION_SEEDS = 2
DEPARTURES = {"critic_steps": "9e5 training steps", "critic_batch": "batch 32",
              "critic_llm_episodes": "60-1,400 LLM-policy trajectories per level"}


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
    out: str = "outputs/reproduce"      # the folder of the tables (OUT/TABLE/) and, unless --critics, the critics
    critics: Optional[str] = None       # the folder of the critics (default --out): share them between LLMs' runs
    concurrency: int = arg(1, lo=1, hi=256, help="episodes in flight (server backends)")
    quick: bool = False                 # small critics and 1 seed: the pipeline in minutes (a check, not results)
    critic_steps: Optional[int] = arg(None, lo=1, help="a departure from the paper (named in the table's header): train_critic --steps; default its 9e5")
    critic_batch: Optional[int] = arg(None, lo=1, hi=1_000_000, help="a departure: train_critic --batch; default its 32")
    critic_llm_episodes: Optional[int] = arg(None, lo=2, help="a departure: LLM-policy episodes per critic; default the paper's trajectory counts (60-1,400 per level)")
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

    def table_dir(self, table: str) -> Path:
        """OUT/TABLE, or OUT/TABLE-arms with --arms true (runs with and without arms apart)."""
        return Path(self.out) / (f"{table}-arms" if self.arms else table)


def uses_llm_data(task: str) -> bool:
    """The paper trained DV-RoCoBench critics on LLM-policy data and Overcooked ones on expert data."""
    return not task.startswith("overcooked/")


def critic_dir(cfg: ReproduceConfig, task: str, mix: Optional[int] = None) -> Path:
    """DIR/critics[-quick][-steps6000-batch256...]/TASK[@DATA-LLM][-llmX]: critics of other
    settings apart; critics of expert data only (Overcooked, the 0% mix) have no LLM in the name."""
    name = "critics" + ("-quick" if cfg.quick else "") + "".join(
        f"-{k.removeprefix('critic_').replace('_', '')}{getattr(cfg, k)}" for k in DEPARTURES if getattr(cfg, k) is not None)
    default_share = 100 if uses_llm_data(task) else 0
    llm_share = mix if mix is not None else default_share
    if llm_share == default_share:
        mix = None                      # the task's default critic (data-mix's 100% on DV-RoCoBench)
    parts = ([slug(cfg.data_llm or cfg.llm)] if llm_share else []) + ([f"llm{mix}"] if mix is not None else [])
    return Path(cfg.critics or cfg.out) / name / (task + ("@" + "-".join(parts) if parts else ""))


def critic_config(cfg: ReproduceConfig, task: str, mix: Optional[int], out: Path) -> TrainCriticConfig:
    """The training config of one critic of a table."""
    from readjax.envs import profile
    fields = {"task": task, "out": str(out), "progress": cfg.progress, "wandb_mode": "disabled"}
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
                  "agreement_rollouts": cfg.agreement_rollouts}
    fields.update({k: v for k, v in departures.items() if v is not None})
    return TrainCriticConfig(**({**QUICK_CRITIC, **fields} if cfg.quick else fields))


def find_critic(cfg: ReproduceConfig, task: str, mix: Optional[int] = None) -> Path:
    """Where a table's critic is: critic_dir when reproduce has started it there, else a finished
    train_critic run of the same configuration anywhere under the critics root (e.g. the folders of
    `train_critic --task 'sweep/*' ... --out ROOT/critics`, named TASK, not TASK@LLM, and spelled
    --behavior llm or without --llm-episodes: run_dir.identity), else critic_dir (to train)."""
    own = critic_dir(cfg, task, mix)
    if (own / "config.json").exists():
        return own
    return run_dir.find_run(Path(cfg.critics or cfg.out), critic_config(cfg, task, mix, own)) or own


def ensure_critic(cfg: ReproduceConfig, task: str, mix: Optional[int] = None) -> Path:
    """Train (or resume, or reuse) a critic, and calibrate it when critic.json has no calibration,
    one without ReAd-S's alphas, or one measured on seeds the tables evaluate (0 .. --seeds - 1) or
    on states their episodes start from: thresholds are always fit on held-out states
    (calibrate's default, from env.reset_random, on `calibration_seeds`)."""
    out = find_critic(cfg, task, mix)
    pipeline.run(critic_config(cfg, task, mix, out))
    meta = json.loads((out / "critic.json").read_text())
    cal = meta.get("calibration")
    if not isinstance(cal, dict) or "local" not in cal or calibration.overlap(meta, range(cfg.n_seeds)) \
            or calibration.start_overlap(meta, critic_env(meta), range(cfg.n_seeds)):
        ccfg = calibration.CalibrateConfig(critic=str(out), progress=cfg.progress, **calibration_seeds(cfg))
        record = calibration.calibrate(score.load(out), ccfg)
        calibration.store(out, record)
        print(f"{task}: calibrated from env.{record['starts']} on seeds {calibration.seed_text(record['seeds'])}: "
              f"alpha {record['alpha']:g}, "
              f"ReAd-S " + ", ".join(f"{w} {a['alpha']:g}" for w, a in record["local"]["agents"].items()))
    return out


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
        concurrency=cfg.concurrency, progress=cfg.progress, arms=cfg.arms, new_run=True)


def evaluate_run(cfg: ReproduceConfig, table: str, run: Run) -> Path:
    """The evaluation of one Run (critics first when it has ReAd methods); its folder."""
    critics = tuple(str(d) for d in run_critics(cfg, run))
    ecfg = eval_config(cfg, table, run, critics)
    out = run_folder(ecfg)
    rows = evaluation.run(ecfg)
    left = sum(r["incomplete"] for r in rows)
    if left:
        raise IncompleteRun(f"{out}: {left} episode(s) incomplete (queries failed for server reasons); "
                            f"run the same command again to retry them")
    return out


def run_critics(cfg: ReproduceConfig, run: Run) -> list[Path]:
    """The critics a Run's ReAd methods score with, each trained and calibrated when missing."""
    return [ensure_critic(cfg, t, run.mix) for t in critic_tasks(run)]


def critic_tasks(run: Run) -> tuple[str, ...]:
    """The tasks whose critics a Run needs (none when it has no ReAd method)."""
    from readjax.planning import methods
    return run.tasks if any(m in methods.NEEDS_CRITIC for m in run.methods) else ()


class IncompleteRun(UserError):
    """Some episodes' queries failed for server reasons: the table would count fewer seeds."""


def rows_of(folder: Path) -> list[dict]:
    return json.loads((folder / "summary.json").read_text())["rows"]


def run_folder(ecfg: evaluation.EvaluateConfig) -> Path:
    """The folder evaluate runs `ecfg` in: --out, or its run-N of this identity and these critics."""
    prints = {score.read_meta(d)["task"]: run_store.critic_record(d) for d in ecfg.critic}
    out = Path(ecfg.out)
    return run_store.choose_run(out, run_store.run_identity(ecfg), prints, True) if out.is_dir() else out


def finished_rows(cfg: ReproduceConfig, table: str, run: Run) -> list[dict]:
    """--table-only: the summary rows of the episodes a Run has finished so far (its seeds
    first_seed .. --seeds - 1) in the folder of its current critics and settings, running
    nothing; a run not started gives no rows."""
    from readjax.planning import summary
    critics = tuple(str(d) for d in (find_critic(cfg, t, run.mix) for t in critic_tasks(run)) if (d / "critic.json").exists())
    path = run_folder(eval_config(cfg, table, run, critics)) / episode_log.EPISODES
    seeds = range(cfg.n_seeds)
    eps = [e for e in episode_log.load_episodes(path)
           if e["task"] in run.tasks and e["method"] in run.methods and int(e["seed"]) in seeds
           and e.get("disturb_at") == run.disturb_at]
    return summary.summarize(eps)


def run_rows(cfg: ReproduceConfig, table: str, run: Run) -> list[dict]:
    return finished_rows(cfg, table, run) if cfg.table_only else rows_of(evaluate_run(cfg, table, run))


# ------------------------------------------------------------------ one table
def reproduce_table(cfg: ReproduceConfig, table: str) -> Path:
    """Run one TABLE and write DIR/TABLE/table.{md,csv,png}; returns DIR/TABLE."""
    folder = cfg.table_dir(table)
    if cfg.critics_only:
        return critics_of(cfg, table, folder)
    if table == "tokens":
        sources = {t: [run_rows(cfg, t, r) for r in runs_of(t)] for t in ("roco", "overcooked")}
        data_tokens = {t: critic_data_tokens(cfg, tasks) for t, tasks in (("roco", ROCO_LEVELS),
                                                                          ("overcooked", OVERCOOKED))}
        table_ = tables.tokens_table(sources, data_tokens, values.TOKENS)
    else:
        results = {r.name: run_rows(cfg, table, r) for r in runs_of(table)}
        from readjax.planning import methods
        built = proposer.build(results, runs_of(table)) if table == "proposer" else tables.build(table, results)
        table_ = tables.mark_gate(built, gate_failures(cfg, table), methods.NEEDS_CRITIC)
    folder.mkdir(parents=True, exist_ok=True)
    present = [d for d in table_critics(cfg, table) if (d / "critic.json").exists()]
    notices = critic_notices(cfg, present) + (mix_sizes(cfg) if table == "data-mix" else [])
    table_.write(folder, header=header(cfg, table, table_, notices))
    used = [] if cfg.table_only else present     # trained above: only their folders
    if used:
        (folder / "critics.md").write_text(f"# Critics of {table}\n\n" + tables.critics_markdown(used))
    print(f"wrote {folder / 'table.md'}, table.csv, table.png" + (", critics.md" if used else ""))
    return folder


def table_critics(cfg: ReproduceConfig, table: str) -> list[Path]:
    """The folders of the critics a TABLE's runs score with (tokens: the roco and overcooked runs')."""
    return list(dict.fromkeys(find_critic(cfg, task, r.mix) for t in (("roco", "overcooked") if table == "tokens" else (table,))
                              for r in runs_of(t) for task in critic_tasks(r)))


def critics_of(cfg: ReproduceConfig, table: str, folder: Path) -> Path:
    """--critics-only: every critic of the TABLE trained (or reused) and calibrated, DIR/TABLE/critics.md."""
    for t in (("roco", "overcooked") if table == "tokens" else (table,)):
        for r in runs_of(t):
            run_critics(cfg, r)
    used = table_critics(cfg, table)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "critics.md").write_text(f"# Critics of {table}\n\n" + tables.critics_markdown(used))
    print(f"{len(used)} critic(s) of {table} ready; wrote {folder / 'critics.md'} (no evaluation: --critics-only)")
    return folder


def critic_data_tokens(cfg: ReproduceConfig, tasks) -> Optional[int]:
    """The LLM tokens that collecting the critics' data cost (train_critic's metrics `data_tokens`);
    None when no critic of these tasks used LLM data."""
    total, any_llm = 0, False
    for t in tasks:
        p = find_critic(cfg, t) / "metrics.json"
        if p.exists():
            n = json.loads(p.read_text()).get("data_tokens")
            if n is not None:
                total, any_llm = total + int(n), True
    return total if any_llm else None


def gate_failures(cfg: ReproduceConfig, table: str) -> dict[tuple[str, Optional[int]], str]:
    """Why each critic of a TABLE that fails its quality gate fails it, by (task, mix): what the
    table's † marks say; a critic not found (--table-only elsewhere) is one whose gate is unknown."""
    failing = {}
    for r in runs_of(table):
        for task in critic_tasks(r):
            path = find_critic(cfg, task, r.mix) / "critic.json"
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
    for x in MIXES:
        p = find_critic(cfg, "sweep/Y3_G3", x) / "metrics.json"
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
             + (f" --seeds {cfg.seeds}" if cfg.seeds is not None else "") + (" --quick true" if cfg.quick else "") + (" --arms true" if cfg.arms else "")
             + "".join(f" {flag(k)} {getattr(cfg, k)}" for k in DEPARTURES if getattr(cfg, k) is not None)
             + (f" --data-llm {cfg.data_llm}" if cfg.data_llm else "")]
    family = tables.family_text(table_)
    if family:
        lines.append(f"Tests: {family}; * marks a Holm-adjusted p < {stats.ALPHA:g}.")
    if simulated:
        lines.append("The noisy oracle reads the simulator state, not the prompt: history, notices and feedback text "
                     "do not change its answers (each query draws afresh), so methods that differ only in their prompts "
                     "(RoCo, RoCo-L, RoCo-P; the history of any method) give the same episodes. What it measures is "
                     "what the checks and the critic's filtering do with a noisy proposer.")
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

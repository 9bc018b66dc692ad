"""train_critic's configuration: the command's flags (`TrainCriticConfig`, what
`python -m experiments.train_critic` parses) and one task's checked run (`Job`, what
readjax.critic.pipeline.prepare builds and `start` runs).

Jax-free at import (the command's --help imports it): readjax.critic.llm_data is imported at the
first use of `shares`."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Literal, Optional

from readjax.config import arg, lazy_import, validate
from readjax.errors import UserError
from readjax.names import Behavior
from readjax.planning.llm import SPEC_HELP
from readjax.wandb_log import WandbMode

llm_data = lazy_import("readjax.critic.llm_data")
if TYPE_CHECKING:
    from readjax.critic.collect import CollectConfig


@dataclasses.dataclass(frozen=True)
class TrainCriticConfig:
    """Train a ReAd critic: one head per agent subset, Monte-Carlo return regression."""

    task: str | tuple[str, ...]          # the task, e.g. overcooked/cramped_room (readjax.envs.names()), or several names and globs ('sweep/*' sort/sort1): a critic each, in OUT/TASK
    out: str                             # the run's folder: checkpoints, critic.json, config.json, metrics.json
    behavior: Optional[Behavior] = None  # the data's rollout policy; default: the task profile's (expert on Overcooked, else eps-expert); llm: the LLM policy
    mix: Optional[str] = None            # llm:X,expert:Y: percent of the samples from the LLM policy and from the expert
    llm: Optional[str] = arg(None, help=f"the LLM policy's backend: {SPEC_HELP} (needed when the LLM part has a share)")
    base_url: Optional[str] = None       # the LLM's OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1
    llm_episodes: Optional[int] = arg(None, lo=1, hi=1_000_000, help="LLM-policy episodes; default: the paper's trajectory count for the task")
    arms: bool = False                  # the tabletop task with its robot arms (docs/arms.md): every collected joint action is planned by the arms, a failed motion leaves the state as it was; the critic then scores only tasks with arms (evaluate --arms true). Slow: the host planner steps one environment at a time, for the data and the sign check's rollouts (pass small --agreement-states / --agreement-rollouts; its rate: docs/arms.md)
    # The defaults of CollectConfig, TrainConfig and ModelConfig, written out: their modules import jax
    # (tests/test_cli.py checks that they are equal).
    eps: float = arg(0.2, lo=0.0, hi=1.0, help="eps-expert: the chance that an agent acts at random instead")
    random_start: float = arg(0.5, lo=0.0, hi=1.0, help="the fraction of episodes started from reset_random")
    explore: float = arg(1.0, lo=0.0, hi=1.0, help="the fraction of episodes with one uniformly random joint action")
    refused_as_wait: Optional[bool] = arg(None, help="also record each collected step whose joint action the rules refused as an all-WAIT step (same state, same return); default: the task profile's (true on DV-RoCoBench)")
    explore_legal: Optional[float] = arg(None, lo=0.0, hi=1.0, help="the fraction of the collection's exploring actions drawn as a legal, not all-WAIT joint action instead of a uniform random one; default: the task profile's (0 on every family today)")
    episodes: Optional[int] = arg(None, lo=1, hi=100_000_000, help="collected episodes; default: the task profile's (300,000 on Overcooked, 20,000 on Sort Cubes, 10,000 on sandwich/recipe4, else 2,000)")
    data: tuple[str, ...] = ()          # .npz datasets or episodes.jsonl logs to train on; no collection then
    gamma: float = arg(0.8, lo=0.0, hi=1.0, lo_open=True, help="the discount of the Monte-Carlo returns")
    steps: int = arg(900_000, lo=1, help="training iterations (the paper's 9e5)")
    batch: int = arg(32, lo=1, hi=1_000_000, help="samples per step (the paper's 32)")
    lr: float = arg(1e-3, lo=0.0, lo_open=True, hi=1.0, help="Adam's learning rate (the paper's 1e-3)")
    lr_schedule: Literal["constant", "cosine"] = "cosine"   # cosine: decayed to 0 over --steps
    chunk: Optional[int] = arg(None, lo=1, help="steps per jitted call (progress, logging and model-selection granularity); default: the task profile's (250 on DV-RoCoBench), else min(10,000, max(100, steps / 20))")
    patience: Optional[int] = arg(None, lo=0, help="stop training once the held-out MSE has not improved for this many chunks; 0: every step; default: the task profile's (80 on DV-RoCoBench, 0 on Overcooked)")
    checkpoint_seconds: float = arg(60.0, lo=0.0, help="wall seconds between checkpoints; 0: every chunk")
    hidden: int = arg(256, lo=1, hi=65536, help="units per hidden layer (the paper's 256)")
    depth: int = arg(1, lo=1, hi=16, help="hidden layers (the paper's 1)")
    held_out: float = arg(0.1, lo=0.0, hi=0.9, lo_open=True, help="the fraction of episodes kept out for MSE / R^2")
    fused: bool = False                 # GPU: all heads' forward + backward in one Pallas kernel
    seed: int = arg(0, lo=0, help="the seed of collection, split and training")
    seeds: int = arg(1, lo=1, hi=4096, help="critics trained in one vmapped program, seeds --seed .. --seed+K-1 on one dataset (OUT/seed_i, OUT/seeds.json)")
    agreement_states: int = arg(0, lo=0, help="states of the advantage-sign check against WAIT by Monte-Carlo rollouts (a diagnostic beside the ranking check, docs/critic.md; 512 is its earlier default); 0: not run")
    agreement_rollouts: int = arg(32, lo=1, help="Monte-Carlo rollouts per state and action of that check")
    ranking_states: int = arg(128, lo=0, hi=1_000_000, help="states of each split of the ranking check, the planner-like candidates the critic is selected and gated on (docs/critic.md); 0: no ranking check (selection by held-out MSE, a gate without its ranking part)")
    ranking_candidates: int = arg(6, lo=2, hi=64, help="noisy-oracle proposals drawn per state of the ranking check (duplicates dropped)")
    ranking_rollouts: int = arg(16, lo=2, hi=4096, help="Monte-Carlo rollouts per candidate of the ranking check")
    ranking_llm_episodes: int = arg(16, lo=0, hi=100_000, help="data with an LLM part collected by this run: episodes of the LLM policy run apart (seeds of their own, never trained on) whose logged states the critic is gated on (OUT/llm_check_episodes.jsonl; docs/critic.md); 0: gated on the data policy's jitted stand-in's states")
    wandb_mode: WandbMode = "offline"   # $WANDB_MODE wins when set
    wandb_project: str = "readjax"      # the wandb project of the run
    progress: bool = True               # progress bars (false: quiet, e.g. in CI logs)
    coordinator: Optional[str] = None   # several processes: process 0's HOST:PORT, the same in every process (default: $JAX_COORDINATOR_ADDRESS)
    num_processes: Optional[int] = arg(None, lo=1, hi=65_536, help="processes (hosts) running this command together; default: JAX's cluster detection (srun, mpirun), else 1")
    process_id: Optional[int] = arg(None, lo=0, hi=65_535, help="this process's index, 0 .. --num-processes - 1 (process 0 writes the files)")
    jobs: int = arg(1, lo=1, hi=64, help="several tasks: critics trained at once, each task in a worker process of its own (a GPU's memory split between them: XLA_PYTHON_CLIENT_MEM_FRACTION 0.9 / JOBS unless set), each worker's output in OUT/TASK/train_critic.log")

    def __post_init__(self):
        validate(self)
        if self.process_id is not None and self.num_processes is not None and self.process_id >= self.num_processes:
            raise UserError(f"--process-id {self.process_id} must be below --num-processes {self.num_processes}")
        if self.jobs > 1 and self.num_processes not in (None, 1):
            raise UserError(f"--jobs {self.jobs} runs tasks side by side on one host: not with --num-processes "
                            f"{self.num_processes} (pass one of them)")
        if self.mix is not None and self.behavior is not None:
            raise UserError("--behavior and --mix both choose the data: pass one (--behavior llm is --mix "
                            "llm:100,expert:0)")
        shares = self.shares()
        if shares is not None and self.data:
            raise UserError("--data trains on the given files, --behavior llm and --mix collect data: pass one or the other")
        if shares is not None and shares["llm"] and not self.llm:
            asked = "--behavior llm" if self.mix is None else f"--mix {self.mix}"
            raise UserError(f"{asked} collects LLM-policy episodes: pass --llm SPEC (e.g. --llm noisy-oracle:eps=0.3, "
                            f"or --llm openai:MODEL --base-url URL)")

    def shares(self) -> dict[str, int] | None:
        """The data's parts by percent of the samples ({"llm": X, "expert": Y}); None: one rollout
        behaviour (--behavior other than llm, or the profile's)."""
        if self.mix is not None:
            return llm_data.parse_mix(self.mix)
        return {"llm": 100, "expert": 0} if self.behavior == "llm" else None


@dataclasses.dataclass(frozen=True)
class Job:
    """One task's run whose checks have passed: what readjax.critic.pipeline.start collects, trains and writes."""

    cfg: TrainCriticConfig
    env: Any
    mode: str                      # the wandb mode
    config: dict                   # what config.json holds (run_dir.config_record)
    shares: dict | None            # cfg.shares()
    behavior: str                  # what the data is, as critic.json and the printout name it
    episodes: int                  # the rollout behaviour's (or the expert part's) episodes
    n_llm: int | None              # the LLM policy's episodes
    coll: CollectConfig            # the rollouts' config (the sign check's too)

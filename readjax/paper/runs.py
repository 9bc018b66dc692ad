"""What each of `experiments.reproduce`'s tables runs: its tasks, methods, disturbances and critic
mixes. Its own module (jax-free) because both the runner (`reproduce`) and the table builder
(`tables`) read it."""

from __future__ import annotations

import dataclasses
import re
from typing import Literal, Optional

from readjax.names import LEVELS

TABLES = {       # TABLE (the first word): what it reproduces; `runs_of` holds what each one runs
    "roco": "the DV-RoCoBench table (14 levels) and its figure, with ReAd at the paper's alpha = 0 beside it",
    "overcooked": "the Overcooked-AI table, both layouts",
    "disturbance": "Table 1: read-s roco roco-l roco-p on sandwich/recipe3, reset after n = 0, 1, 2, 3 steps",
    "single-step": "Table 2: read-j, read-s and their single-step variants on sweep/Y3_G3",
    "data-mix": "Table 7: critics from LLM:expert sample mixes 0:100 ... 100:0, read-j and read-s on sweep/Y3_G3",
    "tokens": "Tables 8 and 9: tokens per method for planning and for the critics' data (from roco and overcooked)",
    "open-llm": "Table 10: sweep/Y2_G3 at temperature 0 and top_p 0.1 unless given (pass --base-url)",
    "proposer": "SIMULATED: read-j read-s central against the noisy oracle's eps 0.1-0.9 on three levels, the same critics",
    "all": "every table above",
}
TABLE_NAMES = tuple(t for t in TABLES if t != "all")
Table = Literal[tuple(TABLES)]
ROCO_LEVELS = tuple(f"{family}/{level}" for family, levels in LEVELS.items() for level in levels)
OVERCOOKED = ("overcooked/cramped_room", "overcooked/forced_coordination")
PAPER_ALPHA = 0.0     # the paper's rule: a proposal passes when its advantage score is >= 0 (its Section 3.3)
MIXES = (0, 25, 50, 75, 100)       # percent of the critic's samples from the LLM policy (the rest: expert)
PROPOSER_EPS = (0.1, 0.3, 0.5, 0.7, 0.9)   # the proposer sweep's noisy-oracle mistake rates
PROPOSER_LEVELS = ("sweep/Y2_G2", "sort/sort2", "sandwich/recipe2")


@dataclasses.dataclass(frozen=True)
class Run:
    """One `experiments.evaluate` run (one --out): tasks x methods at one disturb_at, each task's
    critic by key (`critic_dir`), optional LLM setting overrides (open-llm; proposer: its own LLM,
    the critics still those of --llm's data), optionally ReAd's alpha fixed (`threshold`: evaluate
    --threshold; the paper's rule is 0)."""
    name: str
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    disturb_at: Optional[int] = None
    mix: Optional[int] = None           # data-mix: the critics' LLM share (percent)
    temperature: Optional[float] = None
    top_p: Optional[float] = None
    threshold: Optional[float] = None   # ReAd's alpha instead of each critic's calibrated one (an ablation)
    llm: Optional[str] = None           # proposer: the LLM this run plans with (default --llm)


def slug(spec: str) -> str:
    """An LLM spec as a folder name (openai:gpt-4o at a URL -> openai_gpt-4o), as in the critics'
    folders TASK@SLUG."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", spec).strip("_")


def runs_of(table: str) -> list[Run]:
    if table == "roco":
        return [Run("runs", ROCO_LEVELS, ("read-s", "read-j", "roco", "central", "react", "reflexion", "mindagent")),
                Run("alpha0", ROCO_LEVELS, ("read-s", "read-j"), threshold=PAPER_ALPHA)]
    if table == "overcooked":
        return [Run("runs", OVERCOOKED, ("read-j", "central", "react", "reflexion", "mindagent"))]
    if table == "disturbance":
        return [Run(f"n{n}", ("sandwich/recipe3",), ("read-s", "roco", "roco-l", "roco-p"), disturb_at=n)
                for n in range(4)]
    if table == "single-step":
        return [Run("runs", ("sweep/Y3_G3",), ("read-j", "read-j-single", "read-s", "read-s-single"))]
    if table == "data-mix":
        return [Run(f"mix{x}", ("sweep/Y3_G3",), ("read-j", "read-s"), mix=x) for x in MIXES]
    if table == "open-llm":
        return [Run("runs", ("sweep/Y2_G3",), ("read-j", "central", "react", "reflexion", "mindagent"),
                    temperature=0.0, top_p=0.1)]
    if table == "proposer":
        return [Run(f"eps{e:g}", PROPOSER_LEVELS, ("read-j", "read-s", "central"), llm=f"noisy-oracle:eps={e:g}")
                for e in PROPOSER_EPS]
    raise ValueError(table)

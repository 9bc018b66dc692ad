"""Reproduce one of the paper's tables in one command: critics, thresholds, evaluations, table.

    python -m experiments.reproduce TABLE --llm SPEC [--base-url URL] [--seeds 10] [--critic-seeds K]
        [--out DIR] [--concurrency N] [--quick true]

TABLE is one of (the paper's table it reproduces; `readjax.paper.runs` holds what each one runs):
  roco         the DV-RoCoBench table (14 levels) and its figure: read-s read-j roco central react
               reflexion mindagent, and read-s read-j at the paper's alpha = 0 (its epsilon >= 0 rule)
               beside the calibrated thresholds
  overcooked   the Overcooked-AI table: read-j central react reflexion mindagent on both layouts
  disturbance  Table 1: read-s roco roco-l roco-p on sandwich/recipe3, reset after n = 0, 1, 2, 3 steps
  single-step  Table 2: read-j, read-s and their single-step variants on sweep/Y3_G3
  data-mix     Table 7: critics from LLM:expert sample mixes 0:100, 25:75, 50:50, 75:25, 100:0, then
               read-j and read-s on sweep/Y3_G3
  tokens       Tables 8 and 9: tokens per method for planning and for the critics' data, from the
               roco and overcooked runs (run first when missing; no new queries when they exist)
  open-llm     Table 10: sweep/Y2_G3, read-j central react reflexion mindagent, temperature 0 and
               top_p 0.1 unless given (the paper's Llama-3.1-70B settings; pass --base-url); with the
               noisy oracle its header says it is the same SIMULATED run under those settings
  proposer     not in the paper, SIMULATED: read-j read-s central on sweep/Y2_G2, sort/sort2 and
               sandwich/recipe2 against the noisy oracle's mistake rate eps = 0.1 ... 0.9, the same
               critics and thresholds at every eps (readjax.paper.proposer)
  all          every table above

What it does, in order, every step reused when its output exists (kill it anywhere, run the same
command again: nothing done is lost or repeated):
1. Critics, K per task (--critic-seeds; default 3 for roco and overcooked, 1 for the other tables
   and with --quick), per mix for data-mix, in DIR/critics/TASK (DIR/critics-quick/ with
   --quick; --critics ROOT puts them under ROOT, to share them between runs of other LLMs; the
   folder names the data's LLM and any departure from the paper's settings), shared by the tables: `experiments.train_critic` with the paper's data source — the
   LLM policy (`--behavior llm`, Central Plan with physical verification and last-round history,
   from reset_random starts, the paper's trajectory counts) on DV-RoCoBench, the task profile's
   expert data on Overcooked (as the paper's appendix says). `--data-llm` picks the LLM that
   collects (default: --llm). K > 1: `train_critic --seeds K` trains them together on one data
   set (DIR/critics...-seedsK/TASK/seed_0 .. seed_K-1). train_critic resumes a stopped run and
   leaves a finished one.
2. Thresholds: each critic's calibration (readjax.planning.calibration) on held-out seeds (1000 ...,
   past the evaluated 0 .. --seeds - 1), when critic.json has none or one on the evaluated seeds.
3. Evaluations: `experiments.evaluate` into DIR/TABLE/<run>/ (resumable there; episodes of an
   earlier invocation are kept, incomplete ones run again). With K critics the methods without a
   critic run once there and the ReAd methods once per critic i in DIR/TABLE/<run>/critic_i/, on
   the same episode seeds.
4. DIR/TABLE/table.md and table.csv in the paper's layout with the paper's values beside ours
   (readjax.paper.values), and table.png (grouped bars of SR / ES / NQ with error bars, the
   paper's values as black marks). Every table names the LLM that made it, and says SIMULATED when
   it was the noisy oracle. Each cell is tested against its table's reference method, paired by
   seed, with Holm's adjustment over the table (readjax.paper.tables); a cell with another
   method's episodes is marked "= X", one whose critic fails its quality gate †. With K critics:
   table.csv has every critic's cells (its own tests, Holm over its own family) and their mean;
   a ReAd cell of table.md is the mean over critics with their range [low, high] beside the
   standard error over seeds, starred only where every critic's adjusted test holds with the same
   sign. Tables 8-9 count the noisy oracle's tokens with SmolLM2's tokenizer (llama.cpp), named in
   their header.

--critics-only true stops after steps 1 and 2 (and writes DIR/TABLE/critics.md): train the critics
where a GPU is, evaluate elsewhere with the same --critics ROOT.

--quick: 1 seed unless --seeds is given, 1 critic per task unless --critic-seeds is given, small critics (few episodes and training steps, a short
calibration): the pipeline end to end in minutes, for CI; its numbers mean nothing.
"""

from __future__ import annotations

from pathlib import Path

from readjax.config import guard, parse
from readjax.paper import reproduce
from readjax.paper.reproduce import ReproduceConfig
from readjax.paper.runs import TABLES

PROG = "python -m experiments.reproduce"


def main(argv: list[str] | None = None) -> list[Path]:
    """The command's work (`readjax.paper.reproduce.run`) on its parsed argv: the table folders."""
    cfg = parse(ReproduceConfig, argv, description=__doc__.split("\n")[0], subcommands=("table", TABLES), prog=PROG)
    return reproduce.run(cfg)


if __name__ == "__main__":
    guard(main)

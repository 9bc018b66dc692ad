"""Collect data (unless --data is given), train the ReAd critic, and write DIR/ with the
checkpoint, config.json and metrics.json.

    python -m experiments.train_critic --task overcooked/cramped_room --out runs/critic_cramped
    python -m experiments.train_critic --task sweep/Y3_G3 --out runs/critic_y3g3 --behavior llm \
        --llm openai:MODEL --base-url URL [--llm-episodes N]
    python -m experiments.train_critic --task sweep/Y3_G3 --out DIR --mix llm:50,expert:50 --llm SPEC

Data: a rollout behaviour (--behavior expert | eps-expert | random; the task profile's by
default), the LLM policy's episodes (--behavior llm: appendix F's data-collection planner
`llm-policy`, run by the episode runner from reset_random starts for a --random-start fraction of
the episodes; logged to DIR/llm_episodes.jsonl as each finishes, answers cached in
DIR/llm_cache.sqlite; metrics.json `data_tokens` is what they cost), or a mix of the LLM
policy's and the expert's by sample count (--mix llm:X,expert:Y, `readjax.critic.llm_data.mix`;
--behavior llm is --mix llm:100,expert:0; the expert part is behaviour "expert", the paper's
"optimal policy", --episodes episodes).

--seeds K trains K critics (seeds --seed .. --seed+K-1: their own initialisation, batch order and
held-out split, on one dataset) in one vmapped program (`readjax.critic.seeds`); each is written
to OUT/seed_i/ as a single run's OUT/ is (critic.json, params, action_embeddings.npy,
metrics.json), the mean and spread over seeds to OUT/seeds.json; `readjax.critic.load(OUT,
seed=i)` loads one. With K=1 the run is the single-critic one. Several local devices are used
through jax.sharding (`readjax.sharding`: episodes and batch rows, or the seeds, split over them).

--task takes several names and fnmatch globs over the registered tasks (`--task 'sweep/*'
sort/sort1`): one critic per matching task, each in OUT/TASK (one exact name keeps OUT itself), each
resumed or left as it is like a single run; one after another in this process, or with --jobs N in N
worker processes side by side (one GPU's memory split between them; each task's output in
OUT/TASK/train_critic.log).

Several processes (hosts) run the same command with `--coordinator HOST:PORT --num-processes N
--process-id I` (or JAX's environment; `readjax.sharding.initialize`): the episodes are collected
split over every process's devices, training is data parallel over all of them (the gradients
averaged across processes, the parameters the same in each), and process 0 writes the files and
wandb. --out must be one folder that every process sees (orbax's multi-host checkpoints need that).

A stopped run started again with the same --out resumes where it stopped (the collected
dataset is reused and training continues from the newest checkpoint); a finished one is left as
it is. Every check that bad input can fail (flags, WANDB_MODE, the task, --data, a different
configuration in --out) runs before config.json is written, so a corrected command is not refused.
"""

from __future__ import annotations

from readjax.config import guard, parse
from readjax.critic import pipeline
from readjax.critic.config import TrainCriticConfig

PROG = "python -m experiments.train_critic"


def main(argv: list[str] | None = None) -> dict:
    """One critic's metrics (--seeds K: the summary over seeds); with several tasks, {task: those}
    (`readjax.critic.pipeline.run` on the parsed argv)."""
    return pipeline.run(parse(TrainCriticConfig, argv, description=__doc__.split("\n")[0], prog=PROG))


if __name__ == "__main__":
    guard(main)

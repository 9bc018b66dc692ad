#!/usr/bin/env bash
# `train_critic --task '*'`: every registered task's default critic in one command, JOBS worker
# processes side by side on one machine (--jobs), timed; then benchmarks/critic_selection.py's
# table (selection comparison and gate) over the finished runs.
#   OUTDIR=runs/all JOBS=6 LIMIT=570 bash benchmarks/train_all.sh
# Extra train_critic flags: ARGS="--seed 1". "Cold" needs an empty $READJAX_CACHE/ranking and
# compilation cache (a fresh machine).
set -u
out=${OUTDIR:-runs/critic_all}; jobs=${JOBS:-6}; limit=${LIMIT:-3600}
mkdir -p "$out"
s=$(date +%s)
timeout "$limit" python3 -m experiments.train_critic --task '*' --out "$out" --jobs "$jobs" \
  --progress false --wandb-mode disabled ${ARGS:-} 2>&1 | tee "$out/train_all.log"
echo "train_critic --task '*' --jobs $jobs: exit ${PIPESTATUS[0]}, wall $(( $(date +%s) - s )) s" | tee -a "$out/train_all.log"
python3 benchmarks/critic_selection.py --root "$out"

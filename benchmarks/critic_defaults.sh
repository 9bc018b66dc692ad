#!/usr/bin/env bash
# Default critics with the ranking check, several train_critic processes at once on one machine:
# GROUPS is ';'-separated groups of tasks; each group runs its tasks one after another in one
# stream, the streams side by side, each process with MEM_FRACTION of the GPU's memory. Every
# task's run goes to OUTDIR/FAMILY_LEVEL, its log beside it; last, benchmarks/critic_selection.py
# prints the selection comparison and the gate of every finished run.
#   OUTDIR=runs/defaults LIMIT=540 bash benchmarks/critic_defaults.sh "overcooked/cramped_room sort/sort2;sandwich/recipe4"
# Extra train_critic flags: ARGS="--seed 1".
set -u
out=${OUTDIR:-runs/critic_defaults}; limit=${LIMIT:-540}; frac=${MEM_FRACTION:-0.2}
IFS=';' read -ra groups <<< "$1"
mkdir -p "$out"
start=$(date +%s)
for g in "${groups[@]}"; do
  (
    for t in $g; do
      left=$((limit - ($(date +%s) - start)))
      [ "$left" -gt 10 ] || break
      d="$out/${t//\//_}"
      mkdir -p "$d"
      s=$(date +%s)
      XLA_PYTHON_CLIENT_MEM_FRACTION=$frac timeout "$left" python3 -m experiments.train_critic --task "$t" --out "$d" \
        --progress false --wandb-mode disabled ${ARGS:-} > "$d.log" 2>&1
      echo "$t exit $? wall $(( $(date +%s) - s )) s" >> "$out/streams.log"
    done
  ) &
done
wait
cat "$out/streams.log"
python3 benchmarks/critic_selection.py --root "$out"

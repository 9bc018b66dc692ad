#!/usr/bin/env bash
# The speed rows where users wait (critic, arms, Make Sandwich, evaluate, --seeds 8) in one device call,
# each with its own time limit; each part's output in $OUT/speed-PART.log and a line per part in
# $OUT/speed.txt. "Cold": each part with an empty compilation cache and ranking-label cache of its
# own (only the sentence-embedding cache is carried in: READJAX_CACHE's embeddings).
#   OUT=/tmp/out bash benchmarks/speed_rows.sh [PARTS]      PARTS: any of critic arms sandwich evaluate seeds8
set -u
out=${OUT:?set OUT}; parts=${1:-critic arms sandwich evaluate seeds8}
fresh=$(mktemp -d)
given=${READJAX_CACHE:-/nonexistent}
row() {   # row NAME LIMIT COMMAND...: one part, timed, logged
  local name=$1 limit=$2; shift 2
  mkdir -p "$fresh/$name/cache" && cp -r "$given/embeddings" "$fresh/$name/cache/" 2>/dev/null
  local t0; t0=$(date +%s)
  READJAX_CACHE=$fresh/$name/cache READJAX_COMPILATION_CACHE=$fresh/$name/jax timeout "$limit" "$@" > "$out/speed-$name.log" 2>&1
  echo "$name rc=$? wall $(( $(date +%s) - t0 )) s $(date -u +%FT%TZ)" | tee -a "$out/speed.txt"
}
for p in $parts; do
  case $p in
    critic)   row critic 200 python3 -m experiments.train_critic --task overcooked/cramped_room --out "$fresh/c1" \
                --progress false --wandb-mode disabled
              cp "$fresh/c1/metrics.json" "$out/speed-critic-metrics.json" 2>/dev/null ;;
    arms)     row arms 240 python3 benchmarks/arm_throughput.py --tasks sweep/Y3_G3 --batches 4096 --steps 2 --reps 2 \
                --host-steps 0 --json "$out/speed-arms.json" ;;
    sandwich) row sandwich 180 python3 benchmarks/rocobench_throughput.py --tasks sandwich/recipe4 --batches 16384 \
                --reps 3 --host-steps 0 --json "$out/speed-sandwich.json" ;;
    evaluate) row evaluate 120 python3 benchmarks/evaluate_compile.py --task sweep/Y3_G3 --seeds 3 --json "$out/speed-evaluate.json" ;;
    seeds8)   row seeds8 240 python3 -m experiments.train_critic --task overcooked/cramped_room --seeds 8 --out "$fresh/c8" \
                --progress false --wandb-mode disabled
              cp "$fresh/c8/seeds.json" "$out/speed-seeds8.json" 2>/dev/null ;;
  esac
done

#!/usr/bin/env bash
# Is a critic's training reproducible on this machine, cold? One dataset collected once, then the
# same `train_critic --data` run REPEATS times under each XLA setting, every run in a folder and an
# empty compilation cache of its own (so each one compiles, and on a GPU autotunes, afresh):
#   default        XLA as it comes
#   autotune0      XLA_FLAGS=--xla_gpu_autotune_level=0 (no timing-based choice of GPU kernels)
#   deterministic  XLA_FLAGS=--xla_gpu_deterministic_ops=true
# (GPU flags; a CPU ignores them). benchmarks/critic_repeat.py then compares each setting's runs'
# held-out curves, kept steps and parameters bit for bit with its first run's, prints their
# training seconds, and the collecting run's ranking labels (made beside its collection) against the
# same sets made in turn.
#   OUT=DIR [EPISODES=N] [SETTINGS="default ..."] [LABELS=0] bash benchmarks/critic_repeat.sh [TASK] [STEPS] [REPEATS]
set -u
out=${OUT:?set OUT}; task=${1:-overcooked/cramped_room}; steps=${2:-100000}; repeats=${3:-2}
py=${PYTHON:-python3}
common=(--task "$task" --steps "$steps" --progress false --wandb-mode disabled)
[ -n "${EPISODES:-}" ] && common+=(--episodes "$EPISODES")
declare -A flag=([default]="" [autotune0]="--xla_gpu_autotune_level=0" [deterministic]="--xla_gpu_deterministic_ops=true")
READJAX_COMPILATION_CACHE=$out/collect-jax $py -m experiments.train_critic "${common[@]}" --out "$out/collect" \
  > "$out/collect.log" 2>&1 || { tail -3 "$out/collect.log"; exit 1; }
for setting in ${SETTINGS:-default autotune0 deterministic}; do
  for i in $(seq 1 "$repeats"); do
    flags="${XLA_FLAGS:-} ${flag[$setting]}"
    XLA_FLAGS="${flags# }" READJAX_COMPILATION_CACHE=$out/$setting-$i-jax $py -m experiments.train_critic "${common[@]}" \
      --data "$out/collect/dataset.npz" --out "$out/$setting-$i" > "$out/$setting-$i.log" 2>&1 || tail -3 "$out/$setting-$i.log"
    rm -rf "$out/$setting-$i-jax"
  done
done
labels=$([ "${LABELS:-1}" = 0 ] && echo false || echo true)
$py "$(dirname "$0")/critic_repeat.py" --out "$out" --task "$task" --labels "$labels" --json "$out/repeat.json"

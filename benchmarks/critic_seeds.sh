#!/usr/bin/env bash
# `train_critic --seeds 4` (one program; lax.map and vmap) against 4 sequential single-seed
# processes on one dataset (docs/train-critic.md, "Several seeds in one program").
#   bash benchmarks/critic_seeds.sh [OUT]     (default outputs/seeds_bench)
set -euo pipefail
cd "$(dirname "$0")/.."
export WANDB_MODE=disabled READJAX_COMPILATION_CACHE=off   # every process compiles: no run profits from an earlier one
B=${1:-outputs/seeds_bench}
PY=${PY:-.venv/bin/python}
S="--task overcooked/cramped_room --steps 3000 --batch 64 --agreement-states 32 --agreement-rollouts 4 --progress false"
rm -rf "$B" && mkdir -p "$B"
$PY -m experiments.train_critic $S --episodes 1000 --out "$B/data" --steps 1 > "$B/data.log" 2>&1
D=$B/data/dataset.npz
wall() { local log=$1 t0; shift; t0=$(date +%s.%N); "$@" > "$log" 2>&1; echo "$(date +%s.%N) - $t0" | bc; }
uptime
for mode in map vmap; do
  echo "--seeds 4, $mode: $(wall "$B/$mode.log" env READJAX_SEEDS_MODE=$mode $PY -m experiments.train_critic $S --data "$D" --seeds 4 --out "$B/$mode") s wall"
done
echo "4 sequential: $(wall "$B/seq.log" bash -c "for i in 0 1 2 3; do $PY -m experiments.train_critic $S --data $D --seed \$i --out $B/seq_\$i; done") s wall"
uptime
$PY - "$B" <<'PY'
import json, sys
import jax, numpy as np
import readjax.critic
B = sys.argv[1]
for mode in ("map", "vmap"):
    v = json.load(open(f"{B}/{mode}/seeds.json"))
    print(f"{mode}: training {v['train_seconds']:.1f} s, {4 * v['steps_per_second']:.0f} seed-steps/s")
seq = [json.load(open(f"{B}/seq_{i}/metrics.json")) for i in range(4)]
each = ", ".join(format(m["train_seconds"], ".1f") for m in seq)
print(f"sequential: training {sum(m['train_seconds'] for m in seq):.1f} s in total ({each}), "
      f"{[round(m['steps_per_second']) for m in seq]} steps/s")
for i in range(4):
    a, b = readjax.critic.load(f"{B}/map", seed=i), readjax.critic.load(f"{B}/seq_{i}")
    d = max(float(np.abs(np.asarray(x) - np.asarray(y)).max()) for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)))
    m = json.load(open(f"{B}/map/seed_{i}/metrics.json"))
    print(f"seed {i}: max |param diff| map vs sequential {d:.2e}; joint R^2 {m['r2'][-1]:.4f} vs {seq[i]['r2'][-1]:.4f}")
PY

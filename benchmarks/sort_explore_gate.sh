#!/usr/bin/env bash
# The quality gate of the default Sort Cubes critics of one seed, for each fraction of legal exploring
# actions in FRACTIONS (default "0 1": uniform random, today's default, and legal, --explore-legal 1),
# side by side on this machine: train_critic's defaults otherwise (the 512 x 32 sign check, key
# seed + 7), then one gate table each (benchmarks/critic_gate.py). docs/critic.md, "Model selection
# and the quality gate".
#   bash benchmarks/sort_explore_gate.sh [SEED] [OUT] [FRACTIONS]   (default 2, outputs/sort_explore_gate, "0 1")
#   TASKS='sort/sort1 sort/sort2' narrows the tasks (default 'sort/*'); EPISODES=N collects N episodes
#   instead of the profile's 20,000 (EPISODES=2000: the earlier default).
# On the 2-core CPU a fraction takes ~60-90 min for the five tasks at 20,000 episodes (~40-60 at 2,000).
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${1:-2}; out=${2:-outputs/sort_explore_gate}; fractions=${3:-0 1}; py=${PY:-.venv/bin/python}
read -r -a tasks <<< "${TASKS:-sort/*}"
more=(); [ -z "${EPISODES:-}" ] || more=(--episodes "$EPISODES")
export WANDB_MODE=disabled
for f in $fractions; do
  $py -m experiments.train_critic --task "${tasks[@]}" --seed "$seed" --explore-legal "$f" "${more[@]}" \
    --out "$out/explore-legal-$f" --progress false
done
for f in $fractions; do
  echo "## --explore-legal $f, seed $seed"
  $py benchmarks/critic_gate.py --root "$out/explore-legal-$f"
done

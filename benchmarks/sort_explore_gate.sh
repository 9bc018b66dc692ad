#!/usr/bin/env bash
# The quality gate of the default Sort Cubes critics of one seed, with the data's exploring action
# uniform random (today's default) and legal (--explore-legal true), side by side on this machine:
# train_critic's defaults otherwise (the 512 x 32 sign check, key seed + 7), then one gate table each
# (benchmarks/critic_gate.py). docs/critic.md, "Model selection and the quality gate".
#   bash benchmarks/sort_explore_gate.sh [SEED] [OUT]      (default 2, outputs/sort_explore_gate)
# On the 2-core CPU a side takes ~40-60 min (most of it the five sign checks).
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${1:-2}; out=${2:-outputs/sort_explore_gate}; py=${PY:-.venv/bin/python}
export WANDB_MODE=disabled
for legal in false true; do
  $py -m experiments.train_critic --task 'sort/*' --seed "$seed" --explore-legal $legal \
    --out "$out/explore-legal-$legal" --progress false
done
for legal in false true; do
  echo "## --explore-legal $legal, seed $seed"
  $py benchmarks/critic_gate.py --root "$out/explore-legal-$legal"
done

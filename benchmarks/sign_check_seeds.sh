#!/usr/bin/env bash
# The sign checks of one `train_critic --seeds 4` run (a small cramped_room critic, the persistent
# compilation cache off) from two trees, one after the other: seeds.json's wall and check seconds
# and each seed's check seconds, then whether every seed's figures are the same in both trees.
#
#   bash benchmarks/sign_check_seeds.sh OLD_REV [NEW_REV] [OUT]      (NEW_REV default HEAD)
set -uo pipefail
DEFAULT_OUT=/tmp/sign_check_seeds
. "$(dirname "$0")/two_trees.sh"
for side in old new; do
  tree_add $side
  (cd "$out/tree-$side" && READJAX_COMPILATION_CACHE=off WANDB_MODE=disabled $py -m experiments.train_critic \
     --task overcooked/cramped_room --out "$out/$side" --seeds 4 --episodes 200 --steps 200 --batch 32 \
     --agreement-states 32 --agreement-rollouts 4 --progress false > "$out/$side.log" 2>&1)
  echo "$side ($(rev_of $side)) rc=$?"
  tree_remove $side
done
$py - "$out" <<'PY'
import json, sys
out = sys.argv[1]
for side in ("old", "new"):
    s = json.load(open(f"{out}/{side}/seeds.json"))
    per = [json.load(open(f"{out}/{side}/seed_{i}/metrics.json"))["check_seconds"] for i in range(4)]
    print(f"{side}: wall {s['wall_seconds']:.1f} s, sign checks {s['check_seconds']:.1f} s, per seed "
          + ", ".join(f"{x:.1f}" for x in per))
keys = ("sign_agreement", "pairs_with_sign", "sign_agreement_legal", "legal_pairs_with_sign", "r2", "mc_advantage_abs_mean")
for i in range(4):
    a, b = (json.load(open(f"{out}/{side}/seed_{i}/metrics.json")) for side in ("old", "new"))
    print(f"seed_{i}: the same {', '.join(keys)}: {all(a.get(k) == b.get(k) for k in keys)}")
PY

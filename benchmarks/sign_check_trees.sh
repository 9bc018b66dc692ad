#!/usr/bin/env bash
# The quality gate's sign check of one finished train_critic run, from two trees: the run folder
# copied once per tree with its check taken out (metrics.json's check figures, critic.json's
# quality record), then `train_critic` started again on the copy with the run's flags, which checks
# it again with the same key (seed + 7): each side's wall seconds, and whether the check's figures
# are the same in both trees.
#
#   bash benchmarks/sign_check_trees.sh OLD_REV NEW_REV OUT RUN_DIR [train_critic flags of the run]
#   e.g. bash benchmarks/sign_check_trees.sh 0123abc HEAD /tmp/sct outputs/x/sort/sort1 --task sort/sort1 --seed 2 --explore-legal 0.5
set -uo pipefail
DEFAULT_OUT=/tmp/sign_check_trees
run=$(realpath "${4:?RUN_DIR}"); flags=("${@:5}")
. "$(dirname "$0")/two_trees.sh"
CHECK_KEYS='("sign_agreement", "pairs_with_sign", "sign_agreement_legal", "legal_pairs", "legal_pairs_with_sign",
             "mc_advantage_abs_mean", "critic_vs_mc_correlation", "legal_critic_vs_mc_correlation")'
for side in old new; do
  tree_add $side
  cp -r "$run" "$out/$side"
  $py - "$out/$side" <<PY
import json, sys
d = sys.argv[1]
m = json.load(open(f"{d}/metrics.json"))
for k in $CHECK_KEYS + ("quality", "tol", "rollouts", "pairs"):
    m.pop(k, None)
json.dump(m, open(f"{d}/metrics.json", "w"))
c = json.load(open(f"{d}/critic.json"))
c.pop("quality", None)
json.dump(c, open(f"{d}/critic.json", "w"))
PY
  t0=$(date +%s.%N)
  (cd "$out/tree-$side" && WANDB_MODE=disabled $py -m experiments.train_critic --out "$out/$side" "${flags[@]}" \
     --progress false > "$out/$side.log" 2>&1)
  echo "$side ($(rev_of $side)) rc=$? wall $(echo "$(date +%s.%N) - $t0" | bc) s"
  tree_remove $side
done
$py - "$out" <<PY
import json, sys
a, b = (json.load(open(f"{sys.argv[1]}/{side}/metrics.json")) for side in ("old", "new"))
for k in $CHECK_KEYS:
    print(f"{k}: old {a.get(k)} new {b.get(k)} {'same' if a.get(k) == b.get(k) else 'DIFFERENT'}")
PY

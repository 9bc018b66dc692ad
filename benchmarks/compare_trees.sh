#!/usr/bin/env bash
# Behaviour of two trees side by side: the same small pipeline (a cramped_room critic, a Sort
# critic, calibrate, evaluate with the SIMULATED noisy-oracle, a bad --task) run from a worktree of
# OLD and of NEW, then compared (benchmarks/compare_trees.py): metrics.json / critic.json /
# summary.json field by field (timings left out), the critics' parameters bit for bit, the episodes,
# the logs with the folders' names replaced, exit codes; one `--quick` table (`reproduce single-step
# --quick true`: its own small critic, calibration and episodes) cell for cell. Then short tabletop episodes of both trees
# (benchmarks/tabletop_episodes.py, this tree's script against each tree's library: the jitted
# step, step_host, with and without arms) compared array for array.
#
#   bash benchmarks/compare_trees.sh OLD_REV [NEW_REV] [OUT]      (NEW_REV default HEAD)
#
# NEW_EXTRA / OLD_EXTRA: flags for the Sort critic of one tree only (e.g. NEW_EXTRA="--patience 0"
# where NEW has a flag with a new default that OLD lacks). STEPPERS: the tabletop steppers
# (default "jit host host-arms jit-arms"; jit-arms is the arm planner's cold compile, minutes).
set -uo pipefail
DEFAULT_OUT=/tmp/compare_trees
. "$(dirname "$0")/two_trees.sh"
for side in old new; do
  tree_add $side
  extra=$([ $side = old ] && echo "${OLD_EXTRA:-}" || echo "${NEW_EXTRA:-}")
  (cd "$out/tree-$side" && export WANDB_MODE=disabled && o="$out/$side" && mkdir -p "$o" && {
    $py -m experiments.train_critic --task overcooked/cramped_room --out "$o/crit" --episodes 300 --steps 400 \
      --agreement-states 16 --agreement-rollouts 4 --progress false > "$o/train.log" 2>&1; echo "train $?"
    # shellcheck disable=SC2086
    $py -m experiments.train_critic --task sort/sort1 --out "$o/crit_sort" --episodes 100 --steps 300 --chunk 100 $extra \
      --agreement-states 8 --agreement-rollouts 2 --progress false > "$o/train_sort.log" 2>&1; echo "train_sort $?"
    $py -m experiments.calibrate --critic "$o/crit" --seeds 2 --progress false > "$o/cal.log" 2>&1; echo "calibrate $?"
    $py -m experiments.evaluate --task overcooked/cramped_room --method read-j read-s central --critic "$o/crit" \
      --llm noisy-oracle --seeds 3 --out "$o/eval" --progress false > "$o/eval.log" 2>&1; echo "evaluate $?"
    $py -m experiments.evaluate --task nosuch/task --llm noisy-oracle --out "$o/bad" > "$o/bad.log" 2>&1; echo "bad-task $?"
    $py -m experiments.reproduce single-step --quick true --out "$o/quick" --progress false > "$o/quick.log" 2>&1; echo "quick-table $?"
    # shellcheck disable=SC2086
    PYTHONPATH="$out/tree-$side" $py "$root/benchmarks/tabletop_episodes.py" --out "$o/tabletop" \
      --steppers ${STEPPERS:-jit host host-arms jit-arms} > "$o/tabletop.log" 2>&1; echo "tabletop $?"
  } > "$o/rc") &
done
wait
(cd "$root" && $py benchmarks/compare_trees.py --old "$out/old" --new "$out/new")
rc=$?
(cd "$root" && $py benchmarks/tabletop_episodes.py --compare "$out/old/tabletop" "$out/new/tabletop") || rc=1
tree_remove old; tree_remove new
exit $rc

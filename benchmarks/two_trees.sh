# Sourced by the benchmarks that run one pipeline from two trees (compare_trees.sh,
# sign_check_seeds.sh) with their arguments OLD_REV [NEW_REV] [OUT] and DEFAULT_OUT set:
# old, new, out (emptied), root, py; `rev_of SIDE`; `tree_add SIDE` makes the worktree
# $out/tree-SIDE of that side's revision, `tree_remove SIDE` removes it.
old=${1:?OLD_REV}; new=${2:-HEAD}; out=${3:-$DEFAULT_OUT}
root=$(git rev-parse --show-toplevel); py=${PYTHON:-$root/.venv/bin/python}
rm -rf "$out"; mkdir -p "$out"
rev_of() { if [ "$1" = old ]; then echo "$old"; else echo "$new"; fi; }
tree_add() { git -C "$root" worktree add -q --detach "$out/tree-$1" "$(rev_of "$1")"; }
tree_remove() { git -C "$root" worktree remove --force "$out/tree-$1"; }

#!/usr/bin/env bash
# The GPU measurements still owed (what compiling costs an evaluate process; the paper-setting
# critics, 9e5 steps at batch 32, with their wall time and calibration), as one
# script for the device machine, which has Python 3.12 + CUDA JAX but not our other packages.
#
# Prepare here (ignored folders; carry limit 64 MiB, so the two parts go in two calls; mujoco and
# mujoco-mjx at the versions this machine's venv resolves, 4.2.0 since 2026-12-20):
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
#     --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 --platform any -d .wheels-gpu \
#     mujoco==4.2.0 mujoco-core==4.2.0 mujoco-mjx==4.2.0 pyopengl glfw trimesh etils absl-py flax optax chex \
#     treescope typing_extensions msgpack tqdm pillow tyro docstring-parser typeguard shtab pyyaml
#   git archive 5d3fe52 > .wheels-gpu/old.tar; git archive HEAD > .wheels-gpu/new.tar
#   (part "critics" also needs orbax-checkpoint and its dependencies in .wheels-gpu, and the
#   critics' LLM-policy datasets in outputs/gpu/in/critics/TASK@LLM/dataset.npz plus the
#   sentence-embedding cache in outputs/gpu/in/cache: train_critic then trains on them without
#   collecting again.)
# Run on the device, logging to $OUT as it goes:
#   bash benchmarks/gpu_pending.sh compile      (carry .wheels-gpu)
#   bash benchmarks/gpu_pending.sh critics      (carry .wheels-gpu and outputs/gpu/in)
#   GATE_TASKS="sort/* sandwich/*" [GATE_PARALLEL=4] [GATE_ARGS="--seed 1"] bash benchmarks/gpu_pending.sh gate
#                                                (carry .wheels-gpu and outputs/gpu/cache: the default
#                                                critics' quality gate, benchmarks/critic_gate.py)
#   bash benchmarks/gpu_pending.sh seeds8       (carry .wheels-gpu with seeds-base.tar, and outputs/gpu/cache:
#                                                `train_critic --seeds 8`'s wall time, the tree before and this one)
#   bash benchmarks/gpu_pending.sh physics      (carry .wheels-gpu: the three tabletop families'
#                                                MJX transitions/s)
#   bash benchmarks/gpu_pending.sh arms         (carry .wheels-gpu: the transitions/s of the tasks
#                                                with arms stepped by the jitted arm planner)
#   bash benchmarks/gpu_pending.sh short        (carry .wheels-gpu: arms on sweep/Y3_G3 at 4,096
#                                                beside compile with ROUNDS=1, for ~10 min of budget)
# A critics call cut at the time limit still returns $OUT/root: carry it back as outputs/gpu/in and
# call again; finished critics are kept (train_critic and calibrate resume), the rest go on.
# WHEELS names another wheel folder (e.g. .wheels-crit: .wheels-gpu without pyopengl / glfw, which
# nothing here imports, plus orbax's dependencies, to stay under the carry limit with the data).
set -uo pipefail
part=${1:?compile, critics, gate, seeds8, speed, physics, arms or short}
W=${WHEELS:-.wheels-gpu}
# once per machine: a second part in the same call finds them installed
[ -e /tmp/pyext/.done ] || { python3 -m pip install -q --no-deps --no-index --no-compile --target /tmp/pyext "$W"/*.whl > "$OUT/pip.log" 2>&1 && touch /tmp/pyext/.done; }
export WANDB_MODE=disabled MUJOCO_GL=disable
nvidia-smi --query-gpu=name,memory.used --format=csv | tee "$OUT/gpu.txt"
[ -d /tmp/new ] || [ ! -e "$W"/new.tar ] || { mkdir -p /tmp/new && tar xf "$W"/new.tar -C /tmp/new; }
if [ "$part" = compile ]; then
  mkdir -p /tmp/old && tar xf "$W"/old.tar -C /tmp/old
  for i in $(seq 1 "${ROUNDS:-2}"); do      # ROUNDS=1 when device time is short
    for tree in new old; do      # interleaved, the same benchmark script for both trees
      (cd /tmp/$tree && PYTHONPATH=/tmp/$tree:/tmp/pyext timeout 280 python3 /tmp/new/benchmarks/evaluate_compile.py \
         --task sweep/Y3_G3 --seeds 3 --json "$OUT/$tree$i.json" > "$OUT/$tree$i.log" 2>&1)
      echo "$tree$i rc=$? $(date -u)"
    done
  done
elif [ "$part" = arms ]; then
  # ARMS_TASKS / ARMS_BATCHES narrow it when device time is short (each task and batch is a
  # compile of minutes); the host rows are the CPU's business (docs/benchmarks.md), so none here.
  (cd /tmp/new && PYTHONPATH=/tmp/new:/tmp/pyext timeout "${ARMS_TIMEOUT:-560}" python3 benchmarks/arm_throughput.py \
     --tasks "${ARMS_TASKS:-sweep/Y3_G3,sort/sort4,sandwich/recipe4}" --batches "${ARMS_BATCHES:-4096,16384}" \
     --host-steps 0 --reps 2 --json "$OUT/arms.json" > "$OUT/arms.log" 2>&1)
  echo "arms rc=$? $(date -u)"
elif [ "$part" = gate ]; then
  # The quality gate of the default critics (train_critic's defaults: the profile's data, 9e5 steps at
  # batch 32, the 512 x 32 sign check), GATE_TASKS at a time (patterns, e.g. 'sort/*'), from the tree
  # in the working directory; the embedding cache carried in outputs/gpu/cache. What finishes within
  # GATE_TIMEOUT comes back summarised (gate.md, gate.json) with each critic's json files (gate.tgz).
  # GATE_PARALLEL=N runs N train_critic processes at once, the tasks dealt round-robin (the compiles
  # are CPU-bound and the card has room: each process gets 1/N of 90% of its memory); the critics
  # are the same as one process's (every task's seed is its own), the wall times are not alone.
  # GATE_ARGS adds train_critic flags to every process (e.g. "--seed 1": another seed's critics);
  # GATE_ROOT (default /tmp/gate) and GATE_NAME (default gate: $OUT/gate.md, gate.json, gate.tgz)
  # keep such a run apart from the default one's on a warm machine; GATE_MEM sets each process's
  # share of the card's memory (several gate runs at once, e.g. one per seed: 0.9 / all processes).
  export READJAX_CACHE="$PWD/outputs/gpu/cache"
  n=${GATE_PARALLEL:-1} root=${GATE_ROOT:-/tmp/gate} name=${GATE_NAME:-gate}
  read -r -a tasks <<< "${GATE_TASKS:?}"
  for ((g = 0; g < n; g++)); do
    mine=()
    for ((i = g; i < ${#tasks[@]}; i += n)); do mine+=("${tasks[i]}"); done
    [ ${#mine[@]} -gt 0 ] || continue
    out=$root    # one exact task name writes OUT itself, not OUT/TASK: give it its own folder
    [ ${#mine[@]} -gt 1 ] || [[ "${mine[0]}" == *[*?[]* ]] || out=$root/${mine[0]}
    XLA_PYTHON_CLIENT_MEM_FRACTION=${GATE_MEM:-$(python3 -c "print(round(0.9 / $n, 3))")} PYTHONPATH=$PWD:/tmp/pyext \
      timeout "${GATE_TIMEOUT:-520}" python3 -m experiments.train_critic --task "${mine[@]}" \
      --out "$out" --progress false ${GATE_ARGS:-} > "$OUT/$name$g.log" 2>&1 &
  done
  wait
  echo "$name done $(date -u)" | tee -a "$OUT/${name}0.log"
  PYTHONPATH=$PWD:/tmp/pyext python3 benchmarks/critic_gate.py --root "$root" --json "$OUT/$name.json" > "$OUT/$name.md"
  (cd "$root" && find . -name '*.json' -not -path '*/checkpoints/*' -not -path '*/best_params/*' | tar czf "$OUT/$name.tgz" -T -)
elif [ "$part" = speed ]; then
  # One call for the tabletop speed figures: the MJX expert step before (BASE: the tree of
  # .wheels-gpu/base.tar, `git archive 46bac33`) and after the Make Sandwich physics change, side by
  # side at one batch; the jitted arm planner at 4,096 envs; a Sort critic with 10x the episodes.
  mkdir -p /tmp/base && tar xf "$W"/base.tar -C /tmp/base
  for tree in /tmp/base "$PWD"; do
    (cd "$tree" && PYTHONPATH=$tree:/tmp/pyext timeout 150 python3 benchmarks/rocobench_throughput.py \
       --tasks "${SPEED_TASKS:-sandwich/recipe4,sweep/Y3_G3}" --batches 16384 --steps 2 --reps 2 --host-steps 0 \
       --json "$OUT/physics-$(basename "$tree").json" >> "$OUT/speed.log" 2>&1)
    echo "physics $tree rc=$? $(date -u)" | tee -a "$OUT/speed.log"
  done
  PYTHONPATH=$PWD:/tmp/pyext timeout 170 python3 benchmarks/arm_throughput.py --tasks sweep/Y3_G3 --batches 4096 \
     --host-steps 0 --reps 2 --json "$OUT/arms.json" >> "$OUT/speed.log" 2>&1
  echo "arms rc=$? $(date -u)" | tee -a "$OUT/speed.log"
  export READJAX_CACHE="$PWD/outputs/gpu/cache"
  PYTHONPATH=$PWD:/tmp/pyext timeout 170 python3 -m experiments.train_critic --task sort/sort2 --episodes 20000 \
     --out /tmp/gate20k/sort/sort2 --progress false >> "$OUT/speed.log" 2>&1
  echo "gate20k rc=$? $(date -u)" | tee -a "$OUT/speed.log"
  PYTHONPATH=$PWD:/tmp/pyext python3 benchmarks/critic_gate.py --root /tmp/gate20k > "$OUT/gate20k.md"
elif [ "$part" = seeds8 ]; then
  # `train_critic --seeds 8` on cramped_room at the paper's schedule from BASE (.wheels-gpu/seeds-base.tar,
  # a `git archive` of the tree before) and from this tree, one after the other, each compiling
  # (no compilation cache); the embedding cache carried in. $OUT/seeds8-{base,new}.{log,json}.
  # SEEDS8_SIDES=new runs this tree's alone.
  mkdir -p /tmp/base8 && tar xf "$W"/seeds-base.tar -C /tmp/base8
  export READJAX_CACHE="$PWD/outputs/gpu/cache" READJAX_COMPILATION_CACHE=off
  for side in ${SEEDS8_SIDES:-base new}; do
    tree=$([ $side = base ] && echo /tmp/base8 || echo "$PWD")
    t0=$(date +%s.%N)
    (cd "$tree" && PYTHONPATH=$tree:/tmp/pyext timeout "${SEEDS8_TIMEOUT:-280}" python3 -m experiments.train_critic \
       --task overcooked/cramped_room --seeds 8 --out /tmp/s8-$side --progress false > "$OUT/seeds8-$side.log" 2>&1)
    echo "seeds8 $side rc=$? wall $(echo "$(date +%s.%N) - $t0" | bc) s $(date -u)" | tee -a "$OUT/seeds8.txt"
    cp /tmp/s8-$side/seeds.json "$OUT/seeds8-$side.json" 2>/dev/null
  done
elif [ "$part" = physics ]; then
  (cd /tmp/new && PYTHONPATH=/tmp/new:/tmp/pyext timeout 560 python3 benchmarks/rocobench_throughput.py \
     --tasks sort/sort4,sweep/Y3_G3,sandwich/recipe4 --batches 1024,4096,16384 --host-steps 20 \
     --json "$OUT/physics.json" > "$OUT/physics.log" 2>&1)
  echo "physics rc=$? $(date -u)"
elif [ "$part" = short ]; then
  # A short device budget (~10 min): the arms' speed on one task at one batch beside an evaluate
  # process's compile costs (one round), at once: 70% of the GPU's memory to the batch, 20% to the one env.
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.7 ARMS_TASKS=${ARMS_TASKS:-sweep/Y3_G3} ARMS_BATCHES=${ARMS_BATCHES:-4096} ARMS_TIMEOUT=${ARMS_TIMEOUT:-540} \
    bash "$0" arms > "$OUT/short-arms.txt" 2>&1 &
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 ROUNDS=1 bash "$0" compile > "$OUT/short-compile.txt" 2>&1
  wait
else
  cp -r outputs/gpu/in "$OUT/root"
  export READJAX_CACHE="$OUT/root/cache"
  (cd /tmp/new && PYTHONPATH=/tmp/new:/tmp/pyext timeout 560 python3 -m experiments.reproduce roco \
     --critics-only true --critics "$OUT/root" --out "$OUT/reproduce" --progress false > "$OUT/critics.log" 2>&1)
  echo "critics rc=$? $(date -u)"
  find "$OUT/root" -name checkpoints -type d -prune -exec rm -rf {} +    # the trained critics come back, not their optimiser states
fi

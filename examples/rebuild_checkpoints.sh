#!/usr/bin/env bash
# Rebuilds the diffusion models: the shipped checkpoints in generators/checkpoints/ (seed 0 of
# each problem and generator) and the models of the other seeds that the leaderboards compare
# across (runs/PROBLEM-GENERATOR-seedS). Everything uses the defaults: `bench data`'s default
# dataset for each problem (1,000 problems x 4 uniform starts, IPOPT; tabletop's solved with
# every inequality backed off by 0.02, its preset's margin; two-car solutions slower than 12
# dropped as the authors did) and `bench train`'s default recipe (x_0 prediction; for constrained,
# V scored at the predicted x_0,
# training on the problem's symmetries, 12,000 steps at batch 256, lr 1e-3 with warm-up and
# cosine decay; docs/measurements/models.md#recipe), the same for both problems.
# Resumable: finished datasets and runs are kept, interrupted ones continue.
#   bash examples/rebuild_checkpoints.sh                  # both problems, seeds 0 1 2
#   PROBLEMS=twocar SEEDS=0 bash examples/rebuild_checkpoints.sh
#   GENERATORS="ddpm distilled" bash examples/rebuild_checkpoints.sh  # with one-step students
# A variant of the recipe trains beside the defaults, into runs/PROBLEM-GENERATOR-VARIANT-seedS,
# and ships nothing; the two-car leaderboard's constrained[lambda-0.01] models:
#   PROBLEMS=twocar GENERATORS=constrained VARIANT=lambda0.01 TRAIN_SET="lambda_vio=0.01" \
#     bash examples/rebuild_checkpoints.sh
# Measured on the 2-core development machine: see docs/measurements/models.md#shipped-models.
set -euo pipefail
cd "$(dirname "$0")/.."
PROBLEMS=${PROBLEMS:-"tabletop twocar"}
SEEDS=${SEEDS:-"0 1 2"}
GENERATORS=${GENERATORS:-"ddpm constrained"}
JOBS=${JOBS:-2}  # trainings side by side, one thread each
VARIANT=${VARIANT:-}
TRAIN_SET=${TRAIN_SET:-}  # KEY=VALUE settings of the variant, space-separated
export VARIANT TRAIN_SET
cores=$(nproc)  # before OMP_NUM_THREADS, which nproc obeys
export OMP_NUM_THREADS=1
start=$SECONDS
minutes() { awk -v s="$1" 'BEGIN { printf "%.1f", s / 60 }'; }
export -f minutes

for problem in $PROBLEMS; do
  data="data/$problem-seed0" began=$SECONDS
  if [ -f "$data/metadata.json" ]; then
    bench data --problem "$problem" --seed 0 --out "$data" --resume
  else
    bench data --problem "$problem" --seed 0 --out "$data"
  fi
  echo "dataset $data: $(minutes $((SECONDS - began))) min"
done
data_seconds=$((SECONDS - start))

train() {
  local problem=$1 generator=$2 seed=$3
  local out="runs/$problem-$generator${VARIANT:+-$VARIANT}-seed$seed"
  local resume=() settings=() began=$SECONDS
  [ -f "$out/last.safetensors" ] && resume=(--resume)
  for pair in $TRAIN_SET; do settings+=(--train-set "$pair"); done
  # a one-step student learns from the vanilla model of its seed, trained in the first pass
  [ "$generator" = distilled ] \
    && settings+=(--train-set "teacher=runs/$problem-ddpm-seed$seed/best.safetensors")
  bench train --problem "$problem" --generator "$generator" --data "data/$problem-seed0" \
    --seed "$seed" --device cpu --out "$out" "${resume[@]}" "${settings[@]}" > "$out.log" 2>&1 \
    || { echo "training $out failed; see $out.log" >&2; return 1; }
  echo "trained $out in $(minutes $((SECONDS - began))) min: $(grep 'held-out check' "$out.log" | head -1)"
}
export -f train
mkdir -p runs
# The constraint-aware runs, the longest (their loss rolls the dynamics out), are queued first,
# so that the last runs, side by side, are short ones and end close together; the one-step
# students (distilled) after every other run, since each learns from its seed's ddpm model.
queue() {
  for problem in $PROBLEMS; do for seed in $SEEDS; do
    echo "$problem $1 $seed"
  done; done
}
for generator in $(printf '%s\n' $GENERATORS | grep -x constrained || true) \
                 $(printf '%s\n' $GENERATORS | grep -vx 'constrained\|distilled' || true); do
  queue "$generator"
done | xargs -P "$JOBS" -L 1 bash -c 'train "$@"' _
for generator in $(printf '%s\n' $GENERATORS | grep -x distilled || true); do
  queue "$generator"
done | xargs -r -P "$JOBS" -L 1 bash -c 'train "$@"' _
echo "rebuild took $(minutes $((SECONDS - start))) min (datasets $(minutes "$data_seconds") min) on $cores cores, $JOBS trainings at a time"

[ -n "$VARIANT" ] && exit 0  # a variant ships nothing
mkdir -p generators/checkpoints
for problem in $PROBLEMS; do for generator in $GENERATORS; do
  for suffix in safetensors json; do
    cp "runs/$problem-$generator-seed0/best.$suffix" \
      "generators/checkpoints/$problem-$generator.$suffix"
  done
done; done

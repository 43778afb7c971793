#!/usr/bin/env bash
# Rebuilds the small checkpoints shipped in generators/checkpoints/ (one seed each), so that
# `bench run` needs no training first. Default-scale datasets (100 problems x 10 uniform starts,
# IPOPT; two-car solutions with t > 12 dropped as the authors did), then both diffusion
# generators per problem, 800 epochs each (about 11k optimiser steps at batch 64; 60 epochs were
# far too few: the two-car ddpm's held-out V mean was 311 after 60 and 108 after 800).
# Measured on the 2-core development machine: see README.md.
#   bash examples/rebuild_checkpoints.sh          # all four
#   PROBLEMS=twocar bash examples/rebuild_checkpoints.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PROBLEMS=${PROBLEMS:-"tabletop twocar"}
# one thread per training: the two problems are trained side by side on 2 cores
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
EPOCHS=${EPOCHS:-800}
TRAIN=(--train-set batch_size=64 --train-set lr=1e-3 --train-set weights_dtype=float16
       --train-set checkpoint_every=50)
for problem in $PROBLEMS; do
  extra=()
  [ "$problem" = twocar ] && extra=(--max-final-time 12)
  if [ ! -f "data/$problem-seed0/metadata.json" ]; then
    bench data --problem "$problem" --seed 0 --out "data/$problem-seed0" "${extra[@]}"
  fi
  for generator in ddpm constrained; do
    bench train --problem "$problem" --generator "$generator" --data "data/$problem-seed0" \
      --epochs "$EPOCHS" --seed 0 --out "runs/$problem-$generator-seed0" "${TRAIN[@]}"
    mkdir -p generators/checkpoints
    cp "runs/$problem-$generator-seed0/best.safetensors" \
      "generators/checkpoints/$problem-$generator.safetensors"
    cp "runs/$problem-$generator-seed0/best.json" "generators/checkpoints/$problem-$generator.json"
  done
done

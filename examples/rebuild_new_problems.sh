#!/usr/bin/env bash
# Remakes what leaderboards/cartpole.md and leaderboards/quadrotor.md were made from (issue 14):
# datasets, both diffusion generators per problem, the leaderboard runs, the quadrotor's
# raw-sample study, and the two pages. Nothing of it is committed except the pages and their
# images: datasets land in data/, models in runs/, runs in results/ (all git-ignored).
#
# Datasets: each problem's 'default' preset (what `bench data` makes without sizes), modest for a
# 2-core CPU machine shared with other jobs:
#   cartpole   500 problems x 10 uniform starts (IPOPT), n = 40
#   quadrotor  300 problems x 4 uniform starts (IPOPT), n = 241; the follow-up had 4,000 x 50
# Training: the default recipe of generators/ at the commit this runs at, for STEPS optimiser
# steps at batch 64 (TRAIN_SET adds settings, e.g. TRAIN_SET="warmup_steps=500"); measured here
# with 2-4 jobs on the 2 cores: ddpm 3-4 min, constrained 16-19 min per problem.
# Leaderboard runs: leaderboards/configs/PROBLEM.toml (cart-pole 20 held-out problems x 10
# samples, the follow-up's test protocol; quadrotor 20 x 5), every generator x every refiner; raw
# samples of 200 held-out quadrotor problems x 5 (the follow-up's raw-violation study drew 10).
#
#   bash examples/rebuild_new_problems.sh                 # everything
#   PROBLEMS=cartpole STEPS=2000 bash examples/rebuild_new_problems.sh
# Resumable: complete datasets are kept, interrupted ones and interrupted trainings continue
# (with the same STEPS and TRAIN_SET; bench train refuses to resume under other settings).
set -euo pipefail
cd "$(dirname "$0")/.."
PROBLEMS=${PROBLEMS:-"cartpole quadrotor"}
STEPS=${STEPS:-8000}
WORKERS=${WORKERS:-1}
TRAIN_SET=${TRAIN_SET:-}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
RUN="nice -n 10"

for problem in $PROBLEMS; do
  data="data/$problem-seed0"
  if [ ! -f "$data/metadata.json" ]; then
    $RUN bench data --problem "$problem" --seed 0 --out "$data" \
      --workers "$WORKERS"
  elif ! bench data info "$data" --json | grep -q '"complete": true'; then
    $RUN bench data --problem "$problem" --seed 0 --out "$data" \
      --workers "$WORKERS" --resume
  fi
  extra=()
  for setting in $TRAIN_SET; do extra+=(--train-set "$setting"); done
  for generator in ddpm constrained; do
    out="runs/$problem-$generator-seed0"
    # an interrupted training continues (a finished one returns at once); its best.safetensors
    # alone does not mean it finished
    resume=()
    [ -f "$out/last.safetensors" ] && resume=(--resume)
    $RUN bench train --problem "$problem" --generator "$generator" --data "$data" --seed 0 \
      --out "$out" --train-set "steps=$STEPS" --train-set batch_size=64 \
      --train-set lr=1e-3 "${extra[@]}" "${resume[@]}"
  done
  rm -rf "results/leaderboard-$problem"
  $RUN bench run --config "leaderboards/configs/$problem.toml" --workers "$WORKERS"
  if [ "$problem" = quadrotor ]; then
    for generator in uniform ddpm constrained; do
      args=()
      [ "$generator" != uniform ] && args=(--checkpoint "runs/$problem-$generator-seed0/best.safetensors")
      $RUN bench sample --problem "$problem" --generator "$generator" "${args[@]}" \
        --problems 200 --per-problem 5 --seed 0 --json > "results/raw-$problem-$generator.json"
    done
  fi
done
runs=()
for problem in $PROBLEMS; do runs+=("results/leaderboard-$problem"); done
bench leaderboard --run "${runs[@]}"

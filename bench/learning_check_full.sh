#!/usr/bin/env bash
# The learning check on a DARMDN trained on all the training data (the paper's final-model protocol) instead
# of a 300K subset: the paper's Table 4 agent setting (h 5, lambda 0.1, 50K starts a round), and h = 50 with
# the same 250K model transitions a round (5000 starts), lambda 1; UPDATES (100k) for each. The committed
# runs are at 100k, the h = 50 one extended to 300k (docs/experiments/learning-check.md).
# About 40 min for the model and 15-45 min per agent on 2 cores.
# Usage: bash bench/learning_check_full.sh [UPDATES]
set -euo pipefail
cd "$(dirname "$0")/.."
UPDATES=${1:-100000}
OMBRL=.venv/bin/ombrl
$OMBRL data make hopper-medium --no-progress
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
RUNS=runs/learning-check
$OMBRL train-model --dataset "$DATA" --model darmdn --preset paper --max-epochs 40 --out $RUNS/darmdn-full \
    --no-progress
$OMBRL evaluate --model $RUNS/darmdn-full --max-horizon 10
$OMBRL mopo --model $RUNS/darmdn-full --preset paper --n-updates "$UPDATES" --out $RUNS/mopo-full-paper \
    --no-progress
$OMBRL mopo --model $RUNS/darmdn-full --horizon 50 --rollout-batch 5000 --penalty 1 --n-updates "$UPDATES" \
    --out $RUNS/mopo-full-h50 --no-progress

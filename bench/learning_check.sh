#!/usr/bin/env bash
# The MOPO learning check (docs/experiments/learning-check.md): DARMDN on generated hopper-medium with the
# paper's Table 4 model setting (lr 1e-3, 200 units, 1 layer; a 300K-transition training subset, 40 epochs),
# scored on the held-out split, then MOPO at h = 20 (12500 starts a round: the 250K model transitions a round
# of MOPO's h = 5 x 50000) for 300k SAC updates with lambda = 1, and for 100k with lambda = 5.
# Copies the small results into results/learning-check/. About 1 h 20 min on 2 cores.
# Usage: bash bench/learning_check.sh [UPDATES] [UPDATES_LAMBDA5]
set -euo pipefail
cd "$(dirname "$0")/.."
UPDATES=${1:-300000}
UPDATES5=${2:-100000}
OMBRL=.venv/bin/ombrl
$OMBRL data make hopper-medium --no-progress
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
RUNS=runs/learning-check
$OMBRL train-model --dataset "$DATA" --model darmdn --preset paper --train-subset 300000 --max-epochs 40 \
    --out $RUNS/darmdn --no-progress
$OMBRL evaluate --model $RUNS/darmdn --max-horizon 10
$OMBRL mopo --model $RUNS/darmdn --horizon 20 --rollout-batch 12500 --penalty 1 --n-updates "$UPDATES" \
    --out $RUNS/mopo-h20 --no-progress
$OMBRL mopo --model $RUNS/darmdn --horizon 20 --rollout-batch 12500 --penalty 5 --n-updates "$UPDATES5" \
    --out $RUNS/mopo-h20-lam5 --no-progress
for run in darmdn mopo-h20 mopo-h20-lam5; do
    mkdir -p results/learning-check/$run
    for f in run.json static_metrics.json results.json curve.jsonl rounds.jsonl curve.png diagnostics.png \
             metrics.jsonl config.json; do
        if [ -f $RUNS/$run/$f ]; then cp $RUNS/$run/$f results/learning-check/$run/; fi
    done
done

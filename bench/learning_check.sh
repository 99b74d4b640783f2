#!/usr/bin/env bash
# The MOPO learning check of the README (issue "MOPO learns"): DARMDN on generated hopper-medium with the
# paper's Table 4 model setting, MOPO at the horizon this check justifies, 300k SAC updates; then the
# paper's own agent setting (h = 5, lambda = 0.1) for comparison. Copies the small results into results/.
# Usage: bash bench/learning_check.sh [UPDATES] [PRESET_UPDATES]   (about 1 h 15 min on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
UPDATES=${1:-300000}
PRESET_UPDATES=${2:-100000}
OMBRL=.venv/bin/ombrl
$OMBRL data make hopper-medium --no-progress
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
RUNS=runs/learning-check
$OMBRL train-model --dataset "$DATA" --model darmdn --preset paper --train-subset 300000 --max-epochs 40 \
    --out $RUNS/darmdn --no-progress
$OMBRL mopo --model $RUNS/darmdn --horizon 20 --rollout-batch 12500 --penalty 1 --n-updates "$UPDATES" \
    --out $RUNS/mopo-h20 --no-progress
$OMBRL mopo --model $RUNS/darmdn --preset paper --n-updates "$PRESET_UPDATES" --out $RUNS/mopo-paper-h5 --no-progress
for run in darmdn mopo-h20 mopo-paper-h5; do
    mkdir -p results/learning-check/$run
    for f in run.json results.json curve.jsonl rounds.jsonl curve.png diagnostics.png metrics.jsonl config.json; do
        [ -f $RUNS/$run/$f ] && cp $RUNS/$run/$f results/learning-check/$run/
    done
done

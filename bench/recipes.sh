#!/usr/bin/env bash
# The training-recipe comparison (docs/experiments/calibration.md) as a resumable background job: two one-core
# workers side by side (measured: 1.3x the updates/s of one two-core run for these nets). Rerun to resume.
# Usage: nice bash bench/recipes.sh [extra bench/recipes.py options, e.g. --kinds dmdn --seeds 0 1]
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
[ -f "$DATA" ] || .venv/bin/ombrl data make hopper-medium --no-progress
LOGS=${LOGS:-runs/recipes}  # worker logs
mkdir -p "$LOGS"
ONE_CORE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
for w in 0 1; do
    XLA_FLAGS="$ONE_CORE" taskset -c "$w" .venv/bin/python bench/recipes.py --dataset "$DATA" --worker "$w" \
        --workers 2 "$@" > "$LOGS/worker-$w.log" 2>&1 &
done
wait
.venv/bin/python bench/recipes.py --summarize "$@"

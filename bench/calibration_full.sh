#!/usr/bin/env bash
# Issue "Model calibration", the all-data check: DARMDN with the paper's hopper-medium architecture (1 x 200,
# lr 1e-3) trained on all of generated hopper-medium (1M, seed 0) under the default recipe (cosine + EMA),
# 40 epochs, one model per seed (seed 0 is the study's DARMDN final, not retrained here), each scored with
# `ombrl evaluate --max-horizon 10`; then one MOPO agent per model seed at the README's working setting
# (h = 50, 5K starts a round, lambda 1), 150K updates, on the seed of its model, with its returns in the
# study's DMDN and ENS finals logged for `ombrl select`. The seeds run side by side, one core each. Each
# finished run's summary (no checkpoints) is copied to results/calibration/full/ (commit it); a rerun resumes
# interrupted runs from their checkpoints in runs/calibration and skips what is archived.
# About 65 min per model and 45 min per agent on one core.
#
# Usage: nice bash bench/calibration_full.sh models|agents SEED [SEED ...]
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=$1
shift
OMBRL=.venv/bin/ombrl
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
[ -f "$DATA" ] || $OMBRL data make hopper-medium --no-progress
RUNS=runs/calibration
ARCHIVE=results/calibration/full
FINALS=results/study/runs/hopper-medium/models/final  # the study's DMDN and ENS: cross-model returns (select)
ONE_CORE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
mkdir -p $RUNS $ARCHIVE

archive() {  # the run folder's summary files (the archive's own selection: no checkpoints, no buffers)
    .venv/bin/python - "$1" "$2" <<'EOF'
import shutil, sys
from pathlib import Path
from ombrl.experiments.archive import summary_files
src, dst = Path(sys.argv[1]), Path(sys.argv[2])
for f in summary_files(src):
    (dst / f.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(f, dst / f.relative_to(src))
print(f"archived {src} -> {dst}")
EOF
}

one() {  # one seed's run of STAGE, pinned to core $2
    local seed=$1 core=$2 model=darmdn-full-s$1 agent=mopo-h50-lam1-s$1
    if [ "$STAGE" = models ]; then
        [ -f $ARCHIVE/$model/static_metrics.json ] && { echo "$model: archived"; return; }
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL train-model --dataset "$DATA" --model darmdn \
            --hidden 200 --n-layers 1 --lr 0.001 --max-epochs 40 --seed "$seed" --out $RUNS/$model \
            --no-progress
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL evaluate --model $RUNS/$model --max-horizon 10
        archive $RUNS/$model $ARCHIVE/$model
    else
        [ -f $ARCHIVE/$agent/results.json ] && { echo "$agent: archived"; return; }
        local m=$RUNS/$model
        [ -f $m/model.msgpack ] || m=$ARCHIVE/$model  # a fresh machine: the committed model
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL mopo --model $m --horizon 50 --rollout-batch 5000 \
            --penalty 1 --n-updates 150000 --seed "$seed" --eval-model $FINALS/dmdn $FINALS/ens \
            --out $RUNS/$agent --no-progress
        archive $RUNS/$agent $ARCHIVE/$agent
    fi
}

core=0
for seed in "$@"; do
    one "$seed" $((core % 2)) > $RUNS/$STAGE-s$seed.log 2>&1 &
    core=$((core + 1))
done
wait

#!/usr/bin/env bash
# Model calibration, the all-data check (docs/experiments/calibration.md): DARMDN with the paper's
# hopper-medium architecture (1 x 200, lr 1e-3) trained on all of generated hopper-medium (1M, seed 0) under
# the default recipe (cosine + EMA), 40 epochs, one model per seed (seed 0 is the study's DARMDN final, not
# retrained here), each scored as the final was (`ombrl evaluate --max-horizon 10 --n-samples 50 --n-starts
# 100`); then one MOPO agent per model seed at the learning check's working setting (h = 50, 5K starts a
# round, lambda 1), 150K updates, on the seed of its model, with its returns in the study's DMDN and ENS
# finals logged for `ombrl select` (seed 0's is the study's DARMDN trial of that setting, not rerun). One or
# two seeds at a time, side by side, one core each. Each finished run's summary (no checkpoints) is copied to
# results/calibration/full/ (commit it); a rerun resumes interrupted runs from their checkpoints in
# runs/calibration and skips what is archived. `snapshot` copies the unfinished agents' portable checkpoints
# (a few MB, no buffer) to results/calibration/full-inflight/ (commit them): on a fresh machine, `agents`
# restores them (and the committed models into runs/calibration) and the agents go on where they were. About
# 65 min per model and 45 min per agent on one core of a machine with a 230 GFLOP/s matmul (bench/machine.py),
# twice that at 100.
#
# Usage: nice bash bench/calibration_full.sh models|agents SEED [SEED]
#        bash bench/calibration_full.sh snapshot
# CORE=1 pins the first seed to core 1 (the second takes the next one), beside a one-core job on core 0.
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:-}
RUNS=runs/calibration
ARCHIVE=results/calibration/full
case "$STAGE" in
    models | agents) shift ;;
    snapshot)
        .venv/bin/python -c "import sys; from ombrl.experiments.archive import archive_inflight as a
for f in a(sys.argv[1], sys.argv[2]): print('snapshot:', f)" $RUNS $ARCHIVE
        # a finished agent keeps its portable checkpoint (ombrl mopo writes no trial.json): not in flight
        for f in "$ARCHIVE"-inflight/*/; do
            [ -d "$f" ] && [ -f "$ARCHIVE/$(basename "$f")/results.json" ] && rm -rf "$f"
        done
        exit 0 ;;
    *) echo "usage: bash bench/calibration_full.sh models|agents SEED [SEED] | snapshot" >&2; exit 2 ;;
esac
if [ $# -lt 1 ] || [ $# -gt 2 ]; then
    echo "give one or two seeds (one core each, on 2 cores)" >&2
    exit 2
fi
OMBRL=.venv/bin/ombrl
DATA=${OMBRL_DATA:-$HOME/.cache/ombrl/datasets}/hopper-medium-n1000000-s0.hdf5
[ -f "$DATA" ] || $OMBRL data make hopper-medium --no-progress
FINALS=results/study/runs/hopper-medium/models/final  # the study's finals (DARMDN's is seed 0)
STUDY_S0=results/study/runs/hopper-medium/agents/darmdn/horizon50-penalty1-rollout_batch5000-s0
ONE_CORE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
mkdir -p $RUNS $ARCHIVE

archive() {  # the run folder's summary files (the archive's own selection: no checkpoints, no buffers)
    .venv/bin/python - "$1" "$2" "$3" <<'PY'
import shutil, sys
from pathlib import Path
from ombrl.experiments.archive import summary_files
src, dst, last = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
# the file a rerun checks to skip this run is copied last: an archive cut short is redone
for f in sorted(summary_files(src), key=lambda f: f.name == last):
    (dst / f.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(f, dst / f.relative_to(src))
print(f"archived {src} -> {dst}")
PY
}

one() {  # one seed's run of STAGE, pinned to core $2
    local seed=$1 core=$2 model=darmdn-full-s$1 agent=mopo-h50-lam1-s$1
    if [ "$STAGE" = models ]; then
        if [ "$seed" = 0 ]; then
            echo "seed 0 is the study's final ($FINALS/darmdn): not retrained"
            return
        fi
        if [ -f $ARCHIVE/$model/static_metrics.json ]; then echo "$model: archived"; return; fi
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL train-model --dataset "$DATA" --model darmdn \
            --hidden 200 --n-layers 1 --lr 0.001 --max-epochs 40 --seed "$seed" --out $RUNS/$model \
            --no-progress
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL evaluate --model $RUNS/$model --max-horizon 10 \
            --n-samples 50 --n-starts 100
        archive $RUNS/$model $ARCHIVE/$model static_metrics.json
    else
        if [ -f $ARCHIVE/$agent/results.json ]; then
            echo "$agent: archived"
            rm -rf "$ARCHIVE-inflight/$agent"  # (an archive killed before its in-flight copy was removed)
            return
        fi
        if [ "$seed" = 0 ]; then
            # the same run.json identity (model, dataset, eval models, every MOPO and SAC setting but the
            # length, which is not part of it): a round's key does not depend on the run's length, so a 150K
            # run is the first 150K updates of the study's 200K trial, evaluated at the same points
            echo "seed 0's agent is the study's trial $STUDY_S0 (its first 150K updates): not rerun"
            return
        fi
        if [ ! -f $RUNS/$model/model.msgpack ]; then
            # a fresh machine: the committed model, at the path its agent's identity names
            mkdir -p $RUNS/$model && cp -r $ARCHIVE/$model/. $RUNS/$model/
        fi
        XLA_FLAGS="$ONE_CORE" taskset -c "$core" $OMBRL mopo --model $RUNS/$model --horizon 50 \
            --rollout-batch 5000 --penalty 1 --n-updates 150000 --seed "$seed" \
            --eval-model $FINALS/dmdn $FINALS/ens --out $RUNS/$agent --no-progress
        archive $RUNS/$agent $ARCHIVE/$agent results.json
        rm -rf "$ARCHIVE-inflight/$agent"  # finished: its in-flight copy is stale
    fi
}

if [ "$STAGE" = agents ]; then  # a fresh machine: the committed unfinished agents go on where they were
    .venv/bin/python -c "import sys; from ombrl.experiments.archive import restore_inflight as r
for f in r(sys.argv[1], sys.argv[2]): print('restored', f)" $ARCHIVE $RUNS
fi
core=${CORE:-0}
if ! [[ "$core" =~ ^[0-9]+$ ]]; then
    echo "CORE must be a core's number (0, 1, ...), not '$core'" >&2
    exit 2
fi
if [ $((core + $#)) -gt "$(nproc)" ]; then
    echo "CORE=$core with $# seed(s) needs cores $core-$((core + $# - 1)); this machine has $(nproc)" >&2
    exit 2
fi
pids=()
for seed in "$@"; do
    one "$seed" $core >> $RUNS/$STAGE-s$seed.log 2>&1 &
    pids+=($!)
    core=$((core + 1))
done
status=0
for p in "${pids[@]}"; do
    wait "$p" || status=$?  # a failed seed fails the script (its log says why)
done
exit $status

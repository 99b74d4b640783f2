#!/usr/bin/env bash
# The study (the paper's Table 2 on hopper-medium; docs/experiments/study.md) as a resumable background job.
# Every finished trial's summary is copied to results/study/runs as it lands (commit it); on a fresh machine
# the committed trials are restored from there and not run again; an interrupted trial resumes from its
# checkpoint in runs/study. Rerun the same command to resume.
#
# Usage: nice bash bench/study.sh [extra `ombrl reproduce` options, e.g. --models dmdn --stop-after models]
#        bash bench/study.sh --snapshot   (beside it: the unfinished trials' portable checkpoints into
#        results/study/runs-inflight, to commit; a fresh machine resumes them from there)
#   STUDY_CORE=1 pins the driver to one core (with one XLA thread) and runs its trials in-process, one at a
#   time, so two such drivers (e.g. two families' finals) share the 2 cores without oversubscribing them;
#   without it the trials run on Ray Tune, one per core.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p runs/study
ARGS=(--preset study --out runs/study --archive results/study/runs "$@")
if [ -n "${STUDY_CORE:-}" ]; then
    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
        exec taskset -c "$STUDY_CORE" .venv/bin/ombrl reproduce "${ARGS[@]}" --no-ray
fi
exec .venv/bin/ombrl reproduce "${ARGS[@]}"

#!/usr/bin/env bash
# The stable-agents experiment as one resumable background job: `bench/stable.py STAGE` (2 one-core trials
# on Ray), with the unfinished agents' portable checkpoints copied to the archive every 10 minutes
# (results/stable/<dataset>-inflight/, commit them with each landed summary) so a fresh machine goes on
# where this one was. Rerun the same command to resume.
# Usage: nice bash bench/stable_job.sh screening|block [DATASET]   (default hopper-medium)
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:?usage: stable_job.sh screening|block [DATASET]}
DATASET=${2:-hopper-medium}
PY=.venv/bin/python
mkdir -p "runs/stable/$DATASET"
snapshot() {
    while sleep 600; do $PY bench/stable.py --snapshot --dataset "$DATASET" || true; done
}
snapshot &
SNAP=$!
trap 'kill $SNAP 2>/dev/null; $PY bench/stable.py --snapshot --dataset "$DATASET" || true' EXIT
$PY bench/stable.py "$STAGE" --dataset "$DATASET"

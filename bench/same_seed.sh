#!/usr/bin/env bash
# Same-seed fingerprints of every stage that trains something: a refactor that must not change results is
# checked by running this before and after and diffing the printed sha256 lines.
# Usage: bash bench/same_seed.sh OUT_DIR   (a few minutes on 2 cores; OMBRL=path/to/ombrl to pick a build;
# DATA=file.hdf5 trains on that file instead of generating one, so two builds whose dataset generation
# differs are compared on the stages after it)
set -euo pipefail
OUT=${1:?usage: same_seed.sh OUT_DIR}
OMBRL=${OMBRL:-$(dirname "$0")/../.venv/bin/ombrl}
mkdir -p "$OUT"
export OMBRL_DATA="$OUT/data"
Q="--no-progress"
if [ -n "${DATA:-}" ]; then
    cp "$DATA" "$OUT/random.hdf5"
else
    $OMBRL data make hopper-random --steps 6000 $Q --out "$OUT/random.hdf5" > /dev/null
fi
for m in darmdn dmdn ens; do
    $OMBRL train-model --dataset "$OUT/random.hdf5" --model $m --hidden 32 --n-layers 1 --max-epochs 3 \
        --out "$OUT/model-$m" $Q > /dev/null
done
$OMBRL mopo --model "$OUT/model-darmdn" --horizon 5 --rollout-batch 500 --rollout-every 250 --n-updates 1000 \
    --eval-every 500 --eval-episodes 2 --out "$OUT/mopo-darmdn" $Q --no-tensorboard > /dev/null
$OMBRL mopo --model "$OUT/model-ens" --heuristic esd --horizon 5 --rollout-batch 500 --rollout-every 250 \
    --n-updates 1000 --eval-every 500 --eval-episodes 2 --out "$OUT/mopo-ens" $Q --no-tensorboard > /dev/null
$OMBRL data train-behavior --env hopper --total-steps 1500 --learning-starts 500 --eval-every 750 \
    --eval-episodes 2 --checkpoint-every 750 --out "$OUT/behavior" $Q --no-tensorboard > /dev/null
$OMBRL demo --out "$OUT/demo" --steps 5000 --epochs 2 --mopo-updates 1000 > /dev/null
cd "$OUT"
find . -name '*.msgpack' -not -path './data/*' -not -name 'train_state.msgpack' -not -name 'checkpoint*' \
    | sort | xargs sha256sum

#!/usr/bin/env bash
# Train the shipped leave-one-out checkpoints, resumably: scripts/train_folds.sh FOLD... 
# Each fold writes runs/FOLD.pt (best val epoch so far), runs/FOLD.pt.resume.pt and runs/FOLD.log;
# rerunning the same command continues where it stopped. Extra flags come from $TRAIN_FLAGS.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p runs
FLAGS=${TRAIN_FLAGS:-"--epochs 12 --stride 2 --bf16 --lr-schedule cosine --ema 0.995 --ade-weight 1 --threads 1"}
for fold in "$@"; do
  name=${fold}${RUN_SUFFIX:-}
  # shellcheck disable=SC2086
  sattn train --fold "$fold" --out "runs/${name}.pt" --resume $FLAGS >> "runs/${name}.log" 2>&1
done

#!/usr/bin/env bash
# Train the shipped leave-one-out checkpoints, resumably: [ARCH=lstm] research/training/train_folds.sh FOLD...
# Each fold writes runs/[ARCH/]FOLD.pt (best val epoch so far), .pt.resume.pt and .log; rerunning
# the same command continues where it stopped. Extra flags come from $TRAIN_FLAGS.
set -euo pipefail
cd "$(dirname "$0")/../.."
ARCH=${ARCH:-social-attention}
dir=runs
[ "$ARCH" = social-attention ] || dir=runs/$ARCH
mkdir -p "$dir"
FLAGS=${TRAIN_FLAGS:-"--epochs 12 --stride 2 --bf16 --lr-schedule cosine --ema 0.995 --ade-weight 1 --threads 1"}
for fold in "$@"; do
  name=${fold}${RUN_SUFFIX:-}
  # shellcheck disable=SC2086
  ${SATTN:-sattn} train --arch "$ARCH" --fold "$fold" --out "$dir/${name}.pt" --resume $FLAGS \
    >> "$dir/${name}.log" 2>&1
done

#!/usr/bin/env bash
# Ship the modes-head checkpoints of the chosen recipe and evaluate them:
#   RECIPE=frame scripts/ship_modes.sh FOLD...
# Copies runs/search/ARCH-RECIPE/FOLD.pt (scripts/search_modes.sh) of Social Attention, Social
# LSTM and LSTM into model/checkpoints/[ARCH/]FOLD.pt and writes results/modes_{sgan,paper}-FOLD.json
# (the three, most-likely, best-of-20 in both conventions, NLL, calibration), which
# scripts/write_results.py merges.
set -euo pipefail
cd "$(dirname "$0")/.."
RECIPE=${RECIPE:-frame}
for fold in "$@"; do
  for arch in social-attention social-lstm lstm; do
    dest=model/checkpoints/$fold.pt
    [ "$arch" = social-attention ] || dest=model/checkpoints/$arch/$fold.pt
    mkdir -p "$(dirname "$dest")"
    cp "runs/search/$arch-$RECIPE/$fold.pt" "$dest"
  done
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --arch social-attention social-lstm lstm --protocol "$protocol" \
      --samples 20 --json "results/modes_${protocol}-${fold}.json"
  done
done

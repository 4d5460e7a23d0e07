#!/usr/bin/env bash
# Ship modes-head checkpoints and evaluate them on test:
#   SRC=runs/scratch research/training/ship_modes.sh FOLD...
# Copies SRC/ARCH/FOLD.pt of Social Attention, Social LSTM and LSTM (research/training/train_modes.sh, or
# runs/relaxed of research/modes_search/finetune_relaxed.sh;
# SRC=runs/search with RECIPE=NAME takes runs/search/ARCH-NAME/FOLD.pt of research/modes_search/search_modes.sh)
# into model/checkpoints/[ARCH/]FOLD.pt, calibrates each one's served Gaussian on val
# (research/training/fit_ellipse_scale.py) and writes results/modes_{sgan,paper}-FOLD.json (the three:
# most-likely, best-of-20 in both conventions, NLL, calibration), which scripts/write_results.py
# merges. FOLD all copies and calibrates Social Attention's all.pt only (it has no test split).
set -euo pipefail
cd "$(dirname "$0")/../.."
SRC=${SRC:-runs/scratch}
for fold in "$@"; do
  archs="social-attention social-lstm lstm"
  [ "$fold" = all ] && archs=social-attention
  for arch in $archs; do
    src=$SRC/$arch/$fold.pt
    [ -n "${RECIPE:-}" ] && src=$SRC/$arch-$RECIPE/$fold.pt
    dest=model/checkpoints/$fold.pt
    [ "$arch" = social-attention ] || dest=model/checkpoints/$arch/$fold.pt
    mkdir -p "$(dirname "$dest")"
    cp "$src" "$dest"
    python research/training/fit_ellipse_scale.py "$dest"
  done
  [ "$fold" = all ] && continue
  for protocol in sgan paper; do
    sattn evaluate --fold "$fold" --arch social-attention social-lstm lstm --protocol "$protocol" \
      --samples 20 --json "results/modes_${protocol}-${fold}.json"
  done
done

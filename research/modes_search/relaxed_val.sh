#!/usr/bin/env bash
# Score the relaxed fine-tunes (research/modes_search/finetune_relaxed.sh) on val beside the recipe search:
# SRC/ARCH/FOLD.pt (runs/relaxed) -> runs/search/ARCH-NAME/FOLD.val.json (NAME relaxed), for
# research/modes_search/search_table.py; SRC=runs/finetune-cv NAME=finetune-cv scores the control.
#   ARCHS="social-attention social-lstm lstm" research/modes_search/relaxed_val.sh eth hotel univ zara1 zara2
set -euo pipefail
SRC=${SRC:-runs/relaxed}
NAME=${NAME:-relaxed}
for arch in ${ARCHS:-social-attention social-lstm lstm}; do
  mkdir -p "runs/search/$arch-$NAME"
  for fold in "$@"; do
    out="runs/search/$arch-$NAME/$fold.val.json"
    [ -f "$out" ] && continue
    sattn evaluate --model "$SRC/$arch/$fold.pt" --arch "$arch" --fold "$fold" \
      --split val --samples 20 --json "$out" > /dev/null
  done
done
